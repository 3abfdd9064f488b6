"""The config of every `deltaworld` command, torch-free so that `deltaworld COMMAND --help` answers without importing
torch: each is a dataclass whose fields are the command's options, with its presets (`paper`, `tiny`) in code. The
commands themselves (`train`, `evaluate`, `predict`, `bench`, `demo`) import their config from here."""

import dataclasses
from dataclasses import dataclass, field
from typing import Annotated, Self

import tyro
from deltatok.configs import TrainConfig as TokenizerTrainConfig
from deltawam_common.loop import LoopConfig

from deltatok import BackboneConfig
from deltaworld.configuration_deltaworld import (
    DELTATOK_KINETICS,
    DELTAWORLD_KINETICS,
    DeltaWorldConfig,
    TextEncoderConfig,
)


@dataclass
class ClipConfig:
    sources: list[str] = field(default_factory=list)  # video folders and/or LeRobot datasets (local roots or repo ids)
    cameras: list[str] | None = None  # LeRobot cameras in view order (`front` or `observation.images.front`); None: all
    num_frames: int = 8
    resolution: int = 512
    gap_s: tuple[float, float] = (1 / 25, 1 / 3)  # each gap drawn uniformly, then snapped to >= 1 whole frame
    fixed_stride: int = 0  # > 0: every gap is exactly this many frames (gap_s is then ignored)
    augment: bool = True  # one random resized crop + flip per clip; off for cached tokens (frozen work is reused)
    crop_scale: tuple[float, float] = (0.6, 1.0)
    crop_ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip: bool = True
    balance_sources: bool = True  # draw the source uniformly first (suite-balanced), then an episode within it
    seed: int = 0


@dataclass
class TrainConfig(LoopConfig):
    """`deltaworld train`; `init`: None (from scratch), a DeltaWorld folder, or official weights (.bin / hub id)."""

    data: ClipConfig = field(default_factory=ClipConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    tokenizer: str = DELTATOK_KINETICS  # frozen DeltaTok: save_pretrained folder, official .bin, or hub id
    model: DeltaWorldConfig = field(default_factory=DeltaWorldConfig.kinetics)
    # Frozen T5 for instructions (hub id or folder); model "" = unconditioned (video pretraining).
    text: TextEncoderConfig = field(default_factory=lambda: TextEncoderConfig(model=""))
    cache: str | None = None  # token-cache folder: built there on first use, then training reads tokens, never frames
    out: str = "runs/deltaworld"
    steps: int = 300_000
    batch_size: int = 32  # clips per process
    lr: float = 1e-4
    weight_decay: float = 0.4
    grad_clip: float = 0.0  # 0: no clipping
    num_candidates: int = 256  # Best-of-Many K
    candidate_chunk: int = 64  # candidates per no-grad scoring forward (memory bound)
    loss_beta: float = 0.1


@dataclass
class PretrainConfig(TrainConfig):
    @classmethod
    def paper(cls) -> Self:
        """The official Kinetics recipe: 8 frames at 512, gaps U(1/25, 1/3) s, crop (0.6, 1) + flip, AdamW 1e-4,
        wd 0.4, 5k warm-up, K = 256 (32 GPUs x 32 clips)."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """Random tiny backbone, tiny model: minutes on a CPU with generated videos (tokenizer: pass a folder)."""
        return cls(
            data=ClipConfig(num_frames=6, resolution=64, crop_scale=(0.8, 1.0)),
            backbone=BackboneConfig.tiny(),
            tokenizer="",
            model=dataclasses.replace(DeltaWorldConfig.tiny(), text_dim=0),
            steps=200, batch_size=8, warmup_steps=20, num_candidates=32, candidate_chunk=32, num_workers=0,
            save_every=100, log_every=10, bf16=False,
        )  # fmt: skip


@dataclass
class FinetuneConfig(TrainConfig):
    @classmethod
    def paper(cls) -> Self:
        """DeltaWAM's LIBERO adaptation: official Kinetics weights, 2 views, 10 frames at 512, gaps (1/20, 1/3) s,
        crop (0.8, 1), no flip, T5-base instructions, lr 1e-4, 1k warm-up, clip 0.5, 50k steps, 32 clips per GPU x
        32 micro-batches per step (the paper's Table of training hyperparameters)."""
        return cls(
            data=ClipConfig(num_frames=10, gap_s=(1 / 20, 1 / 3), crop_scale=(0.8, 1.0), flip=False),
            model=DeltaWorldConfig.paper(),
            text=TextEncoderConfig.paper(),
            init=DELTAWORLD_KINETICS,
            steps=50_000, batch_size=32, grad_accum=32, warmup_steps=1000, grad_clip=0.5,
        )  # fmt: skip

    @classmethod
    def tiny(cls) -> Self:
        return cls(
            data=ClipConfig(num_frames=6, resolution=64, gap_s=(1 / 20, 1 / 10), augment=False, flip=False),
            backbone=BackboneConfig.tiny(),
            tokenizer="",
            model=DeltaWorldConfig.tiny(),
            text=TextEncoderConfig(model=""),
            steps=200, batch_size=8, warmup_steps=20, grad_clip=0.5, num_candidates=32, candidate_chunk=32,
            num_workers=0, save_every=100, log_every=10, bf16=False,
        )  # fmt: skip


@dataclass
class EvalConfig:
    data: ClipConfig = field(default_factory=lambda: ClipConfig(augment=False, seed=1))
    world: str = DELTAWORLD_KINETICS  # a trained DeltaWorld folder, or official weights
    tokenizer: str = ""  # empty: the world folder's pipeline.json, else deltatok-kinetics
    backbone: str = ""  # DINOv3 hub id or folder; empty: pipeline.json, else ViT-B/16
    text: str = ""  # T5 hub id or folder; empty: pipeline.json (none for video models)
    context: int = 4
    horizon: int = 6
    samples: int = 20  # K for best-of-K and mean-of-K (official eval: 20)
    num_clips: int = 64
    batch_size: int = 8
    out: str = "runs/deltaworld-eval"
    device: str = "cpu"
    # A DINO-to-RGB head for the backbone in use (a `deltatok train-rgb` folder, or official weights): the forecasts
    # are then also scored as pictures (PSNR per horizon, `rgb` in metrics.json) and drawn (`futures-rgb.png`).
    rgb_head: str = ""
    rgb_clips_shown: int = 4


@dataclass
class PredictConfig:
    video: Annotated[str, tyro.conf.Positional]  # any video file FFmpeg reads
    context: int = 4  # frames given to the model
    horizon: int = 6  # future frames to sample
    samples: int = 8
    stride: int = 2  # frames of the video between two used frames
    start_s: float = 0.0  # where the context starts in the video, seconds
    world: str = DELTAWORLD_KINETICS  # a trained DeltaWorld folder, or official weights
    tokenizer: str = ""  # empty: the world folder's pipeline.json, else deltatok-kinetics
    backbone: str = ""  # DINOv3 hub id or folder; empty: pipeline.json, else ViT-B/16
    text: str = ""  # T5 hub id or folder; empty: pipeline.json
    instruction: str = ""  # for language-conditioned models
    resolution: int = 0  # 0: the world's training resolution (512 for the official model)
    out: str = "predictions"
    device: str = "cpu"
    seed: int = 0
    # A DINO-to-RGB head for the backbone in use (a `deltatok train-rgb` folder, or official weights such as
    # Amazon-FAR/rgb-head-imagenet): predicted futures are then drawn as pictures. Empty: PCA pictures only.
    rgb_head: str = ""


@dataclass
class BenchConfig:
    model: DeltaWorldConfig = field(default_factory=DeltaWorldConfig.paper)
    batch_size: int = 8  # clips per training step
    num_frames: int = 8
    num_views: int = 2
    candidates: list[int] = field(default_factory=lambda: [1, 256])
    candidate_chunk: int = 64
    context: int = 4  # rollout: context frames per view
    horizon: int = 6
    rollout_samples: list[int] = field(default_factory=lambda: [1, 8])
    text_tokens: int = 16  # instruction length fed to the language modulation
    bf16: bool = False  # autocast; on CPUs without bf16 matrix units fp32 is faster
    warmup: int = 1
    repeats: int = 3
    flops: bool = True  # count each case's FLOPs (one more call per case)
    threads: int = 0  # torch threads per case; 0: torch's default. On a shared machine fewer threads than cores avoid
    # oversubscription, which slows many small ops (the K=1 step) far more than large matrix products
    matmul_size: int = 2048  # the reference matrix product
    device: str = "auto"


def demo_tokenizer() -> TokenizerTrainConfig:
    """The tiny tokenizer, trained so that its token carries motion (measured on held-out generated clips, see the
    README): LayerScale 1.0 (2 blocks need no near-identity start), 3000 steps, pairs 1/25-1/3 s apart, and no black
    pairs (the demo never decodes from black; they pull the token towards whole-frame appearance)."""
    config = TokenizerTrainConfig.tiny()
    config.model = dataclasses.replace(config.model, layer_scale_init=1.0)
    return dataclasses.replace(config, steps=3000, black_pair_prob=0.0, save_every=500, log_every=50)


def demo_finetune() -> FinetuneConfig:
    """The tiny fine-tuning preset, with gaps of 1-4 frames (1/20-1/5 s): long enough to move the shapes by more
    than the tokenizer's own error."""
    config = FinetuneConfig.tiny()
    config.data = dataclasses.replace(config.data, gap_s=(1 / 20, 1 / 5))
    return dataclasses.replace(config, steps=600, save_every=200)


@dataclass
class DemoConfig:
    out: str = "runs/deltaworld-demo"
    tokenizer: TokenizerTrainConfig = field(default_factory=demo_tokenizer)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig.tiny)
    finetune: FinetuneConfig = field(default_factory=demo_finetune)
    num_videos: int = 48  # scene diversity: with 6 scenes the tokenizer learns them by heart and fails on new ones
    num_episodes: int = 24
    eval_clips: int = 32
    robot: bool = True
    """also the robot part: fine-tuning with instructions on a generated LeRobot dataset (needs `deltaworld[lerobot]`;
    without it the demo says so in one line and runs the video part)"""
    threads: int = 1  # torch threads: the tiny models' ops are too small to split, and a 2nd thread on a busy machine
    # costs more than it gives (a tokenizer step: 0.10 s with 1 thread, 1.45 s with 2, at load ~8 on 2 cores)

    @classmethod
    def paper(cls) -> "DemoConfig":
        return cls()
