"""`deltawam probe`: how much of the built-in task a frozen backbone's patch features carry, as numbers.

A dense linear probe (the DINOv2 protocol for segmentation, at sub-patch resolution): one ridge regression, shared by
every patch, maps a patch's feature to the share of each `cells x cells` sub-cell of that patch that shows the block,
each pad and the gripper (labels from MuJoCo's segmentation rendering). It is fitted on renders of some layouts and
scored on renders of others (`ExploringExpert` motion: expert and random moves, gripper open and closed). From the
predicted agentview maps:

- block position error (cm): the centroid of the predicted block map's peak, cast onto the table plane at the block's
  height, against the simulator's block position (frames where the block is visible);
- pad identity accuracy: each pad colour's predicted peak centroid, cast onto the table; correct when the nearest true
  pad is the pad of that colour (what reading "the red pad" from the image needs), with the pads' position error (cm);
- map error: the mean absolute error of the predicted shares over every sub-cell and class.
"""

import dataclasses
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from deltatok.backbone import DinoBackbone
from deltatok.pretrain import cell_shares
from deltawam_envs.pickplace_scene import SEGMENTS

from deltatok import BackboneConfig
from deltawam.configs import ProbeConfig
from deltawam.renders import render

CLASSES = SEGMENTS[1:]  # block, the three pads, the gripper
VIEW = "agentview"  # the world-fixed camera: its pixels cast onto the table


def to_maps(cells_tnk: torch.Tensor, grid: tuple[int, int], cells: int) -> torch.Tensor:
    """(T, N, C * cells^2) in `cell_shares`' layout -> (T, C, gh * cells, gw * cells) maps."""
    t = cells_tnk.shape[0]
    gh, gw = grid
    x = cells_tnk.reshape(t, gh, gw, len(CLASSES), cells, cells).permute(0, 3, 1, 4, 2, 5)
    return x.reshape(t, len(CLASSES), gh * cells, gw * cells)


def centroids(maps_tchw: torch.Tensor, resolution: int, keep: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and class, the centroid (u, v) in image pixels of the map's peak region (the cells at `keep` x its
    maximum or above: the probe's small errors everywhere else would drag a plain centroid towards the image centre),
    and the map's total positive mass."""
    m = maps_tchw.clamp(min=0).double()
    _, _, h, w = m.shape
    peak = m * (m >= keep * m.amax((-2, -1), keepdim=True))
    scale = resolution / h
    v = (torch.arange(h, dtype=torch.float64) + 0.5) * scale
    u = (torch.arange(w, dtype=torch.float64) + 0.5) * scale
    mass = peak.sum((-2, -1)).clamp(min=1e-9)
    cu = (peak.sum(-2) * u).sum(-1) / mass
    cv = (peak.sum(-1) * v).sum(-1) / mass
    return torch.stack([cu, cv], -1).numpy(), m.sum((-2, -1)).numpy()


def random_twin(backbone: BackboneConfig) -> BackboneConfig:
    """The same architecture as `backbone` with random weights: the reference a pretrained backbone's probe is
    compared with (`BackboneConfig.of_folder` gives a loaded backbone its size fields)."""
    return dataclasses.replace(backbone, random_init=True)


def fit_ridge(x_md: torch.Tensor, y_mk: torch.Tensor, ridge: float):
    """Closed-form ridge on standardised features; returns the function it fitted."""
    x, y = x_md.double(), y_mk.double()
    mean, std = x.mean(0), x.std(0) + 1e-6
    z = (x - mean) / std
    y_mean = y.mean(0)
    w = torch.linalg.solve(z.T @ z + ridge * torch.eye(z.shape[1], dtype=z.dtype), z.T @ (y - y_mean))
    return lambda f: ((f.double() - mean) / std) @ w + y_mean


def probe(cfg: ProbeConfig) -> dict:
    """Fits and scores the probe; writes `results.json` and `probe.png` under `out` and returns the results."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    backbone = DinoBackbone.from_config(cfg.backbone).to(cfg.device)
    patch = backbone.patch_size
    if patch % cfg.cells:
        raise ValueError(f"cells ({cfg.cells}) must divide the patch size ({patch})")
    grid = backbone.grid(cfg.resolution, cfg.resolution)

    def features(frames: np.ndarray) -> torch.Tensor:
        images = torch.from_numpy(frames).permute(0, 3, 1, 2).to(cfg.device)
        return backbone(images).cpu()  # (T, N, D)

    fit, test = (render(cfg.resolution, n, seed, cfg.every, cfg.random_prob, views=(VIEW,))
                 for n, seed in ((cfg.fit_episodes, cfg.fit_seed), (cfg.test_episodes, cfg.test_seed)))  # fmt: skip
    f_fit, f_test = features(fit.frames[:, 0]), features(test.frames[:, 0])
    y_fit = cell_shares(torch.from_numpy(fit.segments[:, 0]), len(CLASSES), patch, cfg.cells)
    y_test = cell_shares(torch.from_numpy(test.segments[:, 0]), len(CLASSES), patch, cfg.cells)
    read = fit_ridge(f_fit.flatten(0, 1), y_fit.flatten(0, 1), cfg.ridge)
    pred = read(f_test.flatten(0, 1)).reshape(y_test.shape).float()

    maps, truth = to_maps(pred, grid, cfg.cells), to_maps(y_test, grid, cfg.cells)
    uv, _ = centroids(maps, cfg.resolution)
    _, true_mass = centroids(truth, cfg.resolution)
    table = test.table_point
    visible = true_mass[:, 0] > 0
    blocks = test.blocks
    block_xy = np.stack([table(VIEW, uv[i, 0], blocks[i, 2])[:2] for i in range(len(uv))])
    block_err = np.linalg.norm(block_xy - blocks[:, :2], axis=-1)[visible]
    pad_xy = np.stack([[table(VIEW, uv[i, 1 + c], 0.0005)[:2] for c in range(3)] for i in range(len(uv))])
    pad_dist = np.linalg.norm(pad_xy[:, :, None] - test.pads[:, None], axis=-1)  # (T, colour, true pad)
    identity = (pad_dist.argmin(-1) == np.arange(3)).mean()
    results = {
        "backbone": asdict(cfg.backbone),
        "block_error_cm": float(block_err.mean() * 100),
        "block_error_cm_median": float(np.median(block_err) * 100),
        "pad_identity_accuracy": float(identity),
        "pad_error_cm": float(np.diagonal(pad_dist, axis1=1, axis2=2).mean() * 100),
        "map_mae": float((pred - y_test).abs().mean()),
        "fit_frames": len(f_fit),
        "test_frames": len(f_test),
        "block_visible_frames": int(visible.sum()),
        "config": asdict(cfg),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    draw(out / "probe.png", test.frames[:, 0], truth, maps)
    print(markdown([("probed backbone", results)]))
    return results


def markdown(rows: list[tuple[str, dict]]) -> str:
    lines = ["| backbone | block error (cm) | pad identity | pad error (cm) | map MAE |", "|---|---|---|---|---|"]
    for name, r in rows:
        lines.append(f"| {name} | {r['block_error_cm']:.1f} | {r['pad_identity_accuracy']:.1%} | "
                     f"{r['pad_error_cm']:.1f} | {r['map_mae']:.4f} |")  # fmt: skip
    return "\n".join(lines)


def draw(path: Path, frames: np.ndarray, truth: torch.Tensor, pred: torch.Tensor, n: int = 4) -> None:
    """Rows of held-out frames: the image, the true and the predicted block map, the true and predicted pads as RGB."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = np.linspace(0, len(frames) - 1, n).astype(int)
    fig, axes = plt.subplots(n, 5, figsize=(10, 2 * n), squeeze=False)
    for row, i in zip(axes, picks, strict=True):
        pads = lambda m: m[1:4].permute(1, 2, 0).clamp(0, 1).numpy()  # noqa: E731  red, green, blue pads as RGB
        panels = [frames[i], truth[i, 0].numpy(), pred[i, 0].clamp(0, 1).numpy(), pads(truth[i]), pads(pred[i])]
        for ax, img, title in zip(row, panels, ("frame", "block", "block, probe", "pads", "pads, probe"), strict=True):
            ax.imshow(img, cmap="magma", vmin=0, vmax=1)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
