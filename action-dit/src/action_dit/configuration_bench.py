"""The configurations of ``action-dit bench`` and ``action-dit info``, without torch: ``action-dit --help`` and
``action-dit bench --help`` answer at once. The bench's protocol is in ``action_dit.bench``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from .configuration_action_dit import ActionDiTConfig, paper, tiny


@dataclass
class BenchConfig:
    model: ActionDiTConfig = field(default_factory=paper)
    """The Action DiT measured, with random weights (`--preset tiny`: the toy size; `--model.depth 6`: one field)."""
    device: str = "auto"
    """auto (cuda if available), cpu, cuda, cuda:1, ..."""
    batch: int = 1
    steps: int = 10
    """Euler steps of one chunk."""
    cameras: int = 2
    patches: int = 1024
    """Patch tokens per camera in the memory."""
    summary: int = 6
    """Predicted summary tokens per camera."""
    history: int = 8
    """Executed actions in the memory."""
    dtypes: list[Literal["fp32", "bf16"]] = field(default_factory=lambda: ["fp32", "bf16"])
    modes: list[Literal["eager", "compile", "cuda_graph"]] = field(
        default_factory=lambda: ["eager", "compile", "cuda_graph"]
    )
    """cuda_graph runs on CUDA only."""
    uncached: bool = True
    """Also time the uncached query (every step re-encodes the memory)."""
    warmup: int | None = None
    """Untimed calls before timing; None: 5 on CUDA, 1 on CPU."""
    iters: int | None = None
    """Timed calls; None: 20 on CUDA, 3 on CPU."""
    threads: int | None = None
    """torch CPU threads; None: torch's default."""
    out: str | None = None
    """A JSONL file to append one record per measurement to (each with the resolved bench and model configs)."""
    seed: int = 0

    @classmethod
    def paper(cls) -> BenchConfig:
        return cls()

    @classmethod
    def tiny(cls) -> BenchConfig:
        return cls(model=tiny())


@dataclass
class InfoConfig:
    model: ActionDiTConfig = field(default_factory=paper)
    """The configuration shown (`--preset tiny`: the toy size; `--model.depth 6`: one field)."""
    json: bool = False
    """Print the resolved configuration as JSON instead of the parameter counts."""

    @classmethod
    def paper(cls) -> InfoConfig:
        return cls()

    @classmethod
    def tiny(cls) -> InfoConfig:
        return cls(model=tiny())
