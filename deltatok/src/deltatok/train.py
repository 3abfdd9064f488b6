"""`deltatok train`: fit g and h on pairs of frozen DINO maps with log-cosh (reference doc §1.4)."""

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from deltatok.backbone import DinoBackbone
from deltatok.configuration import BackboneConfig, DeltaTokConfig
from deltatok.data import PairConfig, make_pairs
from deltatok.engine import (
    Checkpointer,
    JsonlLogger,
    adamw,
    distribute,
    init_processes,
    seed_everything,
    warmup_constant,
)
from deltatok.hub import atomic_write
from deltatok.modeling_deltatok import DeltaTok
from deltatok.official import load_tokenizer


@dataclass
class TrainConfig:
    data: PairConfig = field(default_factory=PairConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    model: DeltaTokConfig = field(default_factory=DeltaTokConfig)
    out: str = "runs/deltatok"
    init: str | None = None  # start from weights: a save_pretrained folder, an official .bin, or a hub id
    steps: int = 1_000_000
    batch_size: int = 128  # per process
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup_steps: int = 5000
    grad_clip: float = 0.01
    # Share of pairs trained as black -> frame, the pair behind token 0. The official recipe trains on real pairs only
    # (0.0), which leaves token 0 and recurrent decoding from black untrained.
    black_pair_prob: float = 0.0
    bf16: bool = True
    compile: bool = False
    num_workers: int = 4
    log_every: int = 10
    save_every: int = 1000
    resume: bool = False  # continue from out/checkpoints/latest: same steps, optimiser, schedule, RNG and data
    device: str = "auto"
    seed: int = 0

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


def log_cosh(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Elementwise log(cosh(d)) in fp32, written as |d| + softplus(-2|d|) - log 2 so it never overflows."""
    d = (pred.float() - target.float()).abs()
    return (d + F.softplus(-2 * d) - math.log(2)).mean()


class ResumableSampler(Sampler[int]):
    """Indices of steps [start, stop) for this process: step s, process r takes batch (s * world + r)."""

    def __init__(self, start: int, stop: int, batch_size: int, rank: int, world_size: int):
        self.start, self.stop, self.batch, self.rank, self.world = start, stop, batch_size, rank, world_size

    def __iter__(self):
        for step in range(self.start, self.stop):
            first = (step * self.world + self.rank) * self.batch
            yield from range(first, first + self.batch)

    def __len__(self) -> int:
        return (self.stop - self.start) * self.batch


def train(config: TrainConfig) -> Path:
    """Returns the folder of the final model (save_pretrained layout)."""
    procs = init_processes(config.device)
    seed_everything(config.seed + procs.rank)
    out = Path(config.out)
    if procs.is_main:
        atomic_write(
            out / "config.json", lambda p: Path(p).write_text(json.dumps(dataclasses.asdict(config), indent=2))
        )

    backbone = DinoBackbone.from_config(config.backbone).to(procs.device)
    model = init_model(config).to(procs.device)
    if model.config.hidden_size != backbone.hidden_size:
        raise ValueError(f"tokenizer width {model.config.hidden_size} != backbone width {backbone.hidden_size}")
    optimizer = adamw(model, config.lr, config.weight_decay)
    scheduler = warmup_constant(optimizer, config.warmup_steps)
    checkpoints = Checkpointer(out)
    start = 0
    if config.resume:
        start = checkpoints.load(model, optimizer, scheduler)["step"]
    net = distribute(model, procs)
    forward = torch.compile(net) if config.compile else net

    data = make_pairs(config.data, length=config.steps * config.batch_size * procs.world_size)
    sampler = ResumableSampler(start, config.steps, config.batch_size, procs.rank, procs.world_size)
    # Its own generator: the loader would otherwise draw from the global RNG and shift it on every resume.
    loader_rng = torch.Generator().manual_seed(config.seed)
    loader = DataLoader(data, config.batch_size, sampler=sampler, num_workers=config.num_workers, generator=loader_rng)
    metrics = JsonlLogger(out / "metrics.jsonl", procs.is_main)
    autocast = torch.autocast(procs.device.type, torch.bfloat16, enabled=config.bf16)

    model.train()
    bar = tqdm(
        zip(range(start, config.steps), loader, strict=False),
        total=config.steps,
        initial=start,
        disable=not procs.is_main,
    )
    tick = time.perf_counter()
    for step, batch in bar:
        features = backbone(batch["frames"].to(procs.device))  # (B, 2, N, D), frozen
        prev, cur = features[:, 0], features[:, 1]
        if config.black_pair_prob > 0:
            use_black = torch.rand(len(prev), device=prev.device) < config.black_pair_prob
            prev = torch.where(use_black[:, None, None], backbone.black(*frames_hw(batch)), prev)
        with autocast:
            recon = forward(prev, cur)
        loss = log_cosh(recon, cur)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad(set_to_none=True)

        done = step + 1
        if done % config.log_every == 0 or done == config.steps:
            copy = log_cosh(features[:, 0], cur).item()  # the copy-previous baseline on the same pairs
            rate = config.log_every * config.batch_size * procs.world_size / (time.perf_counter() - tick)
            metrics.log(
                step=done,
                loss=loss.item(),
                copy_prev=copy,
                grad_norm=grad_norm.item(),
                lr=scheduler.get_last_lr()[0],
                processes=procs.world_size,
                pairs_per_s=rate,
                skipped=len(data.skipped),
            )
            bar.set_postfix(loss=f"{loss.item():.4f}", copy=f"{copy:.4f}")
            tick = time.perf_counter()
        if procs.is_main and (done % config.save_every == 0 or done == config.steps):
            checkpoints.save(
                done, model, model.config.to_dict(), optimizer, scheduler, {"train": dataclasses.asdict(config)}
            )

    final = out / "model"
    if procs.is_main:
        model.save_pretrained(final)
    return final


def frames_hw(batch: dict) -> tuple[int, int]:
    return tuple(batch["frames"].shape[-2:])


def init_model(config: TrainConfig) -> DeltaTok:
    """From scratch, or from any tokenizer source (official weights are read at `config.model`'s size)."""
    return DeltaTok(config.model) if config.init is None else load_tokenizer(config.init, config.model)
