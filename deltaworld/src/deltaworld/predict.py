"""`deltaworld predict VIDEO`: sample futures of any clip and look at them.

Writes into `--out`: `prediction.png` (rows: input frames, ground truth, each sampled future, as PCA of DINO features
to RGB, fitted once on the clip), `prediction.mp4` (the same, one frame per time step), `metrics.json` + `metrics.png`
(against copy-last, over the steps where the video continues) and `config.json`. With `--rgb-head`, also
`prediction-rgb.png` and `prediction-rgb.mp4`: for each sample, the context | its predicted future as RGB, beside the
true future and the true future through the head (the head's own error), with PSNR per horizon in `metrics.json`.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from deltatok.modeling_rgb_head import RGBHead
from deltatok.official import load_rgb_head
from deltawam_common.video import probe_video, read_frames, write_video
from deltawam_common.visualize import FeaturePCA, image_grid, save_png

from deltaworld.configs import PredictConfig
from deltaworld.data import as_pictures, center_resize
from deltaworld.metrics import ForecastMetrics, RGBMetrics, write_metrics
from deltaworld.world import WorldModel


def clip_indices(config: PredictConfig, fps: float, num_frames: int) -> list[int]:
    first = round(config.start_s * fps)
    wanted = [first + i * config.stride for i in range(config.context + config.horizon)]
    have = [i for i in wanted if i < num_frames]
    if len(have) < config.context:
        raise ValueError(
            f"{config.video} has {num_frames} frames ({num_frames / fps:.2f} s); {config.context} context frames at "
            f"stride {config.stride} from {config.start_s} s need {wanted[config.context - 1] + 1}: lower --context or "
            f"--stride, or start earlier (--start-s)"
        )
    return have


def predict(config: PredictConfig) -> dict:
    if config.context < 1 or config.horizon < 1 or config.samples < 1:
        raise ValueError("--context, --horizon and --samples must be at least 1")
    torch.manual_seed(config.seed)
    info = probe_video(config.video)
    wm = WorldModel.load(config.world, config.tokenizer, config.backbone, config.text, config.resolution, config.device)
    indices = clip_indices(config, info.fps, info.num_frames)
    frames = center_resize(read_frames(config.video, [i / info.fps for i in indices]), wm.resolution)  # (T, 3, R, R)
    times = torch.tensor([(i - indices[0]) / info.fps for i in indices])
    c, known = config.context, len(indices) - config.context  # ground truth exists for `known` future steps
    step_s = config.stride / info.fps
    future_times = times[c - 1] + step_s * torch.arange(1, config.horizon + 1)
    features = wm.features(frames[None, :, None])  # (1, T, 1, N, D)
    instructions = [config.instruction] if wm.text is not None else None
    _, maps = wm.forecast(features[:, :c], times[None, :c], future_times[None], config.samples, instructions)

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    grid_hw = wm.backbone.grid(wm.resolution, wm.resolution)
    summary = {"video": config.video, "fps": info.fps, "times_s": times.tolist(),
               "future_times_s": future_times.tolist(), "ground_truth_steps": known}  # fmt: skip
    if known:
        metrics = ForecastMetrics()
        metrics.update(maps[:, :, :known], features[:, c:], features[:, c - 1], wm.decode_truth(features, c))
        summary |= metrics.summary()
        write_metrics(summary, out)
    else:
        (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    if config.rgb_head:
        head = load_rgb_head(config.rgb_head, backbone=wm.backbone)
        summary["psnr_db"] = draw_rgb(head, frames, features[0, :, 0], maps[0, :, :, 0], c, grid_hw, out)
        (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    pictures = draw(frames, features[0, :, 0], maps[0, :, :, 0], c, grid_hw, out)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    print(f"wrote {pictures[0]}, {pictures[1]} and {out / 'metrics.json'}")
    return summary


def draw(frames_t3hw, gt_tnd, pred_klnd, context: int, grid_hw, out: Path) -> tuple[Path, Path]:
    """The picture grid and the video: input RGB, ground-truth features, and each sample's predicted features."""
    k, horizon = pred_klnd.shape[:2]
    pca = FeaturePCA.fit(gt_tnd)
    blank = np.full((grid_hw[0] * 8, grid_hw[1] * 8, 3), 255, np.uint8)
    rgb = as_pictures(frames_t3hw, blank.shape[0])
    known = len(rgb) - context
    columns = context + horizon

    def pad(row: list[np.ndarray]) -> list[np.ndarray]:
        return row + [blank] * (columns - len(row))

    gt = [pca.rgb(f, grid_hw) for f in gt_tnd]
    ctx = gt[:context]
    rows = [pad(rgb), pad(gt)] + [ctx + [pca.rgb(m, grid_hw) for m in pred_klnd[s]] for s in range(k)]
    labels = ["input", "ground truth"] + [f"sample {s + 1}" for s in range(k)]
    cols = [f"ctx {i + 1}" for i in range(context)] + [
        f"+{i + 1}" + ("" if i < known else " (no gt)") for i in range(horizon)
    ]
    picture = save_png(image_grid(rows, labels, cols), out / "prediction.png")
    # The video: one frame per time step, [input | ground truth | up to 4 samples] side by side.
    shown = [r for r in rows[: 2 + min(k, 4)]]
    video = np.stack([np.concatenate([row[t] for row in shown], axis=1) for t in range(columns)])
    movie = write_video(out / "prediction.mp4", np.repeat(video, 5, axis=0), fps=10)
    return picture, movie


def draw_rgb(head: RGBHead, frames_t3hw, gt_tnd, pred_klnd, context: int, grid_hw, out: Path, side: int = 128) -> dict:
    """Predicted futures as RGB: `prediction-rgb.png` (rows: the truth, the truth through the head, each sample after
    the true context) and `prediction-rgb.mp4`; returns PSNR per horizon step where the video has the truth."""
    k, horizon = pred_klnd.shape[:2]
    known = len(frames_t3hw) - context
    futures = head.decode(pred_klnd, grid_hw).cpu()  # (K, L, 3, R, R)
    via_head = head.decode(gt_tnd, grid_hw).cpu()  # (T, 3, R, R)
    scores = {"horizon": list(range(1, known + 1))}
    if known:
        metrics = RGBMetrics(head)
        pred = pred_klnd[None, :, :known, None]  # (1, K, L, 1, N, D)
        metrics.update(pred, gt_tnd[None, context:, None], frames_t3hw[None, context:, None],
                       frames_t3hw[None, context - 1 : context], grid_hw)  # fmt: skip
        scores |= metrics.summary()
    blank = np.full((side, side, 3), 255, np.uint8)
    missing = [blank] * (horizon - known)
    ctx = as_pictures(frames_t3hw[:context], side)
    rows = [as_pictures(frames_t3hw, side) + missing, as_pictures(via_head, side) + missing]
    rows += [ctx + as_pictures(futures[s], side) for s in range(k)]
    labels = ["true", "true via head"] + [f"sample {s + 1}" for s in range(k)]
    cols = [f"ctx {i + 1}" for i in range(context)] + [
        f"+{h + 1}" + (f" {scores['per_sample'][h]:.1f} dB" if h < known else " (no gt)") for h in range(horizon)
    ]
    save_png(image_grid(rows, labels, cols), out / "prediction-rgb.png")
    shown = rows[:1] + rows[2 : 2 + min(k, 4)]  # the truth beside up to 4 samples, one frame per time step
    video = np.stack([np.concatenate([row[t] for row in shown], axis=1) for t in range(context + horizon)])
    write_video(out / "prediction-rgb.mp4", np.repeat(video, 5, axis=0), fps=10)
    return scores
