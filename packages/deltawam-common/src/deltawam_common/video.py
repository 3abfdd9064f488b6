"""Reading and writing videos with PyAV (any container FFmpeg reads), frames as uint8 RGB (T, 3, H, W)."""

import logging
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import torch

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg", ".gif"}


class VideoError(RuntimeError):
    """A video that cannot be opened or decoded."""


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    fps: float
    num_frames: int
    height: int
    width: int

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps


def list_videos(root: str | Path) -> list[Path]:
    """Every video file under `root` (a folder of videos or of class folders of videos), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"video source {root} is not a folder")
    return sorted(p for p in root.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())


def read_video(path: str | Path, max_frames: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """All frames (T, 3, H, W) uint8 and their presentation times (T,) in seconds, re-based to start at 0."""
    frames, times = [], []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(float(frame.time) if frame.time is not None else len(times) / float(stream.average_rate))
                if max_frames is not None and len(frames) >= max_frames:
                    break
    except (av.FFmpegError, IndexError, ValueError) as err:
        raise VideoError(f"cannot decode {path}: {err}") from err
    if not frames:
        raise VideoError(f"{path} has no decodable video frames")
    t = torch.tensor(times, dtype=torch.float64)
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).contiguous(), (t - t[0]).float()


def read_frames(path: str | Path, times_s: list[float]) -> torch.Tensor:
    """The frames nearest to `times_s` (seconds from the first frame), (len, 3, H, W) uint8: seeks to the keyframe
    before the first time and decodes only up to the last, so long videos cost what the clip needs."""
    want = sorted(set(times_s))
    best: dict[float, tuple[float, np.ndarray]] = {}
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            start = float(stream.start_time * stream.time_base) if stream.start_time is not None else 0.0
            container.seek(int((start + want[0]) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                t = float(frame.time) - start
                image = None
                for w in want:
                    if w not in best or abs(t - w) < best[w][0]:
                        image = frame.to_ndarray(format="rgb24") if image is None else image
                        best[w] = (abs(t - w), image)
                if t >= want[-1]:  # no later frame can be nearer
                    break
    except (av.FFmpegError, IndexError, ValueError) as err:
        raise VideoError(f"cannot decode {path}: {err}") from err
    if len(best) < len(want):
        raise VideoError(f"{path}: no frames near {want}")
    return torch.from_numpy(np.stack([best[t][1] for t in times_s])).permute(0, 3, 1, 2).contiguous()


def probe_video(path: str | Path) -> VideoInfo:
    """Frame rate, frame count and size; decodes the stream when the container does not state its length, so a
    truncated file is found here rather than in the middle of training."""
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            fps = float(stream.average_rate or stream.guessed_rate or 0)
            count = sum(1 for _ in container.demux(stream) if _.size > 0)
            height, width = stream.codec_context.height, stream.codec_context.width
    except (av.FFmpegError, IndexError, ValueError) as err:
        raise VideoError(f"cannot open {path}: {err}") from err
    if fps <= 0 or count == 0 or height == 0:
        raise VideoError(f"{path} has no usable video stream (fps {fps}, {count} packets)")
    return VideoInfo(Path(path), fps, count, height, width)


def index_videos(paths: list[Path]) -> tuple[list[VideoInfo], list[Path]]:
    """Probe every video; unreadable ones are skipped with a warning and returned as the second list."""
    infos, skipped = [], []
    for path in paths:
        try:
            infos.append(probe_video(path))
        except VideoError as err:
            log.warning("skipping unreadable video: %s", err)
            skipped.append(path)
    return infos, skipped


def write_video(path: str | Path, frames: torch.Tensor | np.ndarray, fps: float, crf: int = 18) -> Path:
    """Encode uint8 RGB frames, (T, 3, H, W) or (T, H, W, 3), as H.264 mp4 (even sides, yuv420p)."""
    array = frames.cpu().numpy() if isinstance(frames, torch.Tensor) else np.asarray(frames)
    if array.shape[1] == 3 and array.shape[-1] != 3:
        array = array.transpose(0, 2, 3, 1)
    assert array.dtype == np.uint8 and array.ndim == 4, (
        f"frames must be uint8 (T, H, W, 3), got {array.dtype} {array.shape}"
    )
    h, w = array.shape[1] // 2 * 2, array.shape[2] // 2 * 2
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(crf)}
        for image in array:
            container.mux(
                stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image[:h, :w]), format="rgb24"))
            )
        container.mux(stream.encode())
    return path
