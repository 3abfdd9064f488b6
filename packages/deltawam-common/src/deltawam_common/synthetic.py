"""Generated videos of moving shapes: data for tests and the demo, where no real footage can be downloaded."""

from pathlib import Path

import numpy as np

from deltawam_common.video import write_video


def moving_shapes(
    num_frames: int, height: int = 128, width: int = 128, num_shapes: int = 3, seed: int = 0
) -> np.ndarray:
    """(T, H, W, 3) uint8: coloured discs and squares bouncing over a smooth background, each at its own velocity."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = rng.uniform(40, 200, size=3).astype(np.float32)
    background = base + 40 * np.stack([np.sin(xx / width * np.pi), np.cos(yy / height * np.pi), xx / width], -1)
    size = rng.uniform(0.12, 0.22, num_shapes) * min(height, width)
    pos = rng.uniform(size[:, None], [height - size.max(), width - size.max()], size=(num_shapes, 2))
    vel = rng.uniform(-0.04, 0.04, size=(num_shapes, 2)) * [height, width]
    colour = rng.uniform(0, 255, size=(num_shapes, 3))
    disc = rng.random(num_shapes) < 0.5
    frames = np.empty((num_frames, height, width, 3), np.uint8)
    for t in range(num_frames):
        image = background.copy()
        for k in range(num_shapes):
            dy, dx = yy - pos[k, 0], xx - pos[k, 1]
            inside = dy**2 + dx**2 < size[k] ** 2 if disc[k] else (np.abs(dy) < size[k]) & (np.abs(dx) < size[k])
            image[inside] = colour[k]
        frames[t] = np.clip(image, 0, 255)
        pos += vel
        for axis, limit in ((0, height), (1, width)):  # bounce off the borders
            hit = (pos[:, axis] < size) | (pos[:, axis] > limit - size)
            vel[hit, axis] *= -1
            pos[:, axis] = np.clip(pos[:, axis], size, limit - size)
    return frames


def make_moving_shapes_video(
    path: str | Path, num_frames: int = 50, fps: float = 25.0, height: int = 128, width: int = 128, seed: int = 0
) -> Path:
    """Write a moving-shapes mp4 and return its path."""
    return write_video(path, moving_shapes(num_frames, height, width, seed=seed), fps)


def make_video_folder(root: str | Path, num_classes: int = 2, per_class: int = 2, seed: int = 0, **kwargs) -> Path:
    """A Kinetics-style folder: `root/<class>/<video>.mp4` of generated clips, video i drawn with seed `seed + i`.
    Folders meant as held-out data need a `seed` past the training folder's videos, else they repeat them."""
    root = Path(root)
    for c in range(num_classes):
        for v in range(per_class):
            make_moving_shapes_video(root / f"class_{c}" / f"clip_{v}.mp4", seed=seed + c * per_class + v, **kwargs)
    return root
