"""`deltawam train world`: stage 1, DeltaWorld fine-tuned on robot demonstrations, through deltaworld's own
`train finetune` (Best-of-Many, suite-balanced LeRobot sources, the task string as instruction, token cache, exact
resume): this module only maps a DeltaWAM configuration onto it.

What it writes is deltaworld's output: `<out>/model` (DeltaWorld save_pretrained + pipeline.json naming the backbone,
tokenizer and text encoder), `<out>/checkpoints`, `<out>/metrics.jsonl`, `<out>/config.json`. `deltawam train policy
--world <out>/model` takes it from there. A random tokenizer (`--model.tokenizer ""`) is saved to `<out>/tokenizer`
first, so that both stages (and any later process) see the very same one.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from deltaworld.configuration import TextEncoderConfig
from deltaworld.data import ClipConfig
from deltaworld.train import FinetuneConfig
from deltaworld.train import train as deltaworld_train

from deltawam.config import TINY_TEXT, WAMConfig
from deltawam.parts import random_tokenizer, tiny_text_folder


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


def finetune_config(config: WorldStageConfig) -> FinetuneConfig:
    """The deltaworld `train finetune` run this stage is."""
    m = config.model
    out = Path(config.out)
    tokenizer = m.tokenizer
    if not tokenizer:  # random weights: saved once, so that every stage and process reads the same tokenizer
        folder = out / "tokenizer"
        if not (folder / "model.safetensors").is_file():
            random_tokenizer(m).save_pretrained(folder)
        tokenizer = str(folder)
    text = m.text
    if text.model == TINY_TEXT:
        text = dataclasses.replace(text, model=str(tiny_text_folder(m.world_config.text_dim)))
    data = ClipConfig(
        sources=list(config.sources),
        cameras=list(m.cameras),
        num_frames=m.context + m.max_future_steps,
        resolution=m.resolution,
        gap_s=config.gap_s,
        fixed_stride=config.fixed_stride,
        augment=config.augment,
        crop_scale=config.crop_scale,
        flip=False,
        balance_sources=True,
        seed=config.seed,
    )
    return FinetuneConfig(
        data=data,
        backbone=m.backbone,
        tokenizer=tokenizer,
        model=m.world_config,
        text=TextEncoderConfig(**dataclasses.asdict(text)),
        init=m.world or None,
        cache=config.cache,
        out=str(out),
        steps=config.steps,
        batch_size=config.batch_size,
        grad_accum=config.grad_accum,
        lr=config.lr,
        weight_decay=config.weight_decay,
        warmup_steps=config.warmup_steps,
        grad_clip=config.grad_clip,
        num_candidates=config.num_candidates,
        candidate_chunk=config.candidate_chunk,
        bf16=config.bf16,
        num_workers=config.num_workers,
        log_every=config.log_every,
        save_every=config.save_every,
        resume=config.resume,
        device=config.device,
        seed=config.seed,
    )


def train(config: WorldStageConfig) -> Path:
    """Returns the trained DeltaWorld folder (`<out>/model`, with pipeline.json)."""
    if not config.sources:
        raise ValueError("no data: set --sources to one or more LeRobot datasets")
    return deltaworld_train(finetune_config(config))
