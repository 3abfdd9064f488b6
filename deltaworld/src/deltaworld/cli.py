"""`deltaworld train {pretrain,finetune} | eval | predict VIDEO | bench | demo`. Every option is a field of the
command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of `paper`."""

import sys

from deltatok.commands import parse_command

from deltaworld.bench import BenchConfig
from deltaworld.bench import run as bench
from deltaworld.demo import DemoConfig, demo
from deltaworld.evaluate import EvalConfig, evaluate
from deltaworld.predict import PredictConfig, predict
from deltaworld.train import FinetuneConfig, PretrainConfig, train

COMMANDS = {
    "train pretrain": (PretrainConfig, train),
    "train finetune": (FinetuneConfig, train),
    "eval": (EvalConfig, evaluate),
    "predict": (PredictConfig, predict),
    "bench": (BenchConfig, bench),
    "demo": (DemoConfig, demo),
}


def parse(argv: list[str]):
    return parse_command("deltaworld", COMMANDS, argv)


def main(argv: list[str] | None = None) -> None:
    config, run = parse(sys.argv[1:] if argv is None else argv)
    run(config)


if __name__ == "__main__":
    main()
