"""`WAMConfig`: everything that defines a DeltaWAM policy, with the `paper` preset (DESIGN.md section 4) and `tiny`.

The frozen parts are named by source (a hub id, a local folder, or "" for random weights drawn from `init_seed`):
the DINOv3 backbone, the DeltaTok tokenizer, the DeltaWorld predictor (its start; a trained policy's checkpoint holds
its own copy) and the text encoder. The Action DiT's memory layout is derived from these (widths, patches per view,
cameras, future steps, history length), so it can never disagree with what feeds it.
"""

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from action_dit import ActionDiTConfig, FlowConfig, MemoryPartConfig
from deltawam_common.files import read_json
from deltaworld.configuration_deltaworld import (
    DELTATOK_KINETICS,
    DELTAWORLD_KINETICS,
    DeltaWorldConfig,
    TextEncoderConfig,
)

from deltatok import BackboneConfig, DeltaTokConfig
from deltawam.choices import Conditioning

CONDITIONINGS = ("delta_tokens", "current_dino", "decoded_future_dino")
# `text.model` value for the tiny random T5 encoder, built once into a local folder (no download; tests, demo).
TINY_TEXT = "tiny-random-t5"


# How a trained policy acts: training never reads these, so a change of them needs no retraining.
ACTING_FIELDS = ("flow_steps", "execute", "futures", "ensemble_decay", "ensemble")
# Fields that only change how the trained model is used, so from_pretrained(..., field=value) may set them.
RUNTIME_FIELDS = ("conditioning", "future_steps", *ACTING_FIELDS)


@dataclass
class WAMConfig:
    """A DeltaWAM policy: frozen backbone + tokenizer, DeltaWorld, and the Action DiT over its memory.

    Memory of the DiT (per query): the current DINO patches of every view (the spatial anchor, time 0), the
    `future_steps` predicted delta tokens per view (the dynamic subgoal, times stride/fps * 1..L seconds), the state,
    the `history` executed actions (times -history/fps .. -1/fps), and the instruction's text tokens."""

    # -- frozen parts and the world model --------------------------------------------------------------------------
    backbone: BackboneConfig = field(default_factory=BackboneConfig.paper)
    tokenizer: str = DELTATOK_KINETICS  # DeltaTok folder, official .bin, or hub id; "" = random `tokenizer_config`
    tokenizer_config: DeltaTokConfig = field(default_factory=DeltaTokConfig.paper)
    world: str = DELTAWORLD_KINETICS  # DeltaWorld to start from: folder, official weights, hub id; "" = random
    world_config: DeltaWorldConfig = field(default_factory=DeltaWorldConfig.paper)
    text: TextEncoderConfig = field(default_factory=TextEncoderConfig.paper)  # model "" = no language
    init_seed: int = 0  # seed of every randomly initialised part (tokenizer "", world "", the DiT)
    # -- what the robot gives ----------------------------------------------------------------------------------------
    cameras: tuple[str, ...] = ("agentview", "eye_in_hand")
    resolution: int = 512  # square frames, a multiple of the patch size
    fps: float = 20.0
    state_dim: int = 9
    action_dim: int = 7
    gripper_dims: tuple[int, ...] = (6,)  # thresholded to {-1, +1} (normalised units) by the chunk executor
    # -- the world model's view of time ------------------------------------------------------------------------------
    context: int = 4  # context frames per view
    stride: int = 2  # control steps between consecutive context / future frames (0.1 s at 20 Hz)
    max_future_steps: int = 6  # future slots of the DiT memory (the trained lookahead L)
    future_steps: int = 6  # future steps actually predicted and fed, 0..max_future_steps (changeable at test time)
    conditioning: Conditioning = "delta_tokens"
    # -- the Action DiT and its memory -------------------------------------------------------------------------------
    horizon: int = 16
    history: int = 8  # executed actions in the memory; 0 = none (no "actions" part)
    history_drop: float = 0.2  # training: the whole history is hidden from a sample with this probability
    history_gate_init: float = 0.01  # learned scalar gate on the history actions, starts nearly closed
    use_text: bool = True  # instruction tokens in the DiT memory (when there is a text encoder)
    dit_width: int = 768
    dit_depth: int = 12
    dit_heads: int = 12
    dit_mlp_ratio: float = 4.0
    flow_shift: float = 5.0  # shifted training law and sampling grid (the official shift 5)
    flow_train_timesteps: int = 1000
    # -- acting ----------------------------------------------------------------------------------------------------
    flow_steps: int = 10  # Euler steps per chunk
    execute: int = 8  # actions executed per query (the query period)
    futures: int = 1  # chunks sampled per query, each on its own sampled future if the policy has one; their mean acts
    ensemble_decay: float = 0.1  # temporal ensembling weight exp(-decay * age): newer chunks weigh more
    ensemble: bool = True

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        self.gripper_dims = tuple(int(d) for d in self.gripper_dims)
        if self.conditioning not in CONDITIONINGS:
            raise ValueError(f"conditioning must be one of {CONDITIONINGS}, got {self.conditioning!r}")
        if not 0 <= self.future_steps <= self.max_future_steps:
            raise ValueError(
                f"future_steps must be in 0..{self.max_future_steps} (max_future_steps), got {self.future_steps}"
            )
        if self.resolution % self.backbone.patch_size:
            raise ValueError(
                f"resolution {self.resolution} is not a multiple of the patch size {self.backbone.patch_size}"
            )
        if not self.cameras:
            raise ValueError("at least one camera is needed")
        if len(self.cameras) > self.world_config.max_cameras:
            raise ValueError(
                f"{len(self.cameras)} cameras, but world_config.max_cameras is {self.world_config.max_cameras}"
            )
        if self.futures < 1:
            raise ValueError(f"futures must be >= 1, got {self.futures}")
        if not 1 <= self.execute <= self.horizon:
            raise ValueError(f"execute must be in 1..horizon ({self.horizon}), got {self.execute}")
        for name in ("context", "stride", "horizon", "flow_steps", "state_dim", "action_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.history < 0:
            raise ValueError(f"history must be >= 0, got {self.history}")
        if self.tokenizer_config.hidden_size != self.world_config.token_dim:
            raise ValueError(
                f"tokenizer width {self.tokenizer_config.hidden_size} != world_config.token_dim "
                f"{self.world_config.token_dim}"
            )
        if self.tokenizer_config.hidden_size != self.backbone.hidden_size:
            raise ValueError(
                f"tokenizer width {self.tokenizer_config.hidden_size} != backbone width {self.backbone.hidden_size}"
            )
        if any(not -self.action_dim <= d < self.action_dim for d in self.gripper_dims):
            raise ValueError(f"gripper_dims {self.gripper_dims} outside the action width {self.action_dim}")

    # -- derived quantities ------------------------------------------------------------------------------------------
    @property
    def num_views(self) -> int:
        return len(self.cameras)

    @property
    def num_patches(self) -> int:
        return (self.resolution // self.backbone.patch_size) ** 2

    @property
    def dt(self) -> float:
        """Seconds between consecutive context (and future) frames."""
        return self.stride / self.fps

    def at_fps(self, fps: float) -> Self:
        """This policy on frames recorded at `fps`: the stride keeps the spacing `dt` in seconds (0.1 s is stride 2
        at 20 Hz, stride 1 at 10 Hz), so DeltaWorld sees the time steps it was trained on. The action horizon, the
        history and the query period stay counted in control steps, one per frame."""
        frames = self.dt * fps
        if fps <= 0 or round(frames) < 1 or not math.isclose(frames, round(frames), abs_tol=1e-6):
            raise ValueError(f"at {fps:g} fps the context spacing of {self.dt:g} s is {frames:g} frames, not a whole "
                             "number: set the stride (frames between context frames) yourself")  # fmt: skip
        return dataclasses.replace(self, fps=float(fps), stride=round(frames))

    @property
    def has_text(self) -> bool:
        return bool(self.text.model)

    @property
    def uses_future(self) -> bool:
        """Whether the DiT's memory holds DeltaWorld's forecast."""
        return self.conditioning != "current_dino" and self.future_steps > 0

    def context_times(self) -> list[float]:
        """Seconds of the context frames relative to now: -(context-1)*dt .. 0."""
        return [(i - self.context + 1) * self.dt for i in range(self.context)]

    def future_times(self, steps: int | None = None) -> list[float]:
        return [(i + 1) * self.dt for i in range(self.max_future_steps if steps is None else steps)]

    def dit_config(self) -> ActionDiTConfig:
        """The Action DiT, its memory layout derived from the parts that feed it."""
        v, d, td = self.num_views, self.backbone.hidden_size, self.world_config.token_dim
        parts = [
            MemoryPartConfig("patches", dim=d, max_tokens=self.num_patches, num_cameras=v, positions=True),
            MemoryPartConfig(
                "summary",
                dim=td,
                max_tokens=self.max_future_steps,
                num_cameras=v,
                positions=True,
                time=True,
                required=False,
            ),
        ]
        if self.conditioning == "decoded_future_dino":  # the ablation: decoded future maps, a part of its own
            parts.append(
                MemoryPartConfig(
                    "future_dino",
                    dim=d,
                    max_tokens=self.max_future_steps * self.num_patches,
                    num_cameras=v,
                    positions=True,
                    time=True,
                    required=False,
                )
            )
        parts.append(MemoryPartConfig("state", dim=self.state_dim, max_tokens=1, norm=False, required=False))
        if self.history:
            parts.append(
                MemoryPartConfig(
                    "actions",
                    dim=self.action_dim,
                    max_tokens=self.history,
                    positions=True,
                    time=True,
                    norm=False,
                    required=False,
                    drop_prob=self.history_drop,
                )
            )
        if self.has_text and self.use_text:
            parts.append(
                MemoryPartConfig(
                    "text",
                    dim=self.world_config.text_dim,
                    max_tokens=self.text.max_length,
                    positions=True,
                    required=False,
                )
            )
        flow = FlowConfig(
            time_sampling="shifted",
            shift=self.flow_shift,
            train_timesteps=self.flow_train_timesteps,
            num_steps=self.flow_steps,
            sample_shift=self.flow_shift,
        )
        return ActionDiTConfig(
            horizon=self.horizon,
            action_dim=self.action_dim,
            width=self.dit_width,
            depth=self.dit_depth,
            num_heads=self.dit_heads,
            mlp_ratio=self.dit_mlp_ratio,
            memory=parts,
            flow=flow,
        )

    # -- serialisation -----------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"WAMConfig: unknown fields {unknown}; known fields are {sorted(names)}")
        data = dict(data)
        nested = {
            "backbone": BackboneConfig,
            "tokenizer_config": DeltaTokConfig,
            "world_config": DeltaWorldConfig,
            "text": TextEncoderConfig,
        }
        for key, kind in nested.items():
            if isinstance(data.get(key), dict):
                data[key] = kind.from_dict(data[key])
        for key in ("cameras", "gripper_dims"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Self:
        return cls.from_dict(read_json(path))

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)

    # -- presets -----------------------------------------------------------------------------------------------------
    @classmethod
    def paper(cls) -> Self:
        """DESIGN.md section 4: DINOv3 ViT-B/16 at 512 (32 x 32 patches per view), agentview + eye_in_hand, DeltaTok
        12 + 12 x 768 (deltatok-kinetics), DeltaWorld 12 x 768 from deltaworld-kinetics with T5-base AdaLN, 4 context
        frames at stride 2 of 20 Hz, 6 future steps, Action DiT 12 x 768 / 12 heads, H = 16, A = 7, 9-d state + 8
        executed actions, 10 Euler steps, 8 actions executed per query, age-decay 0.1."""
        return cls()

    @classmethod
    def paper_offline(cls) -> Self:
        """The paper's architecture with random weights everywhere (parameter counts, benchmarks; no download).
        The text encoder stays named (T5-base); `deltawam info` counts it from its known architecture."""
        return cls(backbone=dataclasses.replace(BackboneConfig.paper(), random_init=True), tokenizer="", world="")

    @classmethod
    def tiny(cls) -> Self:
        """Toy widths with random weights and a tiny random T5: runs fully offline on a CPU in milliseconds per
        step. 64 px frames (4 x 4 patches per view), backbone/tokenizer 64 wide, DeltaWorld 128, DiT 2 x 64."""
        return cls(
            backbone=BackboneConfig.tiny(),
            tokenizer="",
            tokenizer_config=DeltaTokConfig.tiny(),
            world="",
            world_config=DeltaWorldConfig.tiny(),
            text=TextEncoderConfig(model=TINY_TEXT, max_length=16),
            resolution=64,
            dit_width=64,
            dit_depth=2,
            dit_heads=4,
        )
