"""`deltatok train`: fit g and h on pairs of frozen DINO maps with log-cosh (reference doc §1.4)."""

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from deltawam_common.engine import TrainingRun, begin_run

from deltatok.backbone import DinoBackbone
from deltatok.configs import TrainConfig
from deltatok.data import make_pairs
from deltatok.modeling_deltatok import DeltaTok
from deltatok.official import load_tokenizer

__all__ = ["TrainConfig", "init_model", "log_cosh", "train"]


def log_cosh(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Elementwise log(cosh(d)) in fp32, written as |d| + softplus(-2|d|) - log 2 so it never overflows."""
    d = (pred.float() - target.float()).abs()
    return (d + F.softplus(-2 * d) - math.log(2)).mean()


def train(config: TrainConfig) -> Path:
    """Returns the folder of the final model (save_pretrained layout)."""
    procs = begin_run(config)
    backbone = DinoBackbone.from_config(config.backbone).to(procs.device)
    model = init_model(config).to(procs.device)
    if model.config.hidden_size != backbone.hidden_size:
        raise ValueError(f"tokenizer width {model.config.hidden_size} != backbone width {backbone.hidden_size}")
    run = TrainingRun(config, procs, model)
    forward = torch.compile(run.net) if config.compile else run.net
    data = make_pairs(config.data, length=run.num_samples)

    model.train()
    for step, batch in run.steps(run.loader(data)):
        features = backbone(batch["frames"].to(procs.device))  # (B, 2, N, D), frozen
        prev, cur = features[:, 0], features[:, 1]
        if config.black_pair_prob > 0:
            use_black = torch.rand(len(prev), device=prev.device) < config.black_pair_prob
            prev = torch.where(use_black[:, None, None], backbone.black(*frames_hw(batch)), prev)
        with run.autocast:
            recon = forward(prev, cur)
        loss = log_cosh(recon, cur)
        grad_norm = run.update(loss)

        done = step + 1
        if run.log_due(done):
            copy = log_cosh(features[:, 0], cur).item()  # the copy-previous baseline on the same pairs
            run.log(done, "pairs", show=("loss", "copy_prev"), loss=loss.item(), copy_prev=copy,
                    grad_norm=grad_norm.item(), skipped=len(data.skipped))  # fmt: skip
        run.save_if_due(done, model.config.to_dict())

    final = run.out / "model"
    if procs.is_main:
        model.save_pretrained(final)
    return final


def frames_hw(batch: dict) -> tuple[int, int]:
    return tuple(batch["frames"].shape[-2:])


def init_model(config: TrainConfig) -> DeltaTok:
    """From scratch, or from any tokenizer source (official weights are read at `config.model`'s size)."""
    return DeltaTok(config.model) if config.init is None else load_tokenizer(config.init, config.model)
