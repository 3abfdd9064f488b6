"""`deltawam train world`: stage 1, DeltaWorld fine-tuned on robot demonstrations, through deltaworld's own
`train finetune` (Best-of-Many, suite-balanced LeRobot sources, the task string as instruction, token cache, exact
resume): this module only maps a DeltaWAM configuration onto it.

What it writes is deltaworld's output: `<out>/model` (DeltaWorld save_pretrained + pipeline.json naming the backbone,
tokenizer and text encoder), `<out>/checkpoints`, `<out>/metrics.jsonl`, `<out>/config.json`. `deltawam train policy
--world <out>/model` takes it from there. A random tokenizer (`--model.tokenizer ""`) is saved to `<out>/tokenizer`
first, so that both stages (and any later process) see the very same one.
"""

import dataclasses
from pathlib import Path

from deltaworld.configs import ClipConfig, FinetuneConfig
from deltaworld.configuration_deltaworld import TextEncoderConfig
from deltaworld.train import train as deltaworld_train

from deltawam.configs import WorldStageConfig
from deltawam.configuration_deltawam import TINY_TEXT
from deltawam.data.samples import match_dataset, open_metadata
from deltawam.parts import random_tokenizer, tiny_text_folder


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
    config = dataclasses.replace(config, model=match_dataset(config.model, open_metadata(config.sources[0])))
    return deltaworld_train(finetune_config(config))
