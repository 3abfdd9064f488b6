"""`deltaworld eval`: forecast quality on held-out clips against copy-last, written as JSON and a PNG plot."""

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from deltaworld.data import ClipConfig, ClipDataset
from deltaworld.metrics import ForecastMetrics, write_metrics
from deltaworld.pipeline import DELTAWORLD_KINETICS
from deltaworld.world import WorldModel


@dataclass
class EvalConfig:
    data: ClipConfig = field(default_factory=lambda: ClipConfig(augment=False, seed=1))
    world: str = DELTAWORLD_KINETICS  # a trained DeltaWorld folder, or official weights
    tokenizer: str = ""  # empty: the world folder's pipeline.json, else deltatok-kinetics
    backbone: str = ""  # DINOv3 hub id or folder; empty: pipeline.json, else ViT-B/16
    text: str = ""  # T5 hub id or folder; empty: pipeline.json (none for video models)
    context: int = 4
    horizon: int = 6
    samples: int = 20  # K for best-of-K and mean-of-K (official eval: 20)
    num_clips: int = 64
    batch_size: int = 8
    out: str = "runs/deltaworld-eval"
    device: str = "cpu"


def evaluate(config: EvalConfig) -> dict:
    torch.manual_seed(config.data.seed)
    wm = WorldModel.load(config.world, config.tokenizer, config.backbone, config.text, config.data.resolution,
                         config.device)  # fmt: skip
    data_config = dataclasses.replace(
        config.data, num_frames=config.context + config.horizon, resolution=wm.resolution, augment=False
    )
    data = ClipDataset(data_config, config.num_clips)
    metrics = ForecastMetrics()
    for batch in tqdm(DataLoader(data, config.batch_size), desc="eval", unit="batch"):
        features = wm.features(batch["frames"])  # (B, T, V, N, D)
        times = batch["times"]
        c = config.context
        instructions = list(batch["instruction"]) if wm.text is not None else None
        _, maps = wm.forecast(features[:, :c], times[:, :c], times[:, c:], config.samples, instructions)
        other = wm.decode_truth(features, c, shift=1) if len(features) > 1 else None  # another clip's tokens
        metrics.update(maps, features[:, c:], features[:, c - 1], wm.decode_truth(features, c), other)
    summary = metrics.summary() | {"skipped_unreadable": len(data.skipped), "world": config.world}
    out = Path(config.out)
    write_metrics(summary, out)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    print(table(summary))
    return summary


def table(summary: dict) -> str:
    """Markdown: one row per method and metric, one column per horizon."""
    head = "| metric | method | " + " | ".join(f"h{h}" for h in summary["horizon"]) + " |"
    lines = [head, "|---" * (len(summary["horizon"]) + 2) + "|"]
    for metric in ("mse", "cosine"):
        for method, values in summary[metric].items():
            lines.append(f"| {metric} | {method} | " + " | ".join(f"{v:.4f}" for v in values) + " |")
    return "\n".join(lines)
