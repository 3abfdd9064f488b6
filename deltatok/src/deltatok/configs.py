"""The config of every `deltatok` command, torch-free so that `deltatok COMMAND --help` answers without importing
torch: each is a dataclass whose fields are the command's options, with its presets (`paper`, `tiny`) in code. The
commands themselves (`train`, `train_rgb`, `pretrain`, `evaluate`, `bench`, `demo`) import their config from here."""

from dataclasses import dataclass, field
from typing import Self

from deltawam_common.loop import LoopConfig

from deltatok.configuration_deltatok import BackboneConfig, DeltaTokConfig, RGBHeadConfig


@dataclass
class PairConfig:
    source: str = ""  # a folder of videos (class folders allowed) or a LeRobot dataset (local root or repo id)
    camera: str | None = None  # LeRobot camera key; default: every camera of the dataset
    resolution: int = 256
    gap_min_s: float = 1 / 25
    gap_max_s: float = 1 / 3
    crop_scale: tuple[float, float] = (0.6, 1.0)
    crop_ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip: bool = True
    seed: int = 0


@dataclass
class TrainConfig(LoopConfig):
    """`deltatok train`; `init` starts from weights: a save_pretrained folder, an official .bin, or a hub id."""

    data: PairConfig = field(default_factory=PairConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    model: DeltaTokConfig = field(default_factory=DeltaTokConfig)
    out: str = "runs/deltatok"
    steps: int = 1_000_000
    batch_size: int = 128  # per process
    lr: float = 1e-3
    weight_decay: float = 0.01
    grad_clip: float = 0.01
    # Share of pairs trained as black -> frame, the pair behind token 0. The official recipe trains on real pairs only
    # (0.0), which leaves token 0 and recurrent decoding from black untrained.
    black_pair_prob: float = 0.0
    compile: bool = False

    @classmethod
    def paper(cls) -> Self:
        """Official stage 1: 256 px, AdamW 1e-3, 5k warm-up, clip 0.01 (8 GPUs x 128 = batch 1024)."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """A random-init tiny backbone and tokenizer: a CPU run of minutes on generated video."""
        return cls(
            data=PairConfig(resolution=64),
            backbone=BackboneConfig.tiny(),
            model=DeltaTokConfig.tiny(),
            steps=300,
            batch_size=8,
            warmup_steps=20,
            grad_clip=1.0,
            black_pair_prob=0.1,
            num_workers=0,
            save_every=100,
        )


@dataclass
class TrainRGBConfig(LoopConfig):
    """`init` starts from weights: a save_pretrained folder, an official .bin, or a hub id. The frames come as the
    pairs `deltatok train` reads (both frames of each pair are used), so any video folder or LeRobot dataset serves.
    `eval_source` holds the frames the PSNR is measured on; empty: other draws from `data.source`, which are not
    held out (the results say which)."""

    data: PairConfig = field(default_factory=lambda: PairConfig(resolution=512))
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    model: RGBHeadConfig = field(default_factory=RGBHeadConfig)
    out: str = "runs/rgb-head"
    steps: int = 100_000
    batch_size: int = 16  # pairs per process, so 2x as many frames
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup_steps: int = 1000
    grad_clip: float = 1.0
    eval_source: str = ""
    eval_frames: int = 64
    eval_batch: int = 8

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.data.resolution != self.model.image_size:
            raise ValueError(
                f"--data.resolution {self.data.resolution} must equal --model.image-size {self.model.image_size}: the "
                "head is trained on its square grid"
            )
        if self.model.in_size != self.backbone.hidden_size:
            raise ValueError(
                f"--model.in-size {self.model.in_size} != the backbone's width {self.backbone.hidden_size}"
            )
        if self.eval_frames < 1 or self.eval_batch < 1:
            raise ValueError("--eval-frames and --eval-batch must be at least 1")

    @classmethod
    def paper(cls) -> Self:
        """The released head's size on the DINOv3 ViT-B/16 backbone at 512 px; the recipe is ours (the official one
        is not published)."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        """A random-init tiny backbone and head: a CPU run of minutes on generated video."""
        return cls(
            data=PairConfig(resolution=64),
            backbone=BackboneConfig.tiny(),
            model=RGBHeadConfig.tiny(),
            steps=300,
            batch_size=8,
            lr=1e-3,
            warmup_steps=20,
            num_workers=0,
            save_every=100,
            eval_frames=16,
        )


@dataclass
class PretrainConfig(LoopConfig):
    """`deltatok pretrain-backbone`. `backbone` gives the architecture (its size fields; `random_init`) or, with
    `random_init` off, weights to continue from; `data` the frames (each sample is a pair, both frames are used)."""

    data: PairConfig = field(default_factory=lambda: PairConfig(crop_scale=(0.8, 1.0), flip=False))
    backbone: BackboneConfig = field(default_factory=BackboneConfig.tiny)
    mask_ratio: float = 0.4
    """share of patches replaced by the mask token"""
    visible_weight: float = 0.5
    """weight of the visible patches' reconstruction against the masked ones'"""
    normalise_pixels: bool = True
    """targets normalised per patch (mean 0, unit variance)"""
    dense_classes: int = 0
    """> 0: the supervised dense objective on label classes 1 .. dense_classes (0 is background); needs labels"""
    dense_cells: int = 4
    """sub-cells per patch side the dense head predicts"""
    dense_weight: float = 1.0
    out: str = "runs/pretrain-backbone"
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup_steps: int = 100
    grad_clip: float = 1.0
    bf16: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.mask_ratio < 1:
            raise ValueError(f"mask_ratio must be in [0, 1), got {self.mask_ratio}")
        if self.visible_weight < 0 or (self.mask_ratio == 0 and self.visible_weight == 0):
            raise ValueError("visible_weight must be >= 0, and > 0 when nothing is masked (there would be no loss)")

    @classmethod
    def paper(cls) -> Self:
        """The built-in task's backbone (the demo's): the tiny DINOv3 shape with 4 blocks, 96 px renders."""
        return cls(data=PairConfig(resolution=96, crop_scale=(0.8, 1.0), flip=False), backbone=demo_backbone())

    @classmethod
    def tiny(cls) -> Self:
        return cls(data=PairConfig(resolution=32, crop_scale=(0.8, 1.0), flip=False), steps=20, batch_size=4,
                   warmup_steps=2, num_workers=0, save_every=10)  # fmt: skip


def demo_backbone() -> BackboneConfig:
    """The size the built-in task's pretrained backbone has: DINOv3's tiny width (64, what the tiny tokenizer and
    world model take) with four blocks instead of two."""
    return BackboneConfig(random_init=True, hidden_size=64, num_layers=4, num_heads=2, intermediate_size=128)


@dataclass
class EvalConfig:
    tokenizer: str = ""  # a save_pretrained folder, an official .bin, or a hub id
    data: PairConfig = field(default_factory=lambda: PairConfig(crop_scale=(1.0, 1.0), flip=False, seed=12345))
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    num_pairs: int = 256
    batch_size: int = 16
    num_pictures: int = 4
    out: str = "runs/deltatok-eval"
    device: str = "cpu"


@dataclass
class ReconstructConfig:
    video: str = ""
    tokenizer: str = ""  # a save_pretrained folder, an official .bin, or a hub id
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    resolution: int = 256  # frames are resized to a square of this side (a multiple of 16)
    num_frames: int = 8
    stride: int = 3  # take every stride-th frame of the video
    out: str = "runs/deltatok-reconstruct"
    device: str = "cpu"
    # A DINO-to-RGB head (a `deltatok train-rgb` folder, an official .bin, or a hub id such as
    # Amazon-FAR/rgb-head-imagenet): the maps are then also drawn as pictures, with their PSNR against the frames.
    rgb_head: str = ""


PARTS = ("backbone", "encoder", "decoder", "rgb_head")  # what `deltatok bench` can time


@dataclass
class BenchConfig:
    resolutions: list[int] = field(default_factory=lambda: [224, 512])
    batch_sizes: list[int] = field(default_factory=lambda: [1, 8])
    dtypes: list[str] = field(default_factory=lambda: ["fp32", "bf16"])
    parts: list[str] = field(default_factory=lambda: ["backbone", "encoder", "decoder"])  # and rgb_head
    backbone: BackboneConfig = field(default_factory=lambda: BackboneConfig(random_init=True))  # paper size
    model: DeltaTokConfig = field(default_factory=DeltaTokConfig)
    rgb_head: RGBHeadConfig = field(default_factory=RGBHeadConfig)
    warmup: int = 1
    repeats: int = 3
    matmul_size: int = 2048
    device: str = "auto"

    def __post_init__(self) -> None:
        unknown = sorted(set(self.parts) - set(PARTS))
        if unknown:
            raise ValueError(f"unknown --parts {unknown}; parts are {list(PARTS)}")

    @classmethod
    def paper(cls) -> "BenchConfig":
        return cls()

    @classmethod
    def tiny(cls) -> "BenchConfig":
        """Seconds, not minutes: checks that the benchmark runs, measures nothing worth reporting."""
        backbone = BackboneConfig.tiny()
        return cls([32], [2], backbone=backbone, model=DeltaTokConfig.tiny(), rgb_head=RGBHeadConfig.tiny(), warmup=0,
                   repeats=1, matmul_size=128)  # fmt: skip


def demo_training() -> TrainConfig:
    """The tiny preset at 128 px (8 x 8 patch maps), long enough to beat copy-previous clearly."""
    config = TrainConfig.tiny()
    config.data.resolution, config.steps = 128, 300
    return config


@dataclass
class DemoConfig:
    """The whole loop offline: generate videos, train a tiny DeltaTok on them, evaluate, and draw reconstructions."""

    out: str = "runs/demo"
    train: TrainConfig = field(default_factory=demo_training)
    num_videos: int = 4
