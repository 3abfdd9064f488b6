"""`deltatok train | train-rgb | pretrain-backbone | eval | reconstruct | bench | demo`. Every option is a field of
the command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of the
defaults. The configs are torch-free (`deltatok.configs`) and a command's module is imported only when it runs, so
`deltatok --help` and `deltatok COMMAND --help` answer at once."""

import sys

from deltawam_common.commands import parse_lazy, run_command

COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "train": ("deltatok.configs", "TrainConfig", "deltatok.train:train"),
    "train-rgb": ("deltatok.configs", "TrainRGBConfig", "deltatok.train_rgb:train_rgb"),
    "pretrain-backbone": ("deltatok.configs", "PretrainConfig", "deltatok.pretrain:pretrain"),
    "eval": ("deltatok.configs", "EvalConfig", "deltatok.evaluate:evaluate"),
    "reconstruct": ("deltatok.configs", "ReconstructConfig", "deltatok.evaluate:reconstruct"),
    "bench": ("deltatok.configs", "BenchConfig", "deltatok.bench:run"),
    "demo": ("deltatok.configs", "DemoConfig", "deltatok.demo:demo"),
}


def parse(argv: list[str]):
    return parse_lazy("deltatok", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltatok", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
