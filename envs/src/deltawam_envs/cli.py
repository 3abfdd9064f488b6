"""``deltawam-envs list | eval | merge | demos | bench | lerobot-libero``: list tasks, evaluate a policy (or a share of
it, ``--shard K/N``), merge shards, record expert demonstrations, time the environments, and give LeRobot's LIBERO
env the initial states it loads.

Every option is a field of the command's config (``deltawam_envs.configs``; ``--preset`` picks the starting values),
e.g. ``deltawam-envs eval --tasks libero_spatial --policy random --trials 2 --workers 2 --out-dir runs/x``.
"""

import json
import sys

from deltawam_common.commands import parse_lazy, run_command

from .configs import DemosConfig, EvalRunConfig, LeRobotLiberoConfig, ListConfig, MergeConfig

COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "list": ("deltawam_envs.configs", "ListConfig", "deltawam_envs.cli:list_tasks"),
    "eval": ("deltawam_envs.configs", "EvalRunConfig", "deltawam_envs.cli:evaluate_policy"),
    "merge": ("deltawam_envs.configs", "MergeConfig", "deltawam_envs.cli:merge_shards"),
    "demos": ("deltawam_envs.configs", "DemosConfig", "deltawam_envs.cli:record_demos"),
    "bench": ("deltawam_envs.configs", "BenchConfig", "deltawam_envs.bench:bench"),
    "lerobot-libero": ("deltawam_envs.configs", "LeRobotLiberoConfig", "deltawam_envs.cli:lerobot_libero"),
}


def list_tasks(config: ListConfig) -> None:
    from .registry import resolve_tasks, valid_suites

    if config.suite is None:
        print("\n".join(valid_suites()))
        return
    for t in resolve_tasks(config.suite):
        print(f"{t.key}\t{t.instruction}")


def evaluate_policy(config: EvalRunConfig) -> dict:
    from .evaluate import run_evaluation
    from .policies import PickPlaceExpert, RandomPolicy

    return run_evaluation(PickPlaceExpert() if config.policy == "expert" else RandomPolicy(0), config)


def merge_shards(config: MergeConfig) -> dict:
    from .evaluate import merge

    return merge(config.folders, config.out_dir)


def record_demos(config: DemosConfig) -> None:
    from .demos import expert_episodes, write_hdf5

    failed: list = []
    path = write_hdf5(config.out, expert_episodes(config.n, resolution=32, seed=config.seed, failed=failed))
    print(json.dumps({"path": str(path), "episodes": config.n, "failed_seeds": failed}))


def lerobot_libero(config: LeRobotLiberoConfig) -> None:
    from .libero_setup import write_lerobot_init_states

    folder = write_lerobot_init_states(config.folder or None)
    print(f"lerobot-eval --env.type=libero now loads them (LIBERO_CONFIG_PATH={folder})")


def parse(argv: list[str]):
    return parse_lazy("deltawam-envs", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltawam-envs", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
