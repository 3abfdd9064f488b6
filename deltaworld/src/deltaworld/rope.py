"""1D temporal RoPE on timestamps in seconds (reference doc, appendix "Predictor block").

Per head, the first `rotated` dims turn with time and the rest pass through. Of the rotated dims, the first half `a`
and the second half `b` form the pairs (halves, not interleaved): [a cos - b sin, a sin + b cos], with
angle = 2 pi t inv_freq and inv_freq = 1 / 10^linspace(min_exp, max_exp, rotated / 2).
"""

import math

import torch
from deltatok.layers import rotate_half
from torch import nn


class TemporalRope(nn.Module):
    def __init__(self, rotated: int, min_exp: float = -2.0, max_exp: float = 2.0):
        super().__init__()
        self.rotated = rotated
        inv_freq = 1.0 / 10.0 ** torch.linspace(min_exp, max_exp, rotated // 2, dtype=torch.float64)
        self.register_buffer("inv_freq", inv_freq.float(), persistent=False)

    def forward(self, times_bl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin of shape (B, 1, L, rotated) for timestamps (B, L) in seconds, broadcastable over heads."""
        angles = 2 * math.pi * times_bl.float()[..., None] * self.inv_freq  # (B, L, rotated / 2)
        angles = torch.cat([angles, angles], dim=-1).unsqueeze(1)
        return angles.cos(), angles.sin()

    def rotate(self, x_bhld: torch.Tensor, cos_sin: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        cos, sin = (c.to(x_bhld.dtype) for c in cos_sin)
        rot, keep = x_bhld[..., : self.rotated], x_bhld[..., self.rotated :]
        return torch.cat([rot * cos + rotate_half(rot) * sin, keep], dim=-1)
