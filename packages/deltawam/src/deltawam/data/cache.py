"""The frozen-output cache: DINO maps and delta tokens of every frame of a LeRobot dataset, computed once.

Stage 2 never trains the backbone or the tokenizer, so their outputs are reused across epochs instead of decoding
video and running DINOv3 every step. Per episode of n frames and view, `ep-XXXXXX.safetensors` holds:
- `features` (n, V, N, D): the DINO maps of every frame (the anchor when that frame is "now"), float16 by default;
- `tokens` (n + stride, V, D): row j = g(frame clamp(j - stride), frame clamp(j)), for j = 0 .. n - 1 + stride, where
  clamp keeps a position inside the episode. A sample's frame at position j < 0 reads row 0 and one past the last
  row reads the last: exactly the tokens that LeRobot's edge clamping of the frames gives (the padded frames repeat
  the edge frame);
- `black` (n, V, D): g(black frame, frame j), the first context token (DeltaWorld's clip convention).
Rows come from `deltaworld.cache.encode_sequence` on the episode padded by `stride` copies of its first and last
frame. Files are written atomically and `index.json` (the fingerprint: dataset, views, resolution, stride, backbone
and tokenizer weights) last; an interrupted build resumes, and a cache built with anything else is refused.
"""

import json
from pathlib import Path

import numpy as np
import torch
from deltawam_common.files import atomic_write
from deltaworld.cache import encode_sequence, fingerprint, named, same
from deltaworld.configs import ClipConfig
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from deltawam.data.layout import SampleLayout
from deltawam.data.samples import check_dataset, open_metadata

INDEX = "index.json"
DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}


def expected_fingerprint(dataset_root: Path, layout: SampleLayout, resolution: int, backbone, tokenizer,
                         backbone_name: str, tokenizer_name: str) -> dict:  # fmt: skip
    config = ClipConfig(sources=[str(Path(dataset_root).resolve())], resolution=resolution)
    out = fingerprint(config, list(layout.cameras), named(tokenizer_name, tokenizer), named(backbone_name, backbone))
    return out | {"stride": layout.stride}


def episode_frames(meta, episode: int, cameras: list[str], video_backend: str | None = None) -> torch.Tensor:
    """Every frame of one episode, all views: uint8 (n, V, 3, H, W), decoded front to back."""
    from lerobot.datasets.video_utils import decode_video_frames

    ep = meta.episodes[episode]
    n = int(ep["length"])
    views = []
    for cam in cameras:
        key = f"observation.images.{cam}"
        if key not in meta.video_keys:
            raise ValueError(f"camera {cam} is stored as images, not video; the cache reads video datasets")
        start = float(ep[f"videos/{key}/from_timestamp"])
        times = [start + i / meta.fps for i in range(n)]
        frames = decode_video_frames(meta.root / meta.get_video_file_path(episode, key), times, 1e-4, video_backend,
                                     return_uint8=True)  # fmt: skip
        views.append(frames.reshape(n, *frames.shape[-3:]))
    return torch.stack(views, dim=1)


@torch.no_grad()
def encode_episode(frames_nv3hw: torch.Tensor, stride: int, backbone, tokenizer, resolution: int,
                   features_dtype: torch.dtype) -> dict[str, torch.Tensor]:  # fmt: skip
    n = frames_nv3hw.shape[0]
    padded = torch.cat([frames_nv3hw[:1].expand(stride, *frames_nv3hw.shape[1:]), frames_nv3hw,
                        frames_nv3hw[-1:].expand(stride, *frames_nv3hw.shape[1:])])  # fmt: skip
    out = encode_sequence(padded, [stride], backbone, tokenizer, resolution, features_dtype=features_dtype)
    # padded position q = j + stride; stride row r holds g(P[r], P[r + stride]) = the token of frame j = r
    return {"features": out["features"][stride : stride + n].contiguous(),
            "tokens": out[f"stride_{stride}"].float().contiguous(),
            "black": out["first"][stride : stride + n].float().contiguous()}  # fmt: skip


class FrameCache:
    """A built cache (see the module doc); `read(episode, position, frame_positions, n)` gives one sample's part.
    When its files add up to at most `memory_bytes`, each episode is read whole once and held: a training step reads
    a batch of samples, and opening one file per sample cost the demo's policy a sixth of each step."""

    def __init__(self, folder: str | Path, memory_bytes: int = 0):
        self.folder = Path(folder)
        if not (self.folder / INDEX).is_file():
            raise FileNotFoundError(f"{self.folder} is not a complete frame cache (no {INDEX}): build it first")
        index = json.loads((self.folder / INDEX).read_text())
        self.fingerprint = index["fingerprint"]
        self.lengths = {int(e): int(n) for e, n in index["episodes"].items()}
        self.stride = int(self.fingerprint["stride"])
        size = sum(self.path(e).stat().st_size for e in self.lengths)
        self.held: dict[int, dict[str, torch.Tensor]] | None = {} if size <= memory_bytes else None

    def check(self, expected: dict) -> None:
        """Fail, saying what differs, unless this cache holds what `expected` (a fingerprint) describes. The
        tokenizer is known by its weights ("name@digest": the digest), so the same tokenizer found through another
        folder (a checkpoint's copy of it, `--init`, a moved run) reads the cache it built."""
        diff = {k: (self.fingerprint.get(k), v) for k, v in expected.items() if not same(k, self.fingerprint.get(k), v)}
        if diff:
            lines = ", ".join(f"{k}: cache has {a!r}, run needs {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"frame cache {self.folder} does not match this run ({lines}): build it into a new folder")

    def check_dataset(self, meta) -> None:
        lengths = {int(e): int(n) for e, n in zip(meta.episodes["episode_index"], meta.episodes["length"], strict=True)}
        if lengths != self.lengths:
            raise ValueError(f"frame cache {self.folder} was built for other episodes than {meta.root} has "
                             f"({len(self.lengths)} cached, {len(lengths)} in the dataset): rebuild it")  # fmt: skip

    def path(self, episode: int) -> Path:
        return self.folder / f"ep-{episode:06d}.safetensors"

    def read(self, episode: int, position: int, frame_positions: np.ndarray, n: int) -> dict[str, torch.Tensor]:
        """Anchor maps (V, N, D) at `position`, tokens (T, V, D) at `frame_positions` (clamped), black token (V, D)."""
        rows = np.clip(frame_positions, 0, n - 1 + self.stride)
        first = int(np.clip(frame_positions[0], 0, n - 1))
        if self.held is not None:
            if episode not in self.held:
                self.held[episode] = load_file(self.path(episode))
            ep = self.held[episode]
            # copies, never views of the held episode: a caller may change a sample in place
            features = ep["features"][position].to(torch.float32, copy=True)
            tokens, black = ep["tokens"][rows], ep["black"][first].clone()
        else:
            with safe_open(self.path(episode), framework="pt") as f:
                features = f.get_slice("features")[position].float()
                tokens = f.get_slice("tokens")
                tokens = torch.stack([tokens[int(r)] for r in rows])
                black = f.get_slice("black")[first]
        return {"features_vnd": features, "tokens_tvd": tokens, "black_token_vd": black}


def build_cache(dataset: str | Path, folder: str | Path, backbone, tokenizer, layout: SampleLayout, resolution: int,
                backbone_name: str, tokenizer_name: str, features_dtype: str = "float16",
                video_backend: str | None = None, memory_bytes: int = 0) -> FrameCache:  # fmt: skip
    """Encode every episode of `dataset` once into `folder` (episodes already there are kept: a resumed build).
    Under torch.distributed, each rank encodes its share of the episodes and rank 0 writes the index."""
    if features_dtype not in DTYPES:
        raise ValueError(f"features_dtype must be one of {list(DTYPES)}, got {features_dtype!r}")
    folder = Path(folder)
    meta = open_metadata(dataset)
    check_dataset(meta, layout)
    expected = expected_fingerprint(meta.root, layout, resolution, backbone, tokenizer, backbone_name, tokenizer_name)
    expected["features_dtype"] = features_dtype
    if (folder / INDEX).is_file():  # built: it must be this one
        cache = FrameCache(folder, memory_bytes)
        cache.check(expected)
        return cache
    if (folder / "fingerprint.json").is_file():  # a build in progress: it must be the same one
        started = json.loads((folder / "fingerprint.json").read_text())
        if started.keys() != expected.keys() or not all(same(k, started[k], v) for k, v in expected.items()):
            raise ValueError(f"{folder} holds a partial cache of another build ({started}): use another folder")
    rank, world = 0, 1
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
    if rank == 0:
        atomic_write(folder / "fingerprint.json", lambda p: Path(p).write_text(json.dumps(expected, indent=1)))
    episodes = [int(e) for e in meta.episodes["episode_index"]]
    lengths = {int(e): int(n) for e, n in zip(meta.episodes["episode_index"], meta.episodes["length"], strict=True)}
    mine = [e for i, e in enumerate(episodes) if i % world == rank]
    for e in tqdm(mine, desc="frame cache", unit="ep", disable=rank != 0):
        path = folder / f"ep-{e:06d}.safetensors"
        if path.is_file():
            continue
        frames = episode_frames(meta, e, list(layout.cameras), video_backend)
        tensors = encode_episode(frames, layout.stride, backbone, tokenizer, resolution, DTYPES[features_dtype])
        atomic_write(path, lambda tmp, t=tensors: save_file(t, tmp))
    if world > 1:
        torch.distributed.barrier()
    if rank == 0:
        missing = [e for e in episodes if not (folder / f"ep-{e:06d}.safetensors").is_file()]
        if missing:
            raise RuntimeError(f"frame cache {folder}: episodes {missing[:8]} were not encoded")
        index = {"fingerprint": expected, "episodes": {str(e): lengths[e] for e in episodes}}
        atomic_write(folder / INDEX, lambda p: Path(p).write_text(json.dumps(index, indent=1) + "\n"))
    if world > 1:
        torch.distributed.barrier()
    return FrameCache(folder, memory_bytes)


def cache_for(model, dataset: str | Path, folder: str | Path, features_dtype: str = "float16",
              memory_bytes: int = 0) -> FrameCache:  # fmt: skip
    """The cache of `dataset` for a `DeltaWAM` (its backbone, tokenizer, cameras, resolution, stride): built or
    resumed if needed, refused if it was built for another model."""
    c = model.config
    return build_cache(dataset, folder, model.backbone, model.tokenizer, SampleLayout.of(c), c.resolution,
                       json.dumps(c.backbone.to_dict(), sort_keys=True), c.tokenizer or "random",
                       features_dtype, memory_bytes=memory_bytes)  # fmt: skip
