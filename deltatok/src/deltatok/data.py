"""Training pairs (previous frame, current frame) at random gaps in seconds, from videos or LeRobot datasets.

Sample i is a pure function of (seed, i): a resumed run continues with exactly the pairs it would have seen, and
each process of a distributed run takes its own indices.
"""

import logging
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from deltawam_common.video import VideoError, VideoInfo, index_videos, list_videos, read_frames
from torch.utils.data import Dataset

from deltatok.configs import PairConfig

log = logging.getLogger(__name__)


def random_resized_crop(
    frames_k3hw: torch.Tensor, size: int, scale: tuple[float, float], ratio: tuple[float, float], flip: bool, rng
) -> torch.Tensor:
    """One crop box and one flip, drawn once and applied to every frame given (uint8 in, uint8 out)."""
    _, _, h, w = frames_k3hw.shape
    for _ in range(10):
        area = h * w * rng.uniform(*scale)
        aspect = math.exp(rng.uniform(math.log(ratio[0]), math.log(ratio[1])))
        ch, cw = round(math.sqrt(area / aspect)), round(math.sqrt(area * aspect))
        if 0 < ch <= h and 0 < cw <= w:
            break
    else:
        ch = cw = min(h, w)
    y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    crop = frames_k3hw[:, :, y : y + ch, x : x + cw].float()
    out = F.interpolate(crop, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    if flip and rng.random() < 0.5:
        out = out.flip(-1)
    return out.round().clamp(0, 255).to(torch.uint8)


class PairDataset(Dataset):
    """Map-style over sample indices; `__getitem__(i)` returns {"frames": (2, 3, R, R) uint8, "gap_s": float}."""

    def __init__(self, config: PairConfig, length: int):
        self.config, self.length = config, length
        self.skipped: list[str] = []

    def __len__(self) -> int:
        return self.length

    def draw_gap(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.config.gap_min_s, self.config.gap_max_s))

    def __getitem__(self, index: int) -> dict:
        c = self.config
        for attempt in range(20):
            rng = np.random.default_rng([c.seed, index, attempt])
            try:
                pair, gap = self.read_pair(rng)
            except VideoError as err:  # found only when decoding: warn, count, and draw another source
                log.warning("skipping unreadable sample: %s", err)
                self.skipped.append(str(err))
                continue
            frames = random_resized_crop(pair, c.resolution, c.crop_scale, c.crop_ratio, c.flip, rng)
            return {"frames": frames, "gap_s": gap}
        raise VideoError(f"20 unreadable draws in a row for sample {index}: is {c.source} intact?")

    def read_pair(self, rng: np.random.Generator) -> tuple[torch.Tensor, float]:
        raise NotImplementedError


class VideoPairs(PairDataset):
    """Pairs from a folder of videos (any container PyAV reads); unreadable files are skipped and counted."""

    def __init__(self, config: PairConfig, length: int):
        super().__init__(config, length)
        paths = list_videos(config.source)
        self.videos, skipped = index_videos(paths)
        self.skipped = [str(p) for p in skipped]
        self.videos = [v for v in self.videos if v.num_frames >= 2]
        if not self.videos:
            raise ValueError(
                f"no readable video with two or more frames under {config.source} ({len(paths)} files found)"
            )

    def read_pair(self, rng: np.random.Generator) -> tuple[torch.Tensor, float]:
        video: VideoInfo = self.videos[int(rng.integers(len(self.videos)))]
        last = (video.num_frames - 1) / video.fps
        step = max(1, round(min(self.draw_gap(rng), last) * video.fps))  # snap the gap to whole frames
        first = int(rng.integers(0, video.num_frames - step))
        t0, t1 = first / video.fps, (first + step) / video.fps
        return read_frames(video.path, [t0, t1]), step / video.fps


class LeRobotPairs(PairDataset):
    """Pairs of one camera's frames within one episode of a LeRobot (v3) dataset."""

    def __init__(self, config: PairConfig, length: int):
        super().__init__(config, length)
        try:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset
        except ImportError as err:
            raise ImportError("reading LeRobot datasets needs `pip install deltatok[lerobot]`") from err
        root = Path(config.source)
        self.dataset = (
            LeRobotDataset(root.name, root=root)
            if (root / "meta" / "info.json").is_file()
            else LeRobotDataset(config.source)
        )
        cameras = self.dataset.meta.camera_keys
        if config.camera is not None and config.camera not in cameras:
            raise ValueError(f"camera '{config.camera}' is not in {config.source}; its cameras are {cameras}")
        self.cameras = [config.camera] if config.camera else cameras
        if not self.cameras:
            raise ValueError(f"{config.source} has no camera features")
        episodes = self.dataset.meta.episodes
        spans = zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True)
        self.spans = [(int(a), int(b)) for a, b in spans if int(b) - int(a) >= 2]
        if not self.spans:
            raise ValueError(f"{config.source} has no episode with two or more frames")
        self.fps = float(self.dataset.fps)

    def frame(self, index: int, camera: str) -> torch.Tensor:
        image = self.dataset[index][camera]
        return image if image.dtype == torch.uint8 else (image * 255).round().clamp(0, 255).to(torch.uint8)

    def read_pair(self, rng: np.random.Generator) -> tuple[torch.Tensor, float]:
        start, end = self.spans[int(rng.integers(len(self.spans)))]
        camera = self.cameras[int(rng.integers(len(self.cameras)))]
        step = min(max(1, round(self.draw_gap(rng) * self.fps)), end - start - 1)
        first = int(rng.integers(start, end - step))
        return torch.stack([self.frame(first, camera), self.frame(first + step, camera)]), step / self.fps


def make_pairs(config: PairConfig, length: int) -> PairDataset:
    """A video folder or a LeRobot dataset, told apart by LeRobot's meta/info.json (or a non-folder repo id)."""
    if not config.source:
        raise ValueError("no data source: set --data.source to a folder of videos or a LeRobot dataset")
    root = Path(config.source)
    if not root.exists() and (config.source.startswith((".", "/", "~")) or config.source.count("/") != 1):
        raise FileNotFoundError(f"data source {config.source} does not exist (nor is it a hub repo id 'user/name')")
    if (root / "meta" / "info.json").is_file() or not root.exists():
        return LeRobotPairs(config, length)
    return VideoPairs(config, length)
