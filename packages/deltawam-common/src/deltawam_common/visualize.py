"""Pictures of DINO features: the first three principal components of the patch features as RGB."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw


@dataclass
class FeaturePCA:
    """A 3-component PCA fitted once and applied to every map, so colours mean the same thing across frames."""

    mean: torch.Tensor  # (D,)
    components: torch.Tensor  # (D, 3)
    low: torch.Tensor  # (3,) 1st percentile of the fitted projections
    high: torch.Tensor  # (3,) 99th percentile

    @classmethod
    def fit(cls, features_nd: torch.Tensor) -> "FeaturePCA":
        x = features_nd.reshape(-1, features_nd.shape[-1]).float()
        mean = x.mean(0)
        _, _, v = torch.pca_lowrank(x - mean, q=3, center=False)
        proj = (x - mean) @ v
        return cls(mean, v, proj.quantile(0.01, dim=0), proj.quantile(0.99, dim=0))

    def rgb(self, features_nd: torch.Tensor, grid_hw: tuple[int, int], scale: int = 8) -> np.ndarray:
        """A map (N, D) -> (h*scale, w*scale, 3) uint8 image."""
        proj = (features_nd.float().cpu() - self.mean) @ self.components
        unit = ((proj - self.low) / (self.high - self.low).clamp_min(1e-6)).clamp(0, 1)
        image = (unit.reshape(*grid_hw, 3).numpy() * 255).astype(np.uint8)
        return np.kron(image, np.ones((scale, scale, 1), np.uint8))


def image_grid(rows: list[list[np.ndarray]], row_labels: list[str], col_labels: list[str] | None = None) -> Image.Image:
    """Tile equally sized uint8 images into one labelled picture."""
    h, w = rows[0][0].shape[:2]
    left, top, pad = 110, 18 if col_labels else 0, 4
    canvas = Image.new("RGB", (left + len(rows[0]) * (w + pad), top + len(rows) * (h + pad)), "white")
    draw = ImageDraw.Draw(canvas)
    for c, label in enumerate(col_labels or []):
        draw.text((left + c * (w + pad) + 2, 3), label, fill="black")
    for r, (row, label) in enumerate(zip(rows, row_labels, strict=True)):
        draw.text((4, top + r * (h + pad) + h // 2 - 6), label, fill="black")
        for c, image in enumerate(row):
            canvas.paste(Image.fromarray(image), (left + c * (w + pad), top + r * (h + pad)))
    return canvas


def save_png(image: Image.Image, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path)
    return path
