"""The config of every `deltawam` command that has no torch-free module of its own (`deltawam.demo.config`,
`deltawam.evaluate`, `deltawam.deploy`, `deltawam.data.record` are): torch-free, so that `deltawam COMMAND --help`
answers without importing torch. Each is a dataclass whose fields are the command's options, with its presets
(`paper`, `tiny`) in code; the commands import their config from here."""

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Literal, Self, get_args

from deltatok.configs import PairConfig, PretrainConfig, demo_backbone
from deltawam_common.loop import LoopConfig
from deltawam_envs.pickplace_scene import SEGMENTS

from deltatok import BackboneConfig
from deltawam.choices import Mode, Precision
from deltawam.configuration_deltawam import WAMConfig

if TYPE_CHECKING:
    import torch


@dataclass
class WorldStageConfig:
    sources: list[str] = field(default_factory=list)  # LeRobot v3 datasets (folders or hub ids), drawn equally often
    model: WAMConfig = field(default_factory=WAMConfig.paper)  # cameras, resolution, backbone, tokenizer, world, text
    out: str = "runs/world"
    steps: int = 50_000
    batch_size: int = 32  # clips per process per micro-batch
    grad_accum: int = 32  # micro-batches per optimiser step (the paper: 32 x 32)
    lr: float = 1e-4
    weight_decay: float = 0.4
    warmup_steps: int = 1000
    grad_clip: float = 0.5
    num_candidates: int = 256  # Best-of-Many K
    candidate_chunk: int = 64
    gap_s: tuple[float, float] = (1 / 20, 1 / 3)  # gaps between clip frames, drawn per gap (seconds)
    fixed_stride: int = 0  # > 0: every gap is this many frames instead (e.g. the policy's stride)
    augment: bool = True  # one random resized crop per clip (no flip: left/right matters to a robot)
    crop_scale: tuple[float, float] = (0.8, 1.0)
    cache: str | None = None  # deltaworld token cache folder (needs --no-augment)
    bf16: bool = True
    num_workers: int = 4
    log_every: int = 10
    save_every: int = 1000
    resume: bool = False
    device: str = "auto"
    seed: int = 0

    @classmethod
    def paper(cls) -> Self:
        """DESIGN.md section 4, stage 1 (and the official LIBERO adaptation: deltaworld-kinetics start, 2 views,
        10 frames at 512, gaps (1/20, 1/3) s, crop (0.8, 1), T5-base): AdamW lr 1e-4, wd 0.4, warm-up 1000, clip 0.5,
        batch 32 x accumulation 32."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        return cls(
            model=WAMConfig.tiny(),
            steps=20,
            batch_size=4,
            grad_accum=1,
            warmup_steps=5,
            num_candidates=8,
            candidate_chunk=8,
            gap_s=(1 / 20, 1 / 10),
            augment=False,
            bf16=False,
            num_workers=0,
            log_every=5,
            save_every=10,
        )


@dataclass
class PolicyStageConfig(LoopConfig):
    sources: list[str] = field(default_factory=list)  # LeRobot v3 datasets: local folders or hub repo ids
    model: WAMConfig = field(default_factory=WAMConfig.paper)
    world: str = ""  # a trained DeltaWorld folder (`train world` output): its weights, backbone, tokenizer, text
    init: str = ""  # a DeltaWAM checkpoint folder or hub id to start from (weights only; e.g. suite specialisation)
    out: str = "runs/policy"
    steps: int = 30_000  # optimiser steps
    batch_size: int = 2  # samples per process per micro-batch
    grad_accum: int = 2  # micro-batches per optimiser step
    lr: float = 5e-5
    weight_decay: float = 0.01
    warmup_steps: int = 500
    grad_clip: float = 1.0
    num_rollouts: int = 8  # DeltaWorld branches per sample (one batched rollout)
    p_oracle: float = 0.5  # probability of conditioning on the oracle branch instead of a random one
    cache: str = ""  # frame-cache root (one folder per source): anchor maps and tokens computed once, no video
    cache_dtype: str = "float16"  # dtype of the cached DINO maps
    cache_memory_gb: float = 4.0  # a source's frame cache is held in memory (per process) when it fits in this
    balance_sources: bool = True  # draw the source uniformly first (suite-balanced), then a frame within it

    @classmethod
    def paper(cls) -> Self:
        """DESIGN.md section 4, stage 2: AdamW lr 5e-5, wd 0.01, warm-up 500, batch 2 x accum 2 per GPU, clip 1.0,
        8 rollouts, p_oracle 0.5."""
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        return cls(
            model=WAMConfig.tiny(),
            steps=20,
            batch_size=2,
            grad_accum=2,
            lr=1e-3,
            warmup_steps=5,
            num_rollouts=4,
            bf16=False,
            num_workers=0,
            log_every=5,
            save_every=10,
        )


def task_recipe() -> PretrainConfig:
    """The built-in task's recipe: the demo backbone's size at 96 px, masked image modelling with the dense
    segmentation objective (README: the probe table measures both against random init)."""
    return PretrainConfig(data=PairConfig(resolution=96, flip=False), backbone=demo_backbone(), steps=2500,
                          batch_size=32, dense_classes=len(SEGMENTS) - 1, dense_weight=100.0, num_workers=0,
                          save_every=500, out="runs/backbone")  # fmt: skip


@dataclass
class BackboneStageConfig:
    pretrain: PretrainConfig = field(default_factory=task_recipe)
    """the pretraining recipe (deltatok's `PretrainConfig`; its `data.resolution` is the renders')"""
    episodes: int = 150
    """exploring episodes rendered (seeds from `seed`)"""
    seed: int = 500_000
    """first render seed: apart from the demonstrations' (0 ...) and the evaluation's"""
    every: int = 2
    """keep every n-th control step"""
    random_prob: float = 0.05
    """`ExploringExpert`'s chance per step of starting a random-motion segment"""

    @classmethod
    def tiny(cls) -> "BackboneStageConfig":
        recipe = dataclasses.replace(task_recipe(), data=PairConfig(resolution=32, flip=False), steps=30,
                                     batch_size=4, warmup_steps=3, save_every=15)  # fmt: skip
        return cls(pretrain=recipe, episodes=2, every=6)


@dataclass
class ProbeConfig:
    """Which backbone to probe (`backbone.model` a folder in transformers' DINOv3 format, or `random_init`), on how
    many renders of the built-in task, and where the results go."""

    backbone: BackboneConfig = field(default_factory=BackboneConfig.tiny)
    out: str = "runs/probe"
    resolution: int = 96
    fit_episodes: int = 40
    """layouts the probe is fitted on (seeds from `fit_seed`)"""
    test_episodes: int = 20
    """held-out layouts it is scored on (seeds from `test_seed`)"""
    fit_seed: int = 200_000
    test_seed: int = 300_000
    every: int = 3
    """keep every n-th control step of an episode"""
    cells: int = 4
    """sub-cells per patch side the probe predicts (4: a 24 x 24 map from 6 x 6 patches at 96 px)"""
    ridge: float = 1.0
    """ridge penalty on the standardised features"""
    random_prob: float = 0.05
    """`ExploringExpert`'s chance per step of a random-motion segment"""
    device: str = "cpu"

    @classmethod
    def tiny(cls) -> "ProbeConfig":
        return cls(resolution=32, fit_episodes=2, test_episodes=1, every=10)


@dataclass
class BenchConfig:
    """`deltawam bench` (protocol: `deltawam.bench`)."""

    model: WAMConfig = field(default_factory=WAMConfig.paper_offline)
    precisions: list[Precision] | None = None
    """fp32; bf16 (autocast over fp32 weights); bf16-weights (bf16-resident weights + autocast, CUDA only). None:
    fp32 and bf16, and bf16-weights on CUDA"""
    modes: list[Mode] = field(default_factory=lambda: ["eager", "compile"])
    device: str = "auto"  # auto (cuda when there is one), cpu, cuda, cuda:1
    warmup: int | None = None  # untimed calls per stage; default 5 on CUDA, on CPU 1 (eager) or 2 (compile, graph)
    repeats: int | None = None  # timed calls per stage; default 20 on CUDA, 3 on CPU
    text_tokens: int = 16  # length of the (cached) encoded instruction
    matmul_size: int = 2048  # n of the n^3 matrix product that gives the machine's rate
    threads: int | None = None  # torch CPU threads (default: torch's)
    seed: int = 0
    out: str = "runs/bench"  # bench.json (every record, the machine, the configs) and bench.md (the tables)

    @classmethod
    def paper(cls) -> "BenchConfig":
        return cls()

    @classmethod
    def tiny(cls) -> "BenchConfig":
        """Seconds, not minutes: checks that the benchmark runs end to end, measures nothing worth reporting."""
        return cls(model=WAMConfig.tiny(), modes=["eager"], warmup=1, repeats=2, matmul_size=128)

    def resolved_device(self) -> str:
        import torch

        if self.device == "auto":
            return "cuda" if torch.cuda.is_available() else "cpu"
        return self.device

    def resolved_precisions(self) -> list[str]:
        if self.precisions is not None:
            return list(self.precisions)
        return ["fp32", "bf16"] + (["bf16-weights"] if self.resolved_device().startswith("cuda") else [])

    def resolved_counts(self, device: "torch.device", mode: str = "eager") -> tuple[int, int]:
        cuda = device.type == "cuda"
        warmup = self.warmup if self.warmup is not None else (5 if cuda else 1 if mode == "eager" else 2)
        repeats = self.repeats if self.repeats is not None else (20 if cuda else 3)
        return warmup, repeats

    def check(self) -> None:
        """The refusals that need the machine (its devices), made when the benchmark runs."""
        import torch

        device = self.resolved_device()
        for p in self.resolved_precisions():
            if p not in get_args(Precision):
                raise ValueError(f"unknown precision {p!r}; choose from {list(get_args(Precision))}")
            if p == "bf16-weights" and not device.startswith("cuda"):
                raise ValueError(f"precision {p!r} needs --device cuda (bf16-resident weights); on the CPU use bf16")
        for m in self.modes:
            if m not in get_args(Mode):
                raise ValueError(f"unknown mode {m!r}; choose from {list(get_args(Mode))}")
        if not self.resolved_precisions() or not self.modes:
            raise ValueError("give at least one precision and one mode")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device {device!r} asked for, but torch sees no CUDA device on this machine")
        if (self.warmup is not None and self.warmup < 0) or (self.repeats is not None and self.repeats < 1):
            raise ValueError("warmup must be >= 0 and repeats >= 1")


Peer = Literal["act", "diffusion", "smolvla", "pi0"]


@dataclass
class BatchBenchConfig:
    """`deltawam bench batch` (protocol: `deltawam.bench.batch`): B environments through one model, batched against
    one at a time. Presets: `tiny` (the default; the CPU figures) and `paper` (the paper's architecture with random
    weights, on CUDA: what the GPU check measures)."""

    PRESETS: ClassVar[tuple[str, ...]] = ("tiny", "paper")
    model: WAMConfig = field(default_factory=WAMConfig.tiny)
    batches: list[int] = field(default_factory=lambda: [1, 2, 4, 8])
    device: str = "cpu"
    warmup: int = 2
    repeats: int = 5
    threads: int | None = None
    """torch CPU threads (default: torch's)."""
    seed: int = 0
    out: str = "runs/bench-batch"
    """batch.json (every record, the machine) and batch.md (the table)."""

    def __post_init__(self) -> None:
        if not self.batches or min(self.batches) < 1:
            raise ValueError(f"--batches must be one or more sizes >= 1, got {self.batches}")

    @classmethod
    def tiny(cls) -> "BatchBenchConfig":
        return cls()

    @classmethod
    def paper(cls) -> "BatchBenchConfig":
        return cls(model=WAMConfig.paper_offline(), device="cuda", warmup=2, repeats=3)


@dataclass
class PeersConfig:
    """`deltawam bench peers` (protocol: `deltawam.bench.peers`): one chunk query of the policies a user would pick
    instead, from LeRobot with random weights at their default sizes, beside DeltaWAM's, in one process."""

    peers: list[Peer] = field(default_factory=lambda: ["act", "diffusion", "smolvla"])
    """pi0 is left out by default: 4.0 B parameters, 17.6 GB resident in fp32, and its forward needs transformers < 5.6
    (README, Speed and memory)."""
    model: WAMConfig = field(default_factory=WAMConfig.paper_offline)
    """DeltaWAM, timed beside them."""
    resolution: int | None = None
    """Side of the two square camera frames every policy is given; None: DeltaWAM's (`model.resolution`)."""
    device: str = "cpu"
    warmup: int = 1
    repeats: int = 3
    text_tokens: int = 16
    """Length of DeltaWAM's encoded instruction (as `deltawam bench`)."""
    threads: int | None = None
    """torch CPU threads (default: torch's)."""
    seed: int = 0
    out: str = "runs/bench-peers"
    """peers.json (every record, the machine) and peers.md (the table)."""

    @classmethod
    def paper(cls) -> "PeersConfig":
        return cls()

    @classmethod
    def tiny(cls) -> "PeersConfig":
        """Seconds: ACT at 64 px beside the tiny DeltaWAM; checks the command end to end, measures nothing."""
        return cls(peers=["act"], model=WAMConfig.tiny(), resolution=64, repeats=2)

    def __post_init__(self) -> None:
        if self.warmup < 0 or self.repeats < 1:
            raise ValueError("warmup must be >= 0 and repeats >= 1")
        if self.resolution is not None and self.resolution < 32:
            raise ValueError(f"--resolution must be at least 32, got {self.resolution}")


@dataclass
class InfoConfig:
    model: WAMConfig = dataclasses.field(default_factory=WAMConfig.paper)
    checkpoint: str = ""  # a trained policy folder (or hub id): count its configuration instead of --model
    json_out: str = ""  # also write the counts here as JSON

    @classmethod
    def paper(cls) -> Self:
        return cls()

    @classmethod
    def tiny(cls) -> Self:
        return cls(model=WAMConfig.tiny())


@dataclass
class DataBenchConfig:
    """`deltawam data bench`: the throughput of the data paths (record, convert, cache, samples) on this machine."""

    episodes: int = 10
    resolution: int = 128
    samples: int = 200
    """Random samples read, without and with the feature cache."""


@dataclass
class ServeConfig:
    """`deltawam serve`: LeRobot's async-inference policy server with the DeltaWAM plugin in (`--policy_type=deltawam`
    from LeRobot's `robot_client`); the fields are LeRobot's `PolicyServerConfig`'s, and the client's aggregation."""

    host: str = "localhost"
    port: int = 8080
    fps: int = 20  # the control rate: the client's --fps, and the policy's (DeltaWAM presets run at 20 Hz)
    inference_latency: float = 0.0  # LeRobot's floor on a reply's time in seconds (to emulate a slower policy)
    obs_queue_timeout: float = 2.0  # seconds a request for actions waits for an observation
    aggregate_fn_name: Literal["weighted_average", "latest_only", "average", "conservative"] = "weighted_average"
    """The client's --aggregate_fn_name (LeRobot's default): the executed actions are inferred by merging the chunks
    sent as the client merges them."""
