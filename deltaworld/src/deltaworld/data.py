"""Training clips: T frames per view at random gaps (seconds, snapped to whole frames), from folders of videos
(Kinetics-style class folders allowed) and from LeRobot datasets (several cameras, the task string as instruction).

Clip i is a pure function of (seed, i): the sequence, the gaps and the start are drawn from `default_rng([seed, i])`.
A token cache (`deltaworld.cache`) holds the same sequence index, so cached and on-the-fly runs draw the same clips.
"""

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from deltatok.data import random_resized_crop
from deltawam_common.video import VideoError, index_videos, list_videos, read_frames
from torch.utils.data import Dataset

from deltaworld.configs import ClipConfig

log = logging.getLogger(__name__)


@dataclass
class Sequence:
    """One video, or one episode of a LeRobot dataset: frames [start, start + num_frames) of the source."""

    key: str
    source: int
    start: int
    num_frames: int
    fps: float
    instruction: str = ""


def strides_of(config: ClipConfig, fps: float) -> list[int]:
    """Every gap, in frames, that clips of this fps can have."""
    if config.fixed_stride > 0:
        return [config.fixed_stride]
    low, high = (max(1, round(g * fps)) for g in config.gap_s)
    return list(range(low, high + 1))


def draw_clip(
    config: ClipConfig, sequences: list[Sequence], index: int, attempt: int = 0
) -> tuple[Sequence, list[int]]:
    """(sequence, frame indices within it) of clip `index`."""
    rng = np.random.default_rng([config.seed, index, attempt])
    if config.balance_sources:
        sources = sorted({s.source for s in sequences})
        chosen = sources[int(rng.integers(len(sources)))]
        pool = [s for s in sequences if s.source == chosen]
    else:
        pool = sequences
    seq = pool[int(rng.integers(len(pool)))]
    allowed = strides_of(config, seq.fps)
    max_stride = (seq.num_frames - 1) // (config.num_frames - 1)
    allowed = [s for s in allowed if s <= max_stride] or [min(allowed[0], max_stride)]
    gaps = rng.choice(allowed, size=config.num_frames - 1)
    start = int(rng.integers(0, seq.num_frames - int(gaps.sum())))
    return seq, [start, *(start + np.cumsum(gaps)).tolist()]


def clip_times(seq: Sequence, indices: list[int]) -> torch.Tensor:
    """Seconds since the clip's first frame (float32)."""
    return torch.tensor([(i - indices[0]) / seq.fps for i in indices], dtype=torch.float32)


def center_resize(frames_k3hw: torch.Tensor, size: int) -> torch.Tensor:
    """Central square crop, resized to size x size (deterministic; uint8 in, uint8 out)."""
    h, w = frames_k3hw.shape[-2:]
    side = min(h, w)
    y, x = (h - side) // 2, (w - side) // 2
    crop = frames_k3hw[..., y : y + side, x : x + side].float()
    out = F.interpolate(crop, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return out.round().clamp(0, 255).to(torch.uint8)


def as_pictures(frames_k3hw: torch.Tensor, side: int) -> list:
    """Frames as (side, side, 3) uint8 arrays, for picture grids and videos."""
    return list(center_resize(frames_k3hw, side).permute(0, 2, 3, 1).numpy())


class FrameSource:
    """Reads frames (by index within a sequence) of all views: (len, V, 3, H, W) uint8."""

    name: str
    views: list[str]

    def sequences(self, source_index: int, config: ClipConfig) -> list[Sequence]:
        raise NotImplementedError

    def read(self, seq: Sequence, indices: list[int]) -> torch.Tensor:
        raise NotImplementedError


class VideoFolder(FrameSource):
    """Every video under a folder; unreadable ones are skipped and counted in `skipped`."""

    def __init__(self, root: str):
        self.name, self.views = root, ["video"]
        self.paths = list_videos(root)
        self.infos, skipped = index_videos(self.paths)
        self.skipped = [str(p) for p in skipped]
        if not self.infos:
            raise ValueError(f"no readable video under {root} ({len(self.paths)} video files found)")
        self.by_key = {str(info.path): info for info in self.infos}

    def sequences(self, source_index: int, config: ClipConfig) -> list[Sequence]:
        return [Sequence(str(i.path), source_index, 0, i.num_frames, i.fps) for i in self.infos]

    def read(self, seq: Sequence, indices: list[int]) -> torch.Tensor:
        return read_frames(seq.key, [i / seq.fps for i in indices])[:, None]


class LeRobotSource(FrameSource):
    """A LeRobot v3 dataset: one sequence per episode, the episode's task string as instruction."""

    def __init__(self, source: str, cameras: list[str] | None):
        try:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset
        except ImportError as err:
            raise ImportError("reading LeRobot datasets needs `pip install deltaworld[lerobot]`") from err
        root = Path(source)
        local = (root / "meta" / "info.json").is_file()
        self.dataset = LeRobotDataset(root.name, root=root) if local else LeRobotDataset(source)
        self.name = source
        available = list(self.dataset.meta.camera_keys)
        if not available:
            raise ValueError(f"{source} has no camera features")
        self.views = [resolve_camera(c, available, source) for c in cameras] if cameras else available
        self.skipped: list[str] = []

    def sequences(self, source_index: int, config: ClipConfig) -> list[Sequence]:
        episodes = self.dataset.meta.episodes
        rows = zip(episodes["episode_index"], episodes["dataset_from_index"], episodes["dataset_to_index"],
                   episodes["tasks"], strict=True)  # fmt: skip
        fps = float(self.dataset.fps)
        return [
            Sequence(f"{self.name}#episode-{int(e)}", source_index, int(a), int(b) - int(a), fps, " ".join(tasks))
            for e, a, b, tasks in rows
        ]

    def read(self, seq: Sequence, indices: list[int]) -> torch.Tensor:
        frames = []
        for i in indices:
            item = self.dataset[seq.start + i]
            frames.append(torch.stack([to_uint8(item[v]) for v in self.views]))
        return torch.stack(frames)


def to_uint8(image: torch.Tensor) -> torch.Tensor:
    return image if image.dtype == torch.uint8 else (image * 255).round().clamp(0, 255).to(torch.uint8)


def resolve_camera(name: str, available: list[str], source: str) -> str:
    for key in (name, f"observation.images.{name}"):
        if key in available:
            return key
    short = [k.removeprefix("observation.images.") for k in available]
    raise ValueError(f"camera '{name}' is not in {source}; its cameras are {short}: set --data.cameras to those")


def open_source(source: str, cameras: list[str] | None) -> FrameSource:
    """A folder of videos or a LeRobot dataset, told apart by LeRobot's meta/info.json (or a hub id 'user/name')."""
    root = Path(source)
    if (root / "meta" / "info.json").is_file() or (not root.exists() and source.count("/") == 1):
        return LeRobotSource(source, cameras)
    if not root.exists():
        raise FileNotFoundError(f"data source {source} does not exist (nor is it a hub repo id 'user/name')")
    return VideoFolder(source)


def index_sources(config: ClipConfig) -> tuple[list[FrameSource], list[Sequence], int]:
    """Open every source and list its sequences long enough for one clip; returns (sources, sequences, #too short)."""
    if not config.sources:
        raise ValueError("no data: set --data.sources to video folders and/or LeRobot datasets")
    sources = [open_source(s, config.cameras) for s in config.sources]
    views = {len(s.views) for s in sources}
    if len(views) > 1:
        raise ValueError(
            f"sources have different numbers of views {[len(s.views) for s in sources]}: set --data.cameras"
        )
    sequences, short = [], 0
    for i, src in enumerate(sources):
        for seq in src.sequences(i, config):
            need = (config.num_frames - 1) * (config.fixed_stride or 1) + 1
            if seq.num_frames >= need:
                sequences.append(seq)
            else:
                short += 1
    if not sequences:
        raise ValueError(
            f"no sequence has the {config.num_frames} frames a clip needs ({short} too short): lower --data.num_frames "
            f"or --data.fixed_stride, or add longer videos/episodes"
        )
    if short:
        log.warning("%d sequences shorter than a clip were left out", short)
    return sources, sequences, short


class ClipDataset(Dataset):
    """On-the-fly clips: {"frames": (T, V, 3, R, R) uint8, "times": (T,), "instruction": str, "source": int}."""

    def __init__(self, config: ClipConfig, length: int):
        self.config, self.length = config, length
        self.sources, self.sequences, self.too_short = index_sources(config)
        self.skipped = [p for s in self.sources for p in s.skipped]

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        c = self.config
        for attempt in range(20):
            seq, indices = draw_clip(c, self.sequences, index, attempt)
            try:
                frames = self.sources[seq.source].read(seq, indices)  # (T, V, 3, H, W)
            except VideoError as err:
                log.warning("skipping unreadable clip: %s", err)
                self.skipped.append(str(err))
                continue
            t, v = frames.shape[:2]
            flat = frames.flatten(0, 1)
            if c.augment:
                rng = np.random.default_rng([c.seed, index, attempt, 1])
                flat = random_resized_crop(flat, c.resolution, c.crop_scale, c.crop_ratio, c.flip, rng)
            else:
                flat = center_resize(flat, c.resolution)
            return {
                "frames": flat.view(t, v, *flat.shape[1:]),
                "times": clip_times(seq, indices),
                "instruction": seq.instruction,
                "source": seq.source,
            }
        raise VideoError(f"20 unreadable draws in a row for clip {index}: are the sources intact?")
