"""What every training loop of the project shares: processes, optimiser groups, schedules, checkpoints, metrics,
and the loop itself (`begin_run`, `TrainingRun`, configured by `deltawam_common.loop.LoopConfig`).

Runs single-process, or under `torchrun` / `accelerate launch` unchanged: both set RANK / WORLD_SIZE / LOCAL_RANK, and
the model is then wrapped in DDP.
"""

import contextlib
import dataclasses
import json
import math
import os
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from deltawam_common.files import atomic_write
from deltawam_common.hub import check_state_dict
from deltawam_common.loop import LoopConfig


@dataclass(frozen=True)
class Processes:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_processes(device: str = "auto") -> Processes:
    """This process's place in the run; initialises torch.distributed when launched with several processes."""
    rank, world = int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
    local = int(os.environ.get("LOCAL_RANK", 0))
    if device == "auto":
        device = f"cuda:{local}" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return Processes(rank, world, local, dev)


def distribute(model: nn.Module, procs: Processes, find_unused_parameters: bool = False) -> nn.Module:
    if procs.world_size == 1:
        return model
    ids = [procs.device.index] if procs.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=find_unused_parameters)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def adamw(model: nn.Module, lr: float, weight_decay: float, betas: tuple[float, float] = (0.9, 0.999)):
    """AdamW with weight decay on Linear/Conv weights only (not on norms, biases, embeddings or LayerScale)."""
    decay = {id(m.weight) for m in model.modules() if isinstance(m, nn.Linear | nn.Conv2d)}
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [
        {"params": [p for p in params if id(p) in decay], "weight_decay": weight_decay},
        {"params": [p for p in params if id(p) not in decay], "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=lr, betas=betas, fused=None)


def warmup_constant(
    optimizer: torch.optim.Optimizer, warmup_steps: int, steps: int = 0, cooldown_steps: int = 0
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up to the base rate, then constant (the official recipe, whose cool-downs are separate runs); with
    `cooldown_steps`, the last that many of the run's `steps` fall linearly to zero, the cool-down in the same run."""
    if cooldown_steps < 0 or (cooldown_steps and cooldown_steps > steps):
        raise ValueError(f"cooldown_steps must be in [0, steps = {steps}], got {cooldown_steps}")

    def factor(step: int) -> float:
        warm = min(1.0, (step + 1) / max(1, warmup_steps))
        return warm if not cooldown_steps else min(warm, (steps - step) / cooldown_steps)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def rng_state() -> dict[str, Any]:
    """Every generator's state, as plain tensors and tuples so that it loads with `weights_only=True`."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    numpy_state = (kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, gauss)
    state = {"python": random.getstate(), "numpy": numpy_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class Checkpointer:
    """`run_dir/checkpoints/step-000123/` holds model.safetensors, config.json and training_state.pt; the file
    `run_dir/checkpoints/latest` names the newest complete one. Each checkpoint is written into a temporary folder
    and renamed into place, and `latest` is replaced atomically afterwards, so a run killed at any moment leaves the
    previous checkpoint as the latest."""

    def __init__(self, run_dir: str | Path, keep: int = 3):
        self.root = Path(run_dir) / "checkpoints"
        self.keep = keep

    def save(self, step: int, model: nn.Module, config: dict, optimizer, scheduler, extra: dict | None = None) -> Path:
        final = self.root / f"step-{step:07d}"
        tmp = self.root / f".step-{step:07d}.tmp"
        tmp.mkdir(parents=True, exist_ok=True)
        save_file({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}, tmp / "model.safetensors")
        (tmp / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        state = {
            "step": step,
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "rng": rng_state(),
            "extra": extra or {},
        }
        torch.save(state, tmp / "training_state.pt")
        if final.exists():
            for f in final.iterdir():
                f.unlink()
            final.rmdir()
        os.replace(tmp, final)
        atomic_write(self.root / "latest", lambda p: Path(p).write_text(final.name + "\n"))
        self._prune()
        return final

    def _prune(self) -> None:
        done = sorted(p for p in self.root.glob("step-*") if p.is_dir())
        for old in done[: -self.keep]:
            for f in old.iterdir():
                f.unlink()
            old.rmdir()

    def latest(self) -> Path | None:
        pointer = self.root / "latest"
        return self.root / pointer.read_text().strip() if pointer.is_file() else None

    def load(self, model: nn.Module, optimizer, scheduler, path: Path | None = None) -> dict:
        """Restore model, optimiser, scheduler and RNG from `path` (default: the latest); returns the training state."""
        path = path or self.latest()
        if path is None:
            raise FileNotFoundError(f"no checkpoint to resume from in {self.root}")
        weights = load_file(path / "model.safetensors")
        check_state_dict(model, weights, str(path))
        model.load_state_dict(weights)
        state = torch.load(path / "training_state.pt", map_location="cpu", weights_only=True)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"])
        return state


class JsonlLogger:
    """One JSON object per line, flushed at once, so metrics survive a crash; only the main process writes. A run
    that starts at `start_step` (a resume; 0: from scratch) first drops the lines of later steps, which the steps it
    is about to run replace: every step is logged once."""

    def __init__(self, path: str | Path, enabled: bool = True, start_step: int = 0):
        self.path, self.enabled = Path(path), enabled
        if enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.is_file():
                lines = self.path.read_text().splitlines(keepends=True)
                kept = [line for line in lines if _step_of(line) <= start_step]
                atomic_write(self.path, lambda p: Path(p).write_text("".join(kept)))

    def log(self, **record: Any) -> None:
        if self.enabled:
            with self.path.open("a") as f:
                f.write(json.dumps({"time": round(time.time(), 3), **record}) + "\n")


def _step_of(line: str) -> float:
    try:
        return float(json.loads(line).get("step", 0))
    except (ValueError, AttributeError):
        return math.inf  # a line cut short by a crash: dropped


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


def begin_run(config: LoopConfig) -> Processes:
    """This process's place in the run, seeded by (seed + rank); the main process writes the resolved config to
    `out/config.json`. Call before building the model, whose init draws from the seeded generators."""
    procs = init_processes(config.device)
    seed_everything(config.seed + procs.rank)
    write_config(config, procs)
    return procs


def write_config(config: LoopConfig, procs: Processes) -> None:
    """`out/config.json` on the main process (again, where building the model resolved more of the config)."""
    if procs.is_main:
        text = json.dumps(dataclasses.asdict(config), indent=2) + "\n"
        atomic_write(Path(config.out) / "config.json", lambda p: Path(p).write_text(text))


class TrainingRun:
    """The loop every training command runs: AdamW (decay on linear weights), warm-up then constant rate, gradient
    accumulation, clipping, exact `--resume` from the latest checkpoint, DDP, bf16 autocast, tqdm, JSONL metrics every
    `log_every` steps and atomic checkpoints every `save_every` steps (and at the end).

        run = TrainingRun(config, procs, model)
        for step, batch in run.steps(run.loader(data)):  # each micro-batch, with the optimiser step it belongs to
            with run.autocast:
                loss = ...  # through run.net, so that gradients are all-reduced
            grad_norm = run.update(loss)  # the optimiser steps after the step's last micro-batch
            if run.log_due(step + 1):  # at a step's last micro-batch; the figures are that micro-batch's (nanoGPT's)
                run.log(step + 1, "pairs", loss=loss.item(), grad_norm=grad_norm.item())
            run.save_if_due(step + 1, model.config.to_dict())

    `checkpointed` is the module a checkpoint holds (default: `model`), e.g. a view of only its trained parts.
    """

    def __init__(self, config: LoopConfig, procs: Processes, model: nn.Module, checkpointed: nn.Module | None = None,
                 find_unused_parameters: bool = False):  # fmt: skip
        self.config, self.procs, self.model = config, procs, model
        self.checkpointed = model if checkpointed is None else checkpointed
        self.out = Path(config.out)
        self.optimizer = adamw(model, config.lr, config.weight_decay)
        self.scheduler = warmup_constant(self.optimizer, config.warmup_steps, config.steps, config.cooldown_steps)
        self.checkpoints = Checkpointer(self.out)
        self.start = 0
        if config.resume:
            self.start = self.checkpoints.load(self.checkpointed, self.optimizer, self.scheduler)["step"]
        self.net = distribute(model, procs, find_unused_parameters)
        self.metrics = JsonlLogger(self.out / "metrics.jsonl", procs.is_main, self.start)
        self.autocast = torch.autocast(procs.device.type, torch.bfloat16, enabled=config.bf16)
        self.bar: tqdm | None = None
        self.tick = time.perf_counter()
        self.micro = config.steps * config.grad_accum - 1  # the current micro-batch of the run (= step if k = 1)

    @property
    def last_micro(self) -> bool:
        """The current micro-batch is its step's last: the optimiser steps after it."""
        return self.micro % self.config.grad_accum == self.config.grad_accum - 1

    @property
    def num_samples(self) -> int:
        """Samples the whole run draws, over every process: the length its dataset must have."""
        c = self.config
        return c.steps * c.batch_size * c.grad_accum * self.procs.world_size

    def loader(self, data: Dataset, **kwargs: Any) -> DataLoader:
        """This process's micro-batches of the steps still to run. The loader has its own generator: it would
        otherwise draw from the global RNG and shift it on every resume."""
        c, p, k = self.config, self.procs, self.config.grad_accum
        sampler = ResumableSampler(self.start * k, c.steps * k, c.batch_size, p.rank, p.world_size)
        generator = torch.Generator().manual_seed(c.seed)
        return DataLoader(data, c.batch_size, sampler=sampler, num_workers=c.num_workers, generator=generator, **kwargs)

    def steps(self, loader: DataLoader) -> Iterator[tuple[int, Any]]:
        """(step, micro-batch) for steps [start, steps), `grad_accum` micro-batches per step, with a progress bar on
        the main process. Under DDP, gradients are all-reduced on each step's last micro-batch only."""
        c, k = self.config, self.config.grad_accum
        self.bar = tqdm(total=c.steps, initial=self.start, disable=not self.procs.is_main)
        self.tick = time.perf_counter()
        for micro, batch in zip(range(self.start * k, c.steps * k), loader, strict=False):
            self.micro = micro
            with contextlib.nullcontext() if self.last_micro or self.net is self.model else self.net.no_sync():
                yield micro // k, batch
            if self.last_micro:
                self.bar.update(1)
        self.bar.close()

    def update(self, loss: torch.Tensor) -> torch.Tensor | None:
        """Backward of this micro-batch's share; after a step's last micro-batch, gradient clipping (`grad_clip` > 0),
        optimiser and schedule step. Returns the gradient norm then, None before."""
        (loss / self.config.grad_accum).backward()
        if not self.last_micro:
            return None
        clip = self.config.grad_clip if self.config.grad_clip > 0 else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), clip)
        self.optimizer.step()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        return grad_norm

    def log_due(self, done: int) -> bool:
        return self.last_micro and (done % self.config.log_every == 0 or done == self.config.steps)

    def log(self, done: int, unit: str, show: tuple[str, ...] = ("loss",), **values: Any) -> None:
        """One metrics record after `done` steps: `values`, the learning rate, the number of processes and the rate in
        `unit`s (samples) per second over the steps since the last record; `show` are put on the progress bar."""
        c = self.config
        rate = c.log_every * c.batch_size * c.grad_accum * self.procs.world_size / (time.perf_counter() - self.tick)
        self.metrics.log(step=done, **values, lr=self.scheduler.get_last_lr()[0], processes=self.procs.world_size,
                         **{f"{unit}_per_s": rate})  # fmt: skip
        if self.bar is not None:
            self.bar.set_postfix({k: f"{values[k]:.4f}" for k in show})
        self.tick = time.perf_counter()

    def save_if_due(self, done: int, model_config: dict) -> Path | None:
        """A checkpoint every `save_every` steps and at the last step (main process only); the whole training state
        and the resolved command config go with it."""
        c = self.config
        if not (self.procs.is_main and self.last_micro and (done % c.save_every == 0 or done == c.steps)):
            return None
        extra = {"train": dataclasses.asdict(c)}
        return self.checkpoints.save(done, self.checkpointed, model_config, self.optimizer, self.scheduler, extra)
