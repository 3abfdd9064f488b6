"""`deltaworld train {pretrain,finetune} | eval | predict VIDEO | bench | demo`. Every option is a field of the
command's config dataclass; `--preset NAME` starts from a preset in code (`paper`, `tiny`) instead of `paper`."""

import sys

import tyro
from deltatok.cli import pop_preset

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
USAGE = "usage: deltaworld {" + ", ".join(COMMANDS) + "} [--preset NAME] [--FIELD VALUE ...]   (deltaworld CMD --help)"


def parse(argv: list[str]):
    name = " ".join(argv[:2]) if argv[:1] == ["train"] else " ".join(argv[:1])
    if name not in COMMANDS:
        raise SystemExit(USAGE)
    config_class, run = COMMANDS[name]
    preset, rest = pop_preset(argv[len(name.split()) :])
    if preset is not None and not callable(getattr(config_class, preset, None)):
        presets = [n for n in ("paper", "tiny") if hasattr(config_class, n)]
        raise SystemExit(f"deltaworld {name}: unknown preset '{preset}'; presets: {presets or 'none'}")
    default = getattr(config_class, preset or "paper", None)
    kwargs = {"default": default()} if callable(default) else {}
    return tyro.cli(config_class, args=rest, prog=f"deltaworld {name}", **kwargs), run


def main(argv: list[str] | None = None) -> None:
    config, run = parse(sys.argv[1:] if argv is None else argv)
    run(config)


if __name__ == "__main__":
    main()
