"""`DeltaWAMConfig`: the LeRobot policy config of type `deltawam` (`--policy.type=deltawam`).

It names a `WAMConfig` preset and the fields that matter to override; `wam_config()` builds the `WAMConfig` the
policy runs: cameras, state and action widths from the dataset's features, a trained `world` folder's architecture and
frozen parts from its pipeline.json, and `fps` for data recorded at another rate than the preset's 20 Hz (the stride
then keeps the context spacing in seconds: `--policy.fps=10` gives stride 1). A saved policy is rebuilt from the
`WAMConfig` it saved, not from these fields, so it loads wherever its training folders are not.

The delta indices follow the training sample layout of `deltawam.data` (frames -6..+12 at stride 2, actions -8..15),
so `lerobot-train` loads exactly what `DeltaWAM.loss` needs. Normalisation is LeRobot's processors' (state mean/std,
actions min-max: `deltawam.processing.NORM_MAP`, the steps `DeltaWAM` itself runs outside LeRobot); the policy inside
sees normalised values only, and the statistics live once, in the processors' files.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.optim.schedulers import ConstantWithWarmupSchedulerConfig

from deltawam.configuration_deltawam import WAMConfig
from deltawam.data.layout import IMAGE_PREFIX, SampleLayout
from deltawam.parts import config_from_world
from deltawam.processing import NORM_MAP

PRESETS = ("paper", "paper_offline", "tiny")


@PreTrainedConfig.register_subclass("deltawam")
@dataclass
class DeltaWAMConfig(PreTrainedConfig):
    preset: str = "paper"  # WAMConfig preset: paper | paper_offline | tiny
    # -- overrides of the preset (None / empty: the preset's value) ------------------------------------------------
    cameras: list[str] = field(default_factory=list)  # camera names in view order; empty: the dataset's cameras
    resolution: int | None = None  # frames are resized to it (square)
    backbone: str | None = None  # DINOv3: hub id or local folder
    tokenizer: str | None = None  # DeltaTok: folder, official .bin or hub id
    world: str | None = None  # DeltaWorld to start from (a stage-1 folder, or official weights)
    text_model: str | None = None  # frozen text encoder ("" = no language)
    fps: float | None = None  # the dataset's frame rate (the stride then keeps the preset's spacing in seconds)
    context: int | None = None
    stride: int | None = None  # frames between context frames
    max_future_steps: int | None = None  # the trained lookahead L (DiT memory slots)
    future_steps: int | None = None  # future steps fed at inference (0..max_future_steps)
    conditioning: str | None = None  # delta_tokens | current_dino | decoded_future_dino
    chunk_size: int | None = None  # the action horizon H
    history: int | None = None  # executed actions in the memory
    n_action_steps: int | None = None  # actions executed per query (WAMConfig.execute)
    futures: int | None = None  # chunks sampled per query, the chunk their mean (WAMConfig.futures)
    flow_steps: int | None = None
    init_seed: int | None = None  # of the randomly initialised parts; None: drawn from torch's generator, then saved
    # select_action / predict_action_chunk: "fp32", or "bf16" (autocast over the fp32 weights training updates)
    inference_precision: str = "fp32"
    # select_action / predict_action_chunk: the whole query as one graph (OnlinePolicy's graph; a CUDA graph on CUDA)
    inference_graph: bool = False
    # -- stage-2 training ------------------------------------------------------------------------------------------
    num_rollouts: int = 8
    p_oracle: float = 0.5
    optimizer_lr: float = 5e-5
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 500
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            **{feature.name: mode for feature, mode in NORM_MAP.items()},
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {self.preset!r}")
        self.cameras = list(self.cameras)
        if self.inference_precision not in ("fp32", "bf16"):  # bf16 weights would cast the weights being trained
            raise ValueError(f"inference_precision must be 'fp32' or 'bf16', got {self.inference_precision!r}")
        self.wam_config()  # fail now on an invalid combination

    # -- the WAMConfig ---------------------------------------------------------------------------------------------
    def feature_cameras(self) -> list[str]:
        """The cameras the policy reads: `cameras`, else the image features' names in their order."""
        if self.cameras:
            return list(self.cameras)
        return [k.removeprefix(IMAGE_PREFIX) for k in (self.input_features or {}) if k.startswith(IMAGE_PREFIX)]

    def wam_config(self) -> WAMConfig:
        """The preset, then the trained world's folder (its architecture and the frozen parts its pipeline.json
        names), then the fps, then every other override given."""
        base = getattr(WAMConfig, self.preset)()
        if self.world is not None and Path(self.world).is_dir():
            base = config_from_world(base, self.world)
        if self.fps is not None:
            base = base.at_fps(self.fps)
        changes = {}
        simple = {"resolution": "resolution", "tokenizer": "tokenizer", "world": "world", "context": "context",
                  "stride": "stride", "max_future_steps": "max_future_steps", "future_steps": "future_steps",
                  "conditioning": "conditioning", "chunk_size": "horizon", "history": "history",
                  "n_action_steps": "execute", "flow_steps": "flow_steps", "init_seed": "init_seed",
                  "futures": "futures"}  # fmt: skip
        for ours, theirs in simple.items():
            if getattr(self, ours) is not None:
                changes[theirs] = getattr(self, ours)
        if "max_future_steps" in changes and "future_steps" not in changes:
            changes["future_steps"] = min(base.future_steps, changes["max_future_steps"])
        if self.backbone is not None:
            changes["backbone"] = dataclasses.replace(base.backbone, model=self.backbone)
        if self.text_model is not None:
            changes["text"] = dataclasses.replace(base.text, model=self.text_model)
        cameras = self.feature_cameras()
        if cameras:
            changes["cameras"] = tuple(cameras)
        if self.robot_state_feature is not None:
            changes["state_dim"] = int(self.robot_state_feature.shape[0])
        if self.action_feature is not None:
            changes["action_dim"] = int(self.action_feature.shape[0])
            dims = tuple(d for d in base.gripper_dims if -changes["action_dim"] <= d < changes["action_dim"])
            changes["gripper_dims"] = dims
        return dataclasses.replace(base, **changes)

    def runtime_overrides(self) -> dict:
        """The test-time settings this config gives (`WAMConfig` names), which a saved policy takes over its own."""
        names = {"conditioning": "conditioning", "future_steps": "future_steps", "n_action_steps": "execute",
                 "flow_steps": "flow_steps", "futures": "futures"}  # fmt: skip
        return {theirs: getattr(self, ours) for ours, theirs in names.items() if getattr(self, ours) is not None}

    @property
    def layout(self) -> SampleLayout:
        return SampleLayout.of(self.wam_config())

    # -- what LeRobot reads ----------------------------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int]:
        return self.layout.frame_offsets  # every observation.* key (v0.6.1): the state too; the policy takes "now"

    @property
    def action_delta_indices(self) -> list[int]:
        return self.layout.action_offsets  # the executed history, then the chunk

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                           grad_clip_norm=self.optimizer_grad_clip_norm)  # fmt: skip

    def get_scheduler_preset(self) -> ConstantWithWarmupSchedulerConfig:
        return ConstantWithWarmupSchedulerConfig(num_warmup_steps=self.scheduler_warmup_steps)

    def validate_features(self) -> None:
        """The features LeRobot derived from the dataset or env must hold the cameras (square images), a state and
        an action."""
        images = {k.removeprefix(IMAGE_PREFIX): f for k, f in self.image_features.items()}
        cameras = self.feature_cameras()
        missing = [c for c in cameras if c not in images]
        if not cameras or missing:
            raise ValueError(f"DeltaWAM needs the cameras {cameras or '(none given)'}; the features have "
                             f"{sorted(images)}: set --policy.cameras or --rename_map")  # fmt: skip
        for c in cameras:
            shape = tuple(images[c].shape)
            if len(shape) != 3 or shape[0] != 3 or shape[1] != shape[2]:
                raise ValueError(f"camera {c}: DeltaWAM needs square (3, R, R) images, got {shape}")
        if self.robot_state_feature is None or self.action_feature is None:
            raise ValueError("DeltaWAM needs observation.state and action features")
