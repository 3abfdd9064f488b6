"""The configuration of ``action-dit bench`` and its command-line options, without torch: ``action-dit --help`` and
``action-dit bench --help`` answer at once. The protocol is in ``action_dit.bench``."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field

MODES = ("eager", "compile", "cuda_graph")


@dataclass
class BenchConfig:
    preset: str = "paper"
    overrides: list[str] = field(default_factory=list)
    device: str = "auto"
    batch: int = 1
    steps: int = 10
    cameras: int = 2
    patches: int = 1024
    summary: int = 6
    history: int = 8
    dtypes: list[str] = field(default_factory=lambda: ["fp32", "bf16"])
    modes: list[str] = field(default_factory=lambda: list(MODES))
    uncached: bool = True
    warmup: int | None = None
    """Untimed calls before timing; default 5 on CUDA, 1 on CPU."""
    iters: int | None = None
    """Timed calls; default 20 on CUDA, 3 on CPU."""
    threads: int | None = None
    out: str | None = None
    """A JSONL file to append one record per measurement to (each with the resolved bench and model configs)."""
    seed: int = 0


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    parser = parser or argparse.ArgumentParser(
        prog="action-dit bench", description="the cost of one action chunk at the paper size"
    )
    d = BenchConfig()
    parser.add_argument("--preset", default=d.preset, help="model preset (paper, tiny)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a model config field, e.g. --set depth=6 (repeatable)")  # fmt: skip
    parser.add_argument("--device", default=d.device, help="auto, cpu, cuda, cuda:1, ...")
    for name in ("batch", "steps", "cameras", "patches", "summary", "history", "seed"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name))
    parser.add_argument("--dtypes", default=",".join(d.dtypes), help="comma list of fp32, bf16")
    parser.add_argument("--modes", default=",".join(d.modes), help="comma list of eager, compile, cuda_graph")
    parser.add_argument("--no-uncached", dest="uncached", action="store_false", help="skip the uncached runs")
    parser.add_argument("--warmup", type=int, default=None, help="untimed calls (default 5 CUDA / 1 CPU)")
    parser.add_argument("--iters", type=int, default=None, help="timed calls (default 20 CUDA / 3 CPU)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--out", default=None, help="append one JSON record per measurement to this file")
    return parser


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(BenchConfig)}
    values["dtypes"] = [x for x in args.dtypes.split(",") if x]
    values["modes"] = [x for x in args.modes.split(",") if x]
    return BenchConfig(**values)
