"""`deltaworld eval`: forecast quality on held-out clips against copy-last, written as JSON and a PNG plot."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from deltatok.official import load_rgb_head
from deltawam_common.visualize import image_grid, save_png
from torch.utils.data import DataLoader
from tqdm import tqdm

from deltaworld.configs import EvalConfig
from deltaworld.data import ClipDataset, as_pictures
from deltaworld.metrics import ForecastMetrics, RGBMetrics, write_metrics
from deltaworld.world import WorldModel


def evaluate(config: EvalConfig) -> dict:
    torch.manual_seed(config.data.seed)
    wm = WorldModel.load(config.world, config.tokenizer, config.backbone, config.text, config.data.resolution,
                         config.device)  # fmt: skip
    data_config = dataclasses.replace(
        config.data, num_frames=config.context + config.horizon, resolution=wm.resolution, augment=False
    )
    data = ClipDataset(data_config, config.num_clips)
    metrics = ForecastMetrics()
    pictures = RGBPictures(config, wm) if config.rgb_head else None
    for batch in tqdm(DataLoader(data, config.batch_size), desc="eval", unit="batch"):
        features = wm.features(batch["frames"])  # (B, T, V, N, D)
        times = batch["times"]
        c = config.context
        instructions = list(batch["instruction"]) if wm.text is not None else None
        noise = wm.world.sample_noise(len(features), config.horizon, config.samples, device=wm.device)
        tokens = wm.tokenize(features)  # once: the context's are the first of the clip's
        clip = (features[:, :c], times[:, :c], times[:, c:], config.samples)
        future, maps = wm.forecast(*clip, instructions, noise, tokens[:, :c])
        truth = wm.decode_truth(features, c, tokens_btvd=tokens)
        other = wm.decode_truth(features, c, shift=1, tokens_btvd=tokens) if len(features) > 1 else None
        wrong_future = wrong = None  # the same noise, another clip's instruction
        if instructions is not None and (swapped := other_instructions(instructions)) is not None:
            wrong_future, wrong = wm.forecast(*clip, swapped, noise, tokens[:, :c])
        metrics.update(maps, features[:, c:], features[:, c - 1], truth, other, wrong)
        metrics.update_tokens(future, tokens[:, c:], wrong_future)
        if pictures is not None:
            pictures.update(maps, features[:, c:], batch["frames"], c)
    summary = metrics.summary() | {"skipped_unreadable": len(data.skipped), "world": config.world}
    out = Path(config.out)
    if pictures is not None:
        summary["rgb"] = pictures.summary() | {"picture": str(pictures.draw(out / "futures-rgb.png"))}
    write_metrics(summary, out)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    print(table(summary))
    return summary


def other_instructions(instructions: list[str]) -> list[str] | None:
    """Each clip's instruction replaced by the next different one in the batch (cyclically); None when the batch
    holds one instruction only."""
    if len(set(instructions)) < 2:
        return None
    n = len(instructions)
    return [next(instructions[(i + j) % n] for j in range(1, n) if instructions[(i + j) % n] != own)
            for i, own in enumerate(instructions)]  # fmt: skip


class RGBPictures:
    """The RGB side of the evaluation: PSNR per horizon (`RGBMetrics`), and the first clips' first view kept for
    `futures-rgb.png` (per clip: the true frames, the true future through the head, the best-of-K forecast)."""

    def __init__(self, config: EvalConfig, wm: WorldModel):
        self.metrics = RGBMetrics(load_rgb_head(config.rgb_head, backbone=wm.backbone))
        self.grid = wm.backbone.grid(wm.resolution, wm.resolution)
        self.wanted, self.context = config.rgb_clips_shown, config.context
        self.rows: list[list[np.ndarray]] = []
        self.labels: list[str] = []

    def update(self, maps_bklvnd, target_blvnd, frames_btv3hw, context: int) -> None:
        frames = frames_btv3hw.cpu()
        drawn = self.metrics.update(maps_bklvnd, target_blvnd, frames[:, context:], frames[:, context - 1], self.grid)
        for i in range(len(frames)):
            if len(self.rows) // 3 >= self.wanted:
                break
            clip, side = len(self.rows) // 3 + 1, 96
            true = as_pictures(frames[i, :, 0], side)
            self.rows += [true, true[:context] + as_pictures(drawn["truth_via_head"][i, :, 0], side),
                          true[:context] + as_pictures(drawn["samples"][i, drawn["best"][i], :, 0], side)]  # fmt: skip
            self.labels += [f"clip {clip}: true", "true via head", "forecast"]

    def summary(self) -> dict:
        return self.metrics.summary()

    def draw(self, path: Path) -> Path:
        scores = self.metrics.summary()
        cols = [f"ctx {i + 1}" for i in range(self.context)] + [
            f"+{h + 1} {db:.1f} dB" for h, db in enumerate(scores["best_of_k"])
        ]
        return save_png(image_grid(self.rows, self.labels, cols), path)


def table(summary: dict) -> str:
    """Markdown: one row per method and metric, one column per horizon."""
    head = "| metric | method | " + " | ".join(f"h{h}" for h in summary["horizon"]) + " |"
    lines = [head, "|---" * (len(summary["horizon"]) + 2) + "|"]
    for metric in ("mse", "cosine", "token_mse"):
        for method, values in summary.get(metric, {}).items():
            lines.append(f"| {metric} | {method} | " + " | ".join(f"{v:.4f}" for v in values) + " |")
    return "\n".join(lines)
