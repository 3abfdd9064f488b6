"""`deltatok train | train-rgb | pretrain-backbone | eval | reconstruct | bench | demo`. Every option is a field of
the command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of the
defaults. A command's module is imported only when it is the one asked for, so `deltatok --help` is instant."""

import sys

from deltawam_common.commands import parse_lazy, run_command

COMMANDS = {  # command words -> (module, config class, function of the config)
    "train": ("deltatok.train", "TrainConfig", "train"),
    "train-rgb": ("deltatok.train_rgb", "TrainRGBConfig", "train_rgb"),
    "pretrain-backbone": ("deltatok.pretrain", "PretrainConfig", "pretrain"),
    "eval": ("deltatok.evaluate", "EvalConfig", "evaluate"),
    "reconstruct": ("deltatok.evaluate", "ReconstructConfig", "reconstruct"),
    "bench": ("deltatok.bench", "BenchConfig", "run"),
    "demo": ("deltatok.demo", "DemoConfig", "demo"),
}


def parse(argv: list[str]):
    return parse_lazy("deltatok", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltatok", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
