"""The on-disk delta-token cache: frozen work (DINO features, DeltaTok encoding) done once per dataset.

For every sequence and view it stores `first[t]` = g(black, frame t) and, for every stride s a clip can use,
`stride_s[t]` = g(frame t - s, frame t). Any clip (start a, gaps s_1..s_{T-1}) is then read, never encoded:
tokens = first[a], stride_{s_1}[a + s_1], ... . Files are written atomically and `index.json` last, so an interrupted
build resumes and a cache without its index is never read. The backbone and the tokenizer are known by their weights
(`weights_digest`), so a tokenizer retrained into the same folder never reads the tokens of the one before.
"""

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import torch
from deltawam_common.files import atomic_write
from deltawam_common.video import read_video
from safetensors.torch import load_file, save_file
from torch.utils.data import Dataset
from tqdm import tqdm

from deltaworld.data import (
    ClipConfig,
    Sequence,
    VideoFolder,
    center_resize,
    clip_times,
    draw_clip,
    index_sources,
    strides_of,
)

INDEX = "index.json"


def weights_digest(module: torch.nn.Module) -> str:
    """sha256 of a module's parameters and buffers (names, shapes, values): which weights produced the cache."""
    h = hashlib.sha256()
    for name, t in sorted(module.state_dict().items()):
        h.update(f"{name}{tuple(t.shape)}{t.dtype}".encode())
        h.update(t.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:20]


def named(name: str, module: torch.nn.Module) -> str:
    """A frozen part as a fingerprint knows it: "name@digest"."""
    return f"{name}@{weights_digest(module)}"


def same(key: str, cached, wanted) -> bool:
    """Whether a fingerprint entry matches; the tokenizer's ("name@digest") by its digest alone, so the same
    tokenizer found through another folder (a checkpoint's copy of it, a moved run) reads the cache it built."""
    if key == "tokenizer" and isinstance(cached, str) and isinstance(wanted, str):
        return cached.rsplit("@", 1)[-1] == wanted.rsplit("@", 1)[-1]
    return cached == wanted


def fingerprint(config: ClipConfig, views: list[str], tokenizer: str, backbone: str) -> dict:
    """What the cached tokens depend on (the parts as `named` gives them); a cache built with anything else is
    refused."""
    return {"sources": list(config.sources), "views": views, "resolution": config.resolution,
            "tokenizer": tokenizer, "backbone": backbone}  # fmt: skip


def sequence_frames(source, seq: Sequence) -> torch.Tensor:
    if isinstance(source, VideoFolder):  # decode the file once, front to back
        return read_video(seq.key)[0][: seq.num_frames, None]
    return source.read(seq, list(range(seq.num_frames)))


@torch.no_grad()
def encode_sequence(
    frames_tv3hw, strides, backbone, tokenizer, resolution: int, window: int = 16, features_dtype=None
) -> dict:
    """Tokens of one sequence (T, V, D) per stride, in windows of frames so memory stays bounded. With
    `features_dtype`, also the DINO maps of every frame, "features" (T, V, N, D) in that dtype (on the CPU)."""
    t, v = frames_tv3hw.shape[:2]
    device = next(tokenizer.parameters()).device
    black = backbone.black(resolution, resolution)
    pad = max(strides)
    out = {"first": [], **{f"stride_{s}": [] for s in strides}}
    if features_dtype is not None:
        out["features"] = []
    for a in range(0, t, window):
        lo, hi = max(0, a - pad), min(t, a + window)
        images = center_resize(frames_tv3hw[lo:hi].flatten(0, 1), resolution).to(device)
        feats = backbone(images).view(hi - lo, v, -1, black.shape[-1])  # frames lo..hi-1
        cur = feats[a - lo :]
        if features_dtype is not None:
            out["features"].append(cur.to("cpu", features_dtype))
        out["first"].append(tokenizer.encode(black.expand_as(cur), cur).cpu())
        for s in strides:  # targets a..hi-1 with their frame - s, where it exists
            first_target = max(a, s)
            if first_target < hi:
                prev = feats[first_target - s - lo : hi - s - lo]
                out[f"stride_{s}"].append(tokenizer.encode(prev, feats[first_target - lo :]).cpu())
    d = black.shape[-1]
    return {k: torch.cat(parts) if parts else torch.zeros(0, v, d) for k, parts in out.items()}


def build_cache(config: ClipConfig, folder: str | Path, backbone, tokenizer, tokenizer_name: str, backbone_name: str):
    """Encode every sequence of the sources once; skips sequences already on disk (a resumed build)."""
    folder = Path(folder)
    sources, sequences, _ = index_sources(config)
    views = sources[0].views
    for i, seq in enumerate(tqdm(sequences, desc="token cache", unit="seq")):
        path = folder / f"seq-{i:06d}.safetensors"
        if path.is_file():
            continue
        strides = strides_of(config, seq.fps)
        tokens = encode_sequence(
            sequence_frames(sources[seq.source], seq), strides, backbone, tokenizer, config.resolution
        )
        atomic_write(path, lambda tmp, tokens=tokens: save_file({k: v.contiguous() for k, v in tokens.items()}, tmp))
    index = {
        "fingerprint": fingerprint(config, views, tokenizer_name, backbone_name),
        "sequences": [asdict(s) | {"strides": strides_of(config, s.fps)} for s in sequences],
    }
    atomic_write(folder / INDEX, lambda p: Path(p).write_text(json.dumps(index, indent=1) + "\n"))
    return TokenCache(folder)


class TokenCache:
    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not (self.folder / INDEX).is_file():
            raise FileNotFoundError(f"{self.folder} is not a complete token cache (no {INDEX}): build it first")
        index = json.loads((self.folder / INDEX).read_text())
        self.fingerprint = index["fingerprint"]
        self.strides = [s.pop("strides") for s in index["sequences"]]
        self.sequences = [Sequence(**s) for s in index["sequences"]]
        self._loaded: dict[int, dict[str, torch.Tensor]] = {}

    def check(self, config: ClipConfig, expected: dict) -> None:
        """Fail, saying what differs, unless this cache holds the tokens `config` would compute."""
        diff = {k: (self.fingerprint.get(k), v) for k, v in expected.items() if not same(k, self.fingerprint.get(k), v)}
        for i, seq in enumerate(self.sequences):
            missing = sorted(set(strides_of(config, seq.fps)) - set(self.strides[i]))
            if missing:
                diff["strides"] = (self.strides[i], f"also {missing} for {seq.key}")
                break
        if diff:
            lines = ", ".join(f"{k}: cache has {a!r}, run needs {b!r}" for k, (a, b) in diff.items())
            raise ValueError(
                f"token cache {self.folder} does not match this run ({lines}): rebuild it into a new folder"
            )

    def tokens(self, seq_index: int, indices: list[int]) -> torch.Tensor:
        """(T, V, D): the first frame against black, then each frame against the previous one of the clip."""
        if seq_index not in self._loaded:
            self._loaded[seq_index] = load_file(self.folder / f"seq-{seq_index:06d}.safetensors")
        data = self._loaded[seq_index]
        out = [data["first"][indices[0]]]
        for prev, cur in zip(indices, indices[1:], strict=False):
            s = cur - prev
            out.append(data[f"stride_{s}"][cur - s])  # stride_s row r holds target frame r + s
        return torch.stack(out)


class CachedClipDataset(Dataset):
    """The clips `ClipDataset` would draw, as cached tokens: {"tokens": (T, V, D), "times", "instruction", "source"}."""

    def __init__(self, config: ClipConfig, cache: TokenCache, length: int):
        self.config, self.cache, self.length = config, cache, length
        self.index = {id(s): i for i, s in enumerate(cache.sequences)}
        self.skipped: list[str] = []

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        seq, indices = draw_clip(self.config, self.cache.sequences, index)
        return {
            "tokens": self.cache.tokens(self.index[id(seq)], indices),
            "times": clip_times(seq, indices),
            "instruction": seq.instruction,
            "source": seq.source,
        }
