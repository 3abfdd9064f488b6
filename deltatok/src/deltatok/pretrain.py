"""`deltatok pretrain-backbone`: a DINOv3-architecture ViT pretrained on a domain's own frames, for when no released
DINOv3 weights can be had (offline) or the domain is far from them, written in transformers' DINOv3 folder format so
that `BackboneConfig(model=<folder>, random_init=False)` loads it exactly as it loads the released weights.

The objective is masked image modelling (SimMIM: DINOv3's own mask token stands in for a share of the patches and a
linear head predicts every patch's pixels from the last hidden state). Masked patches make the features carry their
surroundings; visible patches, weighted by `visible_weight`, make each patch's feature carry what the patch shows,
which is what a policy reads. Pixels are normalised per patch (MAE's normalised-pixel target), so a small object
inside a flat patch weighs as much as the rest of it.

Where the frames come with per-pixel class labels (a simulator's segmentation), `dense_classes` adds a supervised
dense objective beside it: a linear head predicts, from each visible patch's feature, the share of each sub-cell of the
patch that shows each class, so that what is where, to within a fraction of a patch, is linear in the features.
`pretrain(config, data)` takes such a dataset (`{"frames": (K, 3, R, R) uint8, "labels": (K, R, R) uint8}` per
sample); the command reads frames alone from `data.source`.
"""

import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from deltawam_common.engine import TrainingRun, begin_run
from deltawam_common.files import follow_umask
from torch import nn
from torch.utils.data import Dataset

from deltatok.backbone import load_vit, normalise, random_vit
from deltatok.configs import PretrainConfig
from deltatok.data import make_pairs

if TYPE_CHECKING:
    from transformers import DINOv3ViTModel


class MaskedImageModel(nn.Module):
    """The ViT and its pixel head; the forward pass is the loss of uint8 images (B, 3, H, W), with a mask per image
    drawn from the global generator."""

    def __init__(self, vit: "DINOv3ViTModel", config: PretrainConfig):
        super().__init__()
        self.vit, self.config = vit, config
        self.patch = int(vit.config.patch_size)
        self.prefix = 1 + int(vit.config.num_register_tokens)
        self.head = nn.Linear(vit.config.hidden_size, 3 * self.patch**2)
        width = config.dense_classes * config.dense_cells**2
        self.dense_head = nn.Linear(vit.config.hidden_size, width) if width else None

    def patches(self, pixels_b3hw: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, N, 3 * p * p), row-major over the patch grid as the ViT orders its tokens."""
        p = self.patch
        b, c, _, _ = pixels_b3hw.shape
        x = pixels_b3hw.unfold(2, p, p).unfold(3, p, p)  # (B, 3, gh, gw, p, p)
        return x.permute(0, 2, 3, 1, 4, 5).reshape(b, -1, c * p * p)

    def forward(self, images_b3hw: torch.Tensor, labels_bhw: torch.Tensor | None = None) -> torch.Tensor:
        pixels = normalise(images_b3hw)
        target = self.patches(pixels)
        if self.config.normalise_pixels:
            target = (target - target.mean(-1, keepdim=True)) / (target.var(-1, keepdim=True) + 1e-2).sqrt()
        masked = torch.rand(target.shape[:2], device=target.device) < self.config.mask_ratio
        hidden = self.vit(pixel_values=pixels, bool_masked_pos=masked).last_hidden_state[:, self.prefix :]
        error = (self.head(hidden) - target.to(hidden.dtype)).abs().mean(-1).float()  # (B, N) L1 per patch
        loss = (error * masked).sum() / masked.sum().clamp(min=1) if self.config.mask_ratio > 0 else 0.0
        visible = ~masked
        loss = loss + self.config.visible_weight * (error * visible).sum() / visible.sum().clamp(min=1)
        if self.dense_head is None:
            return loss
        if labels_bhw is None:
            raise ValueError("dense_classes > 0 needs per-pixel labels with the frames (pretrain(config, data))")
        c = self.config
        shares = cell_shares(labels_bhw, c.dense_classes, self.patch, c.dense_cells)  # (B, N, C * cells^2)
        dense = (self.dense_head(hidden).float() - shares).square().mean(-1)
        return loss + c.dense_weight * (dense * visible).sum() / visible.sum().clamp(min=1)


def cell_shares(labels_bhw: torch.Tensor, classes: int, patch: int, cells: int) -> torch.Tensor:
    """Per-pixel class indices (B, H, W) -> (B, N, classes * cells^2): for each patch (row-major), the share of each
    of its `cells x cells` sub-cells that shows class 1 .. `classes`, class-major."""
    if patch % cells:
        raise ValueError(f"cells ({cells}) must divide the patch size ({patch})")
    onehot = torch.stack([labels_bhw == k for k in range(1, classes + 1)], 1).float()  # (B, C, H, W)
    shares = F.avg_pool2d(onehot, patch // cells)
    b, _, h, w = shares.shape
    gh, gw = h // cells, w // cells
    shares = shares.reshape(b, classes, gh, cells, gw, cells).permute(0, 2, 4, 1, 3, 5)
    return shares.reshape(b, gh * gw, classes * cells * cells)


def pretrain(config: PretrainConfig, data: Dataset | None = None) -> Path:
    """Trains on `data` (default: the frames of `config.data.source`) and writes `out/model` (transformers' DINOv3
    folder: config.json + model.safetensors, and pretrain.json with the recipe); returns that folder."""
    procs = begin_run(config)
    vit = random_vit(config.backbone) if config.backbone.random_init else load_vit(config.backbone.model)
    model = MaskedImageModel(vit, config).to(procs.device)
    run = TrainingRun(config, procs, model)
    if data is None:
        data = make_pairs(config.data, length=run.num_samples)

    model.train()
    for step, batch in run.steps(run.loader(data)):
        images = batch["frames"].to(procs.device).flatten(0, 1)  # every frame of each sample: (B * K, 3, R, R)
        labels = batch["labels"].to(procs.device).flatten(0, 1) if "labels" in batch else None
        with run.autocast:
            loss = run.net(images, labels)
        grad_norm = run.update(loss)
        done = step + 1
        if run.log_due(done):
            run.log(done, "frames", loss=loss.item(), grad_norm=grad_norm.item(),
                    skipped=len(getattr(data, "skipped", ())))  # fmt: skip
        run.save_if_due(done, vit.config.to_dict())

    final = run.out / "model"
    if procs.is_main:  # written aside, then renamed into place: a kill leaves the old folder or none
        tmp = run.out / ".model.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        vit.save_pretrained(tmp)
        recipe = {k: v for k, v in json.loads((run.out / "config.json").read_text()).items() if k != "resume"}
        (tmp / "pretrain.json").write_text(json.dumps(recipe, indent=2) + "\n")
        follow_umask(tmp)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
    return final
