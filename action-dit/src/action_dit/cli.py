"""The ``action-dit`` command: ``bench`` (speed, FLOPs, memory) and ``info`` (a preset's config, parameter counts)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from deltawam_common.cli import run_cli

from . import __version__


def info_main(args: argparse.Namespace, cfg) -> int:
    from .modeling_action_dit import ActionDiT

    if args.json:
        print(cfg.to_json())
        return 0
    counts = ActionDiT(cfg, initialize=False).num_parameters_by_part()
    print(
        f"preset {args.preset}: {cfg.depth} blocks x {cfg.width}, {cfg.num_heads} heads,"
        f" H = {cfg.horizon}, A = {cfg.action_dim}"
    )
    print("memory parts: " + ", ".join(f"{p.name} ({p.dim}-d{'' if p.required else ', optional'})" for p in cfg.memory))
    width = max(len(k) for k in counts)
    for key, n in counts.items():
        print(f"  {key:<{width}}  {n:>12,d}  {n / 1e6:8.3f}M")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli("action-dit", parse, argv)


def parse(argv: list[str]) -> Callable[[], int]:
    parser = argparse.ArgumentParser(prog="action-dit", description="The flow-matching Action DiT.")
    parser.add_argument("--version", action="version", version=f"action-dit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    from .configuration_bench import build_parser, config_from_args

    bench = sub.add_parser("bench", help="time one chunk at the paper size: cache on/off, fp32/bf16, eager/compile")
    build_parser(bench)

    info = sub.add_parser("info", help="a preset's configuration and its parameter counts per part")
    info.add_argument("--preset", default="paper")
    info.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    info.add_argument("--json", action="store_true", help="print the resolved config as JSON")

    args = parser.parse_args(argv)
    if args.command == "bench":
        config = config_from_args(args)

        def bench() -> list[dict]:
            from .bench import run_bench

            return run_bench(config)

        return bench
    from .configuration_action_dit import preset

    cfg = preset(args.preset, args.overrides)  # an unknown preset or field is bad usage (exit 2)
    return lambda: info_main(args, cfg)


if __name__ == "__main__":
    sys.exit(main())
