"""Typed configuration of the Action DiT: the memory parts, the flow-matching recipe and the network.

Presets live in code (`paper`, `tiny`); on the command line every field is an option of the command's config (tyro):
``--model.depth 4``, ``--model.flow.time-sampling beta``, ``--model.memory.2.dim 8`` (memory parts by position).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal

TIME_SAMPLINGS = ("uniform", "logit_normal", "beta", "shifted")
WEIGHTINGS = ("uniform", "gaussian_bump", "logit_normal")

CONFIG_FORMAT = "action-dit/1"


@dataclass
class MemoryPartConfig:
    """One named part of the conditioning memory, with its own LayerNorm + Linear projection into the model width and
    its own type, camera, position and time embeddings.

    A part is given to the model as ``(B, n, dim)`` or, for several cameras, ``(B, V, n, dim)`` with
    ``V <= num_cameras`` (see ``action_dit.memory``). ``n`` is at most ``max_tokens`` per camera.
    """

    name: str
    dim: int
    max_tokens: int
    required: bool = True
    num_cameras: int = 1
    """Size of the part's camera-embedding table; 1 means no camera embedding."""
    positions: bool = False
    """A learned embedding per token slot (0 .. max_tokens-1, counted within each camera), e.g. the patch grid index."""
    time: bool = False
    """A sinusoidal embedding of each token's time (the caller's unit, e.g. seconds from now), projected by a per-part
    Linear; tokens given no times are at time 0."""
    norm: bool = True
    """LayerNorm the input before the projection: right for feature vectors (patches, tokens); wrong for low-dimensional
    physical quantities (state, actions), whose absolute values it would erase."""
    drop_prob: float = 0.0
    """Training only: the whole part is hidden from a sample with this probability (its keys are masked out)."""

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"memory part name {self.name!r} must be a non-empty identifier")
        for key in ("dim", "max_tokens", "num_cameras"):
            if getattr(self, key) < 1:
                raise ValueError(f"memory part {self.name!r}: {key} must be >= 1, got {getattr(self, key)}")
        if not 0.0 <= self.drop_prob < 1.0:
            raise ValueError(f"memory part {self.name!r}: drop_prob must be in [0, 1), got {self.drop_prob}")


@dataclass
class FlowConfig:
    """Flow matching with s = 1 as noise: a_s = (1 - s) a + s eps, the network predicts v = eps - a, and sampling
    integrates with Euler from s = 1 to s = 0 (DESIGN.md section 3)."""

    time_sampling: Literal["uniform", "logit_normal", "beta", "shifted"] = "shifted"
    """Training distribution of s: uniform; logit-normal (SD3); Beta on the noise level (pi0: s = s_min + (1 - s_min) *
    Beta(beta_a, beta_b), which favours noisy s); shifted uniform s' = shift * u / (1 + (shift - 1) u)."""
    logit_mean: float = 0.0
    logit_std: float = 1.0
    beta_a: float = 1.5
    beta_b: float = 1.0
    s_min: float = 0.001
    """Lower end of s for the Beta law (pi0 uses 0.001)."""
    shift: float = 5.0
    """Shift of the 'shifted' training law."""
    train_timesteps: int = 1000
    """Training s is rounded up to a grid of this many levels (1/N .. 1); 0 keeps s continuous."""
    weighting: Literal["uniform", "gaussian_bump", "logit_normal"] = "uniform"
    """Per-sample loss weight w(s), each normalised to mean 1 under uniform s: uniform; a Gaussian bump exp(-2 (s -
    1/2)^2) (Fast-WAM); the logit-normal density (importance weighting towards mid s)."""
    num_steps: int = 10
    """Default number of Euler steps of ``sample``."""
    sample_shift: float = 5.0
    """Shift applied to the uniform sampling grid (1.0 = uniform steps)."""

    def __post_init__(self) -> None:
        if self.time_sampling not in TIME_SAMPLINGS:
            raise ValueError(f"flow.time_sampling must be one of {TIME_SAMPLINGS}, got {self.time_sampling!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"flow.weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if self.num_steps < 1:
            raise ValueError(f"flow.num_steps must be >= 1, got {self.num_steps}")
        if self.shift <= 0 or self.sample_shift <= 0:
            raise ValueError("flow.shift and flow.sample_shift must be > 0")
        if not 0.0 <= self.s_min < 1.0:
            raise ValueError(f"flow.s_min must be in [0, 1), got {self.s_min}")
        if self.logit_std <= 0 or self.beta_a <= 0 or self.beta_b <= 0:
            raise ValueError("flow.logit_std, flow.beta_a and flow.beta_b must be > 0")


@dataclass
class ActionDiTConfig:
    """The Action DiT: ``depth`` blocks of (adaLN-Zero self-attention over the H action tokens with 1-D RoPE,
    adaLN-Zero cross-attention to the memory, adaLN-Zero MLP), a final adaLN and a zero-initialised output layer."""

    horizon: int = 16
    action_dim: int = 7
    width: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    qk_norm: bool = True
    """RMS-normalise queries and keys per head (in both attentions); the cache stores normalised keys."""
    memory: list[MemoryPartConfig] = field(default_factory=list)
    cond_dim: int = 0
    """Width of an optional global conditioning vector (e.g. a pooled instruction embedding) added to the timestep
    embedding through a zero-initialised MLP; 0 = none."""
    freq_dim: int = 256
    """Size of the sinusoidal timestep features (DiT: 256 on s * time_scale, max period 10000)."""
    time_scale: float = 1000.0
    rope_theta: float = 10000.0
    memory_time_periods: tuple[float, float] = (0.01, 100.0)
    """Shortest and longest period of the sinusoidal memory-time features."""
    norm_eps: float = 1e-6
    check_values: bool = True
    """Reject NaN/Inf in the memory (at ``precompute``) and in the actions (in the loss), and out-of-range camera or
    position indices, naming the part. Costs one host sync per call; shapes and widths are always checked."""
    flow: FlowConfig = field(default_factory=FlowConfig)

    def __post_init__(self) -> None:
        if isinstance(self.flow, dict):
            self.flow = FlowConfig(**self.flow)
        self.memory = [MemoryPartConfig(**p) if isinstance(p, dict) else p for p in self.memory]
        self.memory_time_periods = tuple(float(p) for p in self.memory_time_periods)
        for key in ("horizon", "action_dim", "width", "depth", "num_heads", "freq_dim"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        if self.width % self.num_heads:
            raise ValueError(f"width {self.width} is not divisible by num_heads {self.num_heads}")
        if (self.width // self.num_heads) % 2:
            raise ValueError(f"head width {self.width // self.num_heads} must be even (RoPE rotates pairs)")
        if self.freq_dim % 2:
            raise ValueError(f"freq_dim must be even, got {self.freq_dim}")
        if not self.memory:
            raise ValueError("the memory needs at least one part")
        names = [p.name for p in self.memory]
        if len(set(names)) != len(names):
            raise ValueError(f"memory part names must be unique, got {names}")
        if not any(p.required for p in self.memory):
            raise ValueError("at least one memory part must be required (a sample must never see an empty memory)")
        if any(p.required and p.drop_prob > 0 for p in self.memory):
            raise ValueError("a required memory part cannot have drop_prob > 0")
        lo, hi = self.memory_time_periods
        if not 0 < lo < hi:
            raise ValueError(f"memory_time_periods must satisfy 0 < min < max, got {self.memory_time_periods}")

    @property
    def head_dim(self) -> int:
        return self.width // self.num_heads

    def part(self, name: str) -> MemoryPartConfig:
        for p in self.memory:
            if p.name == name:
                return p
        raise KeyError(f"no memory part named {name!r}; parts: {[p.name for p in self.memory]}")

    # -- serialisation ------------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["memory_time_periods"] = list(self.memory_time_periods)
        return {"format": CONFIG_FORMAT, **d}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ActionDiTConfig:
        d = dict(d)
        fmt = d.pop("format", CONFIG_FORMAT)
        if fmt != CONFIG_FORMAT:
            raise ValueError(f"unsupported config format {fmt!r} (this is {CONFIG_FORMAT})")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown ActionDiTConfig fields: {unknown}")
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> ActionDiTConfig:
        return cls.from_dict(json.loads(text))


# -- presets ---------------------------------------------------------------------------------------------------------
def paper() -> ActionDiTConfig:
    """The DeltaWAM paper's Action DiT (DESIGN.md section 4): 12 x 768, 12 heads, H = 16, A = 7. Memory: DINOv3 patches
    of 2 views (32 x 32 each), 6 predicted summary tokens per view, the 9-d state, the 8 executed actions (dropped with
    p = 0.2 in training, as in the official code) and optional T5-base text tokens."""
    return ActionDiTConfig(
        horizon=16,
        action_dim=7,
        width=768,
        depth=12,
        num_heads=12,
        memory=[
            MemoryPartConfig("patches", dim=768, max_tokens=1024, num_cameras=2, positions=True),
            MemoryPartConfig(
                "summary", dim=768, max_tokens=6, num_cameras=2, positions=True, time=True, required=False
            ),
            MemoryPartConfig("state", dim=9, max_tokens=1, norm=False, required=False),
            MemoryPartConfig(
                "actions", dim=7, max_tokens=8, positions=True, time=True, norm=False, required=False, drop_prob=0.2
            ),
            MemoryPartConfig("text", dim=768, max_tokens=64, positions=True, required=False),
        ],
        flow=FlowConfig(time_sampling="shifted", shift=5.0, train_timesteps=1000, num_steps=10, sample_shift=5.0),
    )


def tiny() -> ActionDiTConfig:
    """The paper's memory layout and action shape at toy width (tests, examples): 2 x 64, 4 heads."""
    return ActionDiTConfig(
        horizon=16,
        action_dim=7,
        width=64,
        depth=2,
        num_heads=4,
        memory=[
            MemoryPartConfig("patches", dim=32, max_tokens=64, num_cameras=2, positions=True),
            MemoryPartConfig("summary", dim=32, max_tokens=6, num_cameras=2, positions=True, time=True, required=False),
            MemoryPartConfig("state", dim=9, max_tokens=1, norm=False, required=False),
            MemoryPartConfig(
                "actions", dim=7, max_tokens=8, positions=True, time=True, norm=False, required=False, drop_prob=0.2
            ),
            MemoryPartConfig("text", dim=32, max_tokens=16, positions=True, required=False),
        ],
        flow=FlowConfig(time_sampling="shifted", shift=5.0, train_timesteps=1000, num_steps=10, sample_shift=5.0),
    )


PRESETS = {"paper": paper, "tiny": tiny}
