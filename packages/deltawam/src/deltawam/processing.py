"""What the policy does to its inputs and outputs: frames to its square resolution, the state standardised and the
actions min-max scaled to [-1, 1] by the dataset's statistics (DESIGN.md section 2), buffers saved with the weights."""

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn


def fit_resolution(frames: torch.Tensor, resolution: int) -> torch.Tensor:
    """uint8 (..., 3, H, W) square frames at `resolution` (bilinear, antialiased, when they are another size; the
    official LIBERO recipe upsamples 256 -> 512 the same way). Non-square frames are refused: crop them first."""
    h, w = frames.shape[-2:]
    if (h, w) == (resolution, resolution):
        return frames
    if h != w:
        raise ValueError(f"frames are {h}x{w}: crop them square (the policy runs at {resolution}x{resolution})")
    lead = frames.shape[:-3]
    x = frames.reshape(-1, 3, h, w).float()
    x = nn.functional.interpolate(x, size=(resolution, resolution), mode="bilinear", antialias=True)
    return x.round().clamp(0, 255).to(torch.uint8).reshape(*lead, 3, resolution, resolution)


class Normalizer(nn.Module):
    """State: (x - mean) / std. Actions: min-max to [-1, 1]. Identity until `set_stats`."""

    def __init__(self, state_dim: int, action_dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_min", -torch.ones(action_dim))
        self.register_buffer("action_max", torch.ones(action_dim))

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """From LeRobot's `meta.stats` layout: {"observation.state": {"mean", "std"}, "action": {"min", "max"}}."""

        def get(key: str, stat: str, like: torch.Tensor) -> torch.Tensor:
            if key not in stats or stat not in stats[key]:
                raise KeyError(f"normalisation statistics lack {key}.{stat} (have {sorted(stats)})")
            value = torch.as_tensor(np.asarray(stats[key][stat], dtype=np.float32)).reshape(-1)
            if value.shape != like.shape:
                raise ValueError(f"{key}.{stat} has {value.numel()} values, the model expects {like.numel()}")
            if not torch.isfinite(value).all():
                raise ValueError(f"{key}.{stat} contains NaN or Inf")
            return value.to(like.device)

        self.state_mean.copy_(get("observation.state", "mean", self.state_mean))
        self.state_std.copy_(get("observation.state", "std", self.state_std))
        self.action_min.copy_(get("action", "min", self.action_min))
        self.action_max.copy_(get("action", "max", self.action_max))

    def stats(self) -> dict[str, dict[str, list[float]]]:
        return {
            "observation.state": {"mean": self.state_mean.tolist(), "std": self.state_std.tolist()},
            "action": {"min": self.action_min.tolist(), "max": self.action_max.tolist()},
        }

    def action_range(self) -> torch.Tensor:
        return (self.action_max - self.action_min).clamp_min(self.eps)  # a constant dimension maps to -1

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        return (state - self.state_mean) / self.state_std.clamp_min(self.eps)

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.action_min) / self.action_range() * 2 - 1

    def unnormalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions + 1) / 2 * self.action_range() + self.action_min
