"""`deltaworld train {pretrain,finetune} | eval | predict VIDEO | bench | demo`. Every option is a field of the
command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of `paper`. A
command's module is imported only when it is the one asked for, so `deltaworld --help` is instant."""

import sys

from deltawam_common.commands import parse_lazy, run_command

COMMANDS = {  # command words -> (module, config class, function of the config)
    "train pretrain": ("deltaworld.train", "PretrainConfig", "train"),
    "train finetune": ("deltaworld.train", "FinetuneConfig", "train"),
    "eval": ("deltaworld.evaluate", "EvalConfig", "evaluate"),
    "predict": ("deltaworld.predict", "PredictConfig", "predict"),
    "bench": ("deltaworld.bench", "BenchConfig", "run"),
    "demo": ("deltaworld.demo", "DemoConfig", "demo"),
}


def parse(argv: list[str]):
    return parse_lazy("deltaworld", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltaworld", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
