"""The conditioning memory: named parts -> one token sequence in the model width.

A memory is a mapping from part name to either a tensor or a :class:`MemoryPart`:

- ``(B, n, dim)``: n tokens, all of camera 0, slots 0 .. n-1, time 0;
- ``(B, V, n, dim)``: n tokens per camera for V cameras; camera v, slot = index within the camera, time 0;
- ``MemoryPart(tokens, camera=..., position=..., time=..., mask=...)`` to set any of those explicitly. Each index tensor
  broadcasts to ``tokens.shape[:-1]``; ``mask`` is True for real tokens (False = padding, never attended to).

Each part has its own LayerNorm + Linear projection into the model width and its own embeddings, added after the
projection: a type embedding (always), a camera embedding (``num_cameras > 1``), a slot-position embedding
(``positions``) and a sinusoidal time embedding (``time``). The parts are concatenated in config order and normalised by
one shared LayerNorm. Parts that are not required can be left out of the mapping.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .configuration_action_dit import ActionDiTConfig, MemoryPartConfig


@dataclass
class MemoryPart:
    """A memory part with explicit indices. ``tokens`` is ``(B, n, dim)`` or ``(B, V, n, dim)``."""

    tokens: Tensor
    camera: Tensor | None = None
    position: Tensor | None = None
    time: Tensor | None = None
    mask: Tensor | None = None


Memory = Mapping[str, "Tensor | MemoryPart"]


@dataclass
class MemoryTokens:
    """The assembled memory: ``tokens`` (B, M, width), ``mask`` (B, M) bool or None when every token is real, and the
    ``[start, end)`` span of each part present, in order."""

    tokens: Tensor
    mask: Tensor | None
    spans: dict[str, tuple[int, int]]


def sinusoidal_features(t: Tensor, dim: int, min_period: float, max_period: float) -> Tensor:
    """``[sin, cos]`` of ``t`` at ``dim // 2`` periods spaced geometrically in ``[min_period, max_period]``."""
    half = dim // 2
    periods = min_period * (max_period / min_period) ** torch.linspace(0, 1, half, device=t.device, dtype=torch.float32)
    angles = t.float().unsqueeze(-1) * (2 * math.pi / periods)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class PartEmbedding(nn.Module):
    """Projection and embeddings of one memory part."""

    def __init__(self, part: MemoryPartConfig, width: int, freq_dim: int, time_periods: tuple[float, float]):
        super().__init__()
        self.part = part
        self.freq_dim = freq_dim
        self.time_periods = time_periods
        self.norm = nn.LayerNorm(part.dim) if part.norm else nn.Identity()
        self.proj = nn.Linear(part.dim, width)
        self.type_embed = nn.Parameter(torch.zeros(width))
        self.camera_embed = nn.Embedding(part.num_cameras, width) if part.num_cameras > 1 else None
        self.position_embed = nn.Embedding(part.max_tokens, width) if part.positions else None
        self.time_proj = nn.Linear(freq_dim, width) if part.time else None

    def forward(self, tokens: Tensor, camera: Tensor, position: Tensor, time: Tensor) -> Tensor:
        """tokens (B, N, dim); camera, position (B, N) long; time (B, N) float -> (B, N, width)."""
        x = self.proj(self.norm(tokens)) + self.type_embed
        if self.camera_embed is not None:
            x = x + self.camera_embed(camera)
        if self.position_embed is not None:
            x = x + self.position_embed(position)
        if self.time_proj is not None:
            feats = sinusoidal_features(time, self.freq_dim, *self.time_periods).to(x.dtype)
            x = x + self.time_proj(feats)
        return x


class MemoryEncoder(nn.Module):
    """Assembles a :data:`Memory` into :class:`MemoryTokens`, with clear errors that name the part."""

    def __init__(self, config: ActionDiTConfig):
        super().__init__()
        self.config = config
        self.parts = nn.ModuleDict(
            {p.name: PartEmbedding(p, config.width, config.freq_dim, config.memory_time_periods) for p in config.memory}
        )
        self.norm = nn.LayerNorm(config.width)

    # -- validation and flattening ------------------------------------------------------------------------------------
    def _flatten(self, part: MemoryPartConfig, value: Tensor | MemoryPart, check_values: bool):
        item = value if isinstance(value, MemoryPart) else MemoryPart(value)
        x = item.tokens
        name = part.name
        if not isinstance(x, Tensor):
            raise TypeError(f"memory part {name!r} must be a tensor or a MemoryPart, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(f"memory part {name!r} must be a floating-point tensor, got {x.dtype}")
        if x.ndim not in (3, 4):
            raise ValueError(
                f"memory part {name!r} must be (B, n, {part.dim}) or (B, V, n, {part.dim}), got shape {tuple(x.shape)}"
            )
        if x.shape[-1] != part.dim:
            raise ValueError(f"memory part {name!r} has width {x.shape[-1]}, expected {part.dim}")
        if x.shape[-2] == 0:
            raise ValueError(f"memory part {name!r} has no tokens; leave the part out instead")
        lead = x.shape[:-1]
        device = x.device
        if x.ndim == 4:
            n_cam, n = x.shape[1], x.shape[2]
            if n_cam > part.num_cameras:
                raise ValueError(f"memory part {name!r} has {n_cam} cameras, at most {part.num_cameras}")
            default_camera = torch.arange(n_cam, device=device).view(1, n_cam, 1)
            default_position = torch.arange(n, device=device).view(1, 1, n)
        else:
            n = x.shape[1]
            default_camera = torch.zeros(1, 1, dtype=torch.long, device=device)
            default_position = torch.arange(n, device=device).view(1, n)
        if part.positions and item.position is None and n > part.max_tokens:
            raise ValueError(f"memory part {name!r} has {n} tokens per camera, at most {part.max_tokens}")
        total = math.prod(lead[1:])
        if total > part.max_tokens * part.num_cameras:
            raise ValueError(
                f"memory part {name!r} has {total} tokens, at most {part.max_tokens} per camera x {part.num_cameras}"
            )

        def index(v: Tensor | None, default: Tensor, what: str, dtype: torch.dtype) -> Tensor:
            v = default if v is None else torch.as_tensor(v, device=device)
            try:
                return torch.broadcast_to(v.to(device=device, dtype=dtype), lead)
            except RuntimeError as e:
                raise ValueError(
                    f"memory part {name!r}: {what} of shape {tuple(v.shape)} does not broadcast to {tuple(lead)}"
                ) from e

        camera = index(item.camera, default_camera, "camera", torch.long)
        position = index(item.position, default_position, "position", torch.long)
        time = index(item.time, torch.zeros((), device=device), "time", torch.float32)
        mask = None if item.mask is None else index(item.mask, item.mask, "mask", torch.bool)
        if check_values:
            if not torch.isfinite(x).all():
                raise ValueError(f"memory part {name!r} contains NaN or Inf")
            if item.time is not None and not torch.isfinite(time).all():
                raise ValueError(f"memory part {name!r}: time contains NaN or Inf")
            if item.camera is not None and (camera.min() < 0 or camera.max() >= part.num_cameras):
                raise ValueError(f"memory part {name!r}: camera indices must be in [0, {part.num_cameras})")
            if (
                item.position is not None
                and part.positions
                and (position.min() < 0 or position.max() >= part.max_tokens)
            ):
                raise ValueError(f"memory part {name!r}: position indices must be in [0, {part.max_tokens})")
        b = x.shape[0]
        flat = lambda t: t.reshape(b, -1)  # noqa: E731
        return (
            x.reshape(b, -1, part.dim),
            flat(camera),
            flat(position),
            flat(time),
            None if mask is None else flat(mask),
        )

    def forward(self, memory: Memory, *, drop_parts: bool = False) -> MemoryTokens:
        """``drop_parts``: hide each non-required part from each sample with its ``drop_prob`` (training)."""
        if not isinstance(memory, Mapping):
            raise TypeError(f"memory must be a mapping from part name to tensor, got {type(memory).__name__}")
        known = [p.name for p in self.config.memory]
        unknown = [k for k in memory if k not in known]
        if unknown:
            raise ValueError(f"unknown memory part(s) {unknown}; this model's parts are {known}")
        missing = [p.name for p in self.config.memory if p.required and memory.get(p.name) is None]
        if missing:
            raise ValueError(f"required memory part(s) {missing} missing (given: {list(memory)})")
        check = self.config.check_values and not torch.compiler.is_compiling()  # host syncs: eager only
        dtype = self.norm.weight.dtype
        pieces, masks, spans, batch, start = [], [], {}, None, 0
        for part in self.config.memory:
            value = memory.get(part.name)
            if value is None:
                continue
            tokens, camera, position, time, mask = self._flatten(part, value, check)
            if batch is None:
                batch, first = tokens.shape[0], part.name
            elif tokens.shape[0] != batch:
                raise ValueError(f"memory part {part.name!r} has batch {tokens.shape[0]}, part {first!r} has {batch}")
            x = self.parts[part.name](tokens.to(dtype), camera, position, time)
            if drop_parts and part.drop_prob > 0:
                keep = torch.rand(batch, device=x.device) >= part.drop_prob
                mask = keep[:, None].expand(batch, x.shape[1]) if mask is None else mask & keep[:, None]
            pieces.append(x)
            masks.append(mask)
            spans[part.name] = (start, start + x.shape[1])
            start += x.shape[1]
        tokens = self.norm(torch.cat(pieces, dim=1))
        mask = None
        if any(m is not None for m in masks):
            mask = torch.cat(
                [
                    torch.ones(p.shape[:2], dtype=torch.bool, device=p.device) if m is None else m
                    for p, m in zip(pieces, masks, strict=True)
                ],
                dim=1,
            )
            if check and not mask.any(dim=1).all():
                raise ValueError("the memory mask hides every token of some sample; it needs at least one real token")
        return MemoryTokens(tokens, mask, spans)
