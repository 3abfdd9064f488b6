"""``deltawam-envs``: list tasks, evaluate a policy (or a share of it, ``--shard K/N``), merge shards, record expert
demonstrations.

Every ``eval`` option is a field of ``EvalConfig`` (``--preset`` picks the starting values), e.g.
``deltawam-envs eval --tasks libero_spatial --policy random --trials 2 --workers 2 --out-dir runs/x``.
"""

import argparse
import dataclasses
import json
import types
import typing

from deltawam_common.cli import run_cli

from .evaluate import PRESETS, EvalConfig, run_evaluation

POLICIES = ("expert", "random")


def add_dataclass_options(parser: argparse.ArgumentParser, cls) -> None:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if typing.get_origin(hint) in (typing.Union, types.UnionType):  # X | None
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        base = hint
        flag = "--" + f.name.replace("_", "-")
        if typing.get_origin(base) is list or base is list:
            parser.add_argument(flag, nargs="+", type=typing.get_args(base)[0] if typing.get_args(base) else str)
        elif base is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
        else:
            parser.add_argument(flag, type=base)


def config_from_args(args, cls, base):
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if getattr(args, f.name) is not None}
    return dataclasses.replace(base, **values)


def make_policy(name: str, seed: int = 0):
    from .policies import PickPlaceExpert, RandomPolicy

    if name == "expert":
        return PickPlaceExpert()
    return RandomPolicy(seed)


def main(argv=None) -> int:
    return run_cli("deltawam-envs", parse, argv)


def parse(argv: list[str]):
    """The command `argv` asks for, ready to run; an eval's settings are checked here, before anything is written."""
    parser = argparse.ArgumentParser(prog="deltawam-envs", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ls = sub.add_parser("list", help="suites, or the tasks of one suite")
    ls.add_argument("suite", nargs="?")
    ev = sub.add_parser("eval", help="evaluate a policy (resumable: re-run to continue)")
    ev.add_argument("--preset", choices=sorted(PRESETS), default=None)
    ev.add_argument("--policy", choices=POLICIES, default="expert", help="expert works on the built-in task only")
    add_dataclass_options(ev, EvalConfig)
    mg = sub.add_parser("merge", help="join the folders of an evaluation's shards (--shard K/N) into one")
    mg.add_argument("out_dir", help="a new folder for the merged evaluation")
    mg.add_argument("folders", nargs="+", help="the shards' folders, 1/N .. N/N")
    dm = sub.add_parser("demos", help="record successful built-in expert episodes to an HDF5 file")
    dm.add_argument("--n", type=int, default=50)
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument("--out", default="runs/demos/pick_place.hdf5")
    args = parser.parse_args(argv)
    if args.command == "eval":
        config = config_from_args(args, EvalConfig, PRESETS[args.preset] if args.preset else EvalConfig())
        config.check()
        return lambda: run_evaluation(make_policy(args.policy), config)
    if args.command == "merge":
        from .evaluate import merge

        return lambda: merge(args.folders, args.out_dir)
    if args.command == "demos" and args.n < 1:
        raise ValueError(f"--n must be >= 1 (episodes to record), got {args.n}")
    return lambda: _run(args)


def _run(args) -> None:
    if args.command == "list":
        from .registry import resolve_tasks, valid_suites

        if args.suite is None:
            print("\n".join(valid_suites()))
        else:
            for t in resolve_tasks(args.suite):
                print(f"{t.key}\t{t.instruction}")
    else:
        from .demos import expert_episodes, write_hdf5

        failed: list = []
        path = write_hdf5(args.out, expert_episodes(args.n, resolution=32, seed=args.seed, failed=failed))
        print(json.dumps({"path": str(path), "episodes": args.n, "failed_seeds": failed}))


if __name__ == "__main__":
    raise SystemExit(main())
