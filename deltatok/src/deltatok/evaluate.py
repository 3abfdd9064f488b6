"""Reconstruction quality: `deltatok eval` on held-out pairs, `deltatok reconstruct` on one video."""

import dataclasses
import json
from pathlib import Path

import torch
import torch.nn.functional as F
from deltawam_common.files import atomic_write
from deltawam_common.video import read_video
from deltawam_common.visualize import FeaturePCA, image_grid, save_png
from tqdm import tqdm

from deltatok.backbone import DinoBackbone
from deltatok.configs import EvalConfig, ReconstructConfig
from deltatok.data import make_pairs
from deltatok.modeling_deltatok import DeltaTok
from deltatok.official import load_rgb_head, load_tokenizer


def map_metrics(pred_nd: torch.Tensor, target_nd: torch.Tensor) -> dict[str, float]:
    """Feature MSE and mean per-patch cosine similarity."""
    return {
        "mse": F.mse_loss(pred_nd.float(), target_nd.float()).item(),
        "cosine": F.cosine_similarity(pred_nd.float(), target_nd.float(), dim=-1).mean().item(),
    }


def psnr(pred_uint8: torch.Tensor, target_uint8: torch.Tensor) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB of each uint8 picture: (..., 3, H, W) -> (...); averages of it are the
    usual per-frame mean."""
    mse = (pred_uint8.float() - target_uint8.float()).div(255).pow(2).mean(dim=(-3, -2, -1))
    return 10 * torch.log10(1 / mse.clamp_min(1e-10))


def write_json(path: Path, data: dict) -> None:
    atomic_write(path, lambda p: Path(p).write_text(json.dumps(data, indent=2) + "\n"))


def markdown_table(rows: dict[str, dict[str, float]]) -> str:
    cols = list(next(iter(rows.values())))
    lines = ["| | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(f"{v[c]:.4f}" for c in cols) + " |" for name, v in rows.items()]
    return "\n".join(lines)


def thumbnails(frames_t3hw: torch.Tensor, grid_hw: tuple[int, int], scale: int) -> list:
    """Frames resized to the size of their PCA pictures, as (h, w, 3) uint8 arrays."""
    size = (grid_hw[0] * scale, grid_hw[1] * scale)
    small = F.interpolate(frames_t3hw.float().cpu(), size=size, mode="bilinear", antialias=True).round().byte()
    return list(small.permute(0, 2, 3, 1).numpy())


@torch.no_grad()
def evaluate(config: EvalConfig, tokenizer: DeltaTok | None = None, backbone: DinoBackbone | None = None) -> dict:
    """DeltaTok's reconstruction against copy-previous on the same held-out pairs, and against decoding each pair's
    previous map with another pair's token (`other_pair_token`: what the decoder makes of the previous map alone, so
    the gap to `deltatok` is what the token carries about the change); writes metrics and pairs.png."""
    device = torch.device(config.device)
    backbone = (backbone or DinoBackbone.from_config(config.backbone)).to(device)
    tokenizer = (tokenizer or load_tokenizer(config.tokenizer)).to(device).eval()
    pairs = make_pairs(config.data, config.num_pairs)
    sums = {name: {"mse": 0.0, "cosine": 0.0} for name in ("deltatok", "copy_previous", "other_pair_token")}
    shown: list[tuple[torch.Tensor, ...]] = []  # (previous rgb, current rgb, previous map, current map, reconstruction)
    for first in tqdm(range(0, config.num_pairs, config.batch_size), desc="eval"):
        frames = torch.stack(
            [pairs[i]["frames"] for i in range(first, min(first + config.batch_size, config.num_pairs))]
        )
        features = backbone(frames.to(device))
        prev, cur = features[:, 0], features[:, 1]
        tokens = tokenizer.encode(prev, cur)
        recon = tokenizer.decode(tokens, prev)
        other = tokenizer.decode(tokens.roll(1, 0), prev)  # a batch of one has no other pair: its own token
        n = len(frames)
        for name, pred in (("deltatok", recon), ("copy_previous", prev), ("other_pair_token", other)):
            for k, v in map_metrics(pred, cur).items():
                sums[name][k] += v * n
        shown += [(*frames[i], prev[i], cur[i], recon[i]) for i in range(min(n, config.num_pictures - len(shown)))]
    metrics = {name: {k: v / config.num_pairs for k, v in m.items()} for name, m in sums.items()}
    out = Path(config.out)
    write_json(
        out / "metrics.json",
        {"metrics": metrics, "skipped_sources": pairs.skipped, "config": dataclasses.asdict(config)},
    )
    grid = backbone.grid(config.data.resolution, config.data.resolution)
    scale = max(1, 96 // grid[0])
    pca = FeaturePCA.fit(torch.stack([pair[3] for pair in shown]))
    rows = [
        thumbnails(torch.stack(pair[:2]), grid, scale) + [pca.rgb(m, grid, scale) for m in pair[2:]] for pair in shown
    ]
    columns = ["previous", "current", "previous map", "current map", "reconstructed"]
    save_png(image_grid(rows, [f"pair {i}" for i in range(len(rows))], columns), out / "pairs.png")
    (out / "metrics.md").write_text(markdown_table(metrics) + "\n")
    return metrics


@torch.no_grad()
def reconstruct(config: ReconstructConfig, tokenizer: DeltaTok | None = None) -> dict:
    """Tokenise a clip (token 0 from black, then one token per change), decode every token against the previous
    ground-truth map (one step) and recurrently from black (the tokens alone), and draw all three as PCA pictures
    (and as RGB, with `rgb_head`)."""
    device = torch.device(config.device)
    backbone = DinoBackbone.from_config(config.backbone).to(device)
    tokenizer = (tokenizer or load_tokenizer(config.tokenizer)).to(device).eval()
    frames, times = read_video(config.video, max_frames=config.num_frames * config.stride)
    frames, times = frames[:: config.stride][: config.num_frames], times[:: config.stride][: config.num_frames]
    size = (config.resolution, config.resolution)
    frames = F.interpolate(frames.float(), size=size, mode="bilinear", antialias=True).round().clamp(0, 255).byte()
    features = backbone(frames.unsqueeze(0).to(device))  # (1, T, N, D)
    black = backbone.black(*size)
    tokens = tokenizer.tokenize(features, black)  # (1, T, D)
    prev = torch.cat([black[None, None], features[:, :-1]], dim=1)
    one_step = tokenizer.decode(tokens, prev)
    recurrent = tokenizer.detokenize(tokens, black[None])
    per_frame = [
        {
            "time_s": float(times[t]),
            "one_step": map_metrics(one_step[0, t], features[0, t]),
            "recurrent": map_metrics(recurrent[0, t], features[0, t]),
            "copy_previous": map_metrics(prev[0, t], features[0, t]),
        }
        for t in range(len(frames))
    ]
    grid = backbone.grid(*size)
    maps = {"DINO features": features[0], "one-step decode": one_step[0], "recurrent decode": recurrent[0]}
    pictures = {}
    if config.rgb_head:
        head = load_rgb_head(config.rgb_head, backbone=backbone)
        pictures = {f"{name} -> RGB": head.decode(m, grid).cpu() for name, m in maps.items()}
        for t, record in enumerate(per_frame):
            record["psnr_db"] = {name: psnr(p[t], frames[t]).item() for name, p in pictures.items()}
    out = Path(config.out)
    write_json(out / "metrics.json", {"frames": per_frame, "config": dataclasses.asdict(config)})
    pca = FeaturePCA.fit(features[0])
    scale = max(1, 96 // grid[0])
    rows = [thumbnails(frames, grid, scale)] + [
        [pca.rgb(m[t], grid, scale) for t in range(len(frames))] for m in maps.values()
    ]
    rows += [thumbnails(p, grid, scale) for p in pictures.values()]
    labels = ["video", *maps, *pictures]
    save_png(image_grid(rows, labels, [f"t={float(s):.2f}s" for s in times]), out / "reconstruction.png")
    return {"frames": per_frame, "picture": str(out / "reconstruction.png")}
