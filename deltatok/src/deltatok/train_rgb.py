"""`deltatok train-rgb`: fit the DINO-to-RGB head on frames through the frozen backbone, with a pixel L1 loss; the
held-out PSNR (against the frame, in RGB) is measured at the end and written to `out/results.json`."""

import dataclasses
import math
from pathlib import Path

import torch
from deltawam_common.engine import TrainingRun, begin_run
from deltawam_common.visualize import image_grid, save_png
from tqdm import tqdm

from deltatok.backbone import DinoBackbone
from deltatok.configs import TrainRGBConfig
from deltatok.data import make_pairs
from deltatok.evaluate import psnr, write_json
from deltatok.modeling_rgb_head import RGBHead
from deltatok.official import load_rgb_head


def pixel_l1(rgb_b3hw: torch.Tensor, frames_b3hw: torch.Tensor) -> torch.Tensor:
    return (rgb_b3hw.float() - frames_b3hw.float() / 255).abs().mean()


def train_rgb(config: TrainRGBConfig) -> Path:
    """Returns the folder of the final head (save_pretrained layout)."""
    procs = begin_run(config)
    backbone = DinoBackbone.from_config(config.backbone).to(procs.device)
    head = init_head(config).reads_from(backbone)
    run = TrainingRun(config, procs, head)
    data = make_pairs(config.data, length=run.num_samples)
    grid = backbone.grid(config.data.resolution, config.data.resolution)

    head.train()
    for step, batch in run.steps(run.loader(data)):
        frames = batch["frames"].flatten(0, 1).to(procs.device)  # (2B, 3, R, R): both frames of each pair
        maps = to_maps(backbone(frames), grid)
        with run.autocast:
            rgb = run.net(maps)
        loss = pixel_l1(rgb, frames)
        grad_norm = run.update(loss)

        done = step + 1
        if run.log_due(done):
            run.log(done, "frames", loss=loss.item(), grad_norm=grad_norm.item(), skipped=len(data.skipped))
        run.save_if_due(done, head.config.to_dict())

    final = run.out / "model"
    if procs.is_main:
        head.save_pretrained(final)
        evaluate_rgb(config, head.eval(), backbone)
    return final


def to_maps(features_bnd: torch.Tensor, grid_hw: tuple[int, int]) -> torch.Tensor:
    """(B, N, D) -> (B, D, h, w), the head's input layout."""
    return features_bnd.transpose(1, 2).reshape(features_bnd.shape[0], -1, *grid_hw)


@torch.no_grad()
def evaluate_rgb(config: TrainRGBConfig, head: RGBHead, backbone: DinoBackbone) -> dict:
    """PSNR and L1 of the head's pictures against the frames of `eval_source`, uncropped; `frames.png` shows some."""
    source = config.eval_source or config.data.source
    data = dataclasses.replace(config.data, source=source, crop_scale=(1.0, 1.0), flip=False, seed=config.data.seed + 1)
    pairs = make_pairs(data, length=math.ceil(config.eval_frames / 2))
    device = backbone.anchor.device
    shown, truth, pictures = [], [], []
    for first in tqdm(range(0, len(pairs), config.eval_batch), desc="rgb eval"):
        frames = torch.cat([pairs[i]["frames"] for i in range(first, min(first + config.eval_batch, len(pairs)))])
        features = backbone(frames.to(device))
        truth.append(frames)
        pictures.append(head.decode(features, backbone.grid(*frames.shape[-2:])).cpu())
    truth_t, pictures_t = torch.cat(truth)[: config.eval_frames], torch.cat(pictures)[: config.eval_frames]
    results = {
        "psnr_db": psnr(pictures_t, truth_t).mean().item(),
        "l1": pixel_l1(pictures_t.float() / 255, truth_t).item(),
        "frames": len(truth_t),
        "source": source,
        "held_out": bool(config.eval_source) and config.eval_source != config.data.source,
    }
    out = Path(config.out)
    write_json(out / "results.json", results)
    for i in range(min(4, len(truth_t))):
        shown.append([truth_t[i].permute(1, 2, 0).numpy(), pictures_t[i].permute(1, 2, 0).numpy()])
    columns = ["frame", f"RGB head ({results['psnr_db']:.1f} dB mean)"]
    save_png(image_grid(shown, [f"frame {i}" for i in range(len(shown))], columns), out / "frames.png")
    return results


def init_head(config: TrainRGBConfig) -> RGBHead:
    return RGBHead(config.model) if config.init is None else load_rgb_head(config.init, config.model)
