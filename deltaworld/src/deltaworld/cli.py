"""`deltaworld train {pretrain,finetune} | eval | predict VIDEO | bench | demo`. Every option is a field of the
command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of `paper`. The
configs are torch-free (`deltaworld.configs`) and a command's module is imported only when it runs, so
`deltaworld --help` and `deltaworld COMMAND --help` answer at once."""

import sys

from deltawam_common.commands import parse_lazy, run_command

COMMANDS = {  # command words -> (config module, config class, "module:function" run with the config)
    "train pretrain": ("deltaworld.configs", "PretrainConfig", "deltaworld.train:train"),
    "train finetune": ("deltaworld.configs", "FinetuneConfig", "deltaworld.train:train"),
    "eval": ("deltaworld.configs", "EvalConfig", "deltaworld.evaluate:evaluate"),
    "predict": ("deltaworld.configs", "PredictConfig", "deltaworld.predict:predict"),
    "bench": ("deltaworld.configs", "BenchConfig", "deltaworld.bench:run"),
    "demo": ("deltaworld.configs", "DemoConfig", "deltaworld.demo:demo"),
}


def parse(argv: list[str]):
    return parse_lazy("deltaworld", COMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    return run_command("deltaworld", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
