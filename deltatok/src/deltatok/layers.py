"""Transformer pieces shared by DeltaTok and DeltaWorld.

Parameter names follow the official checkpoints (`layer_scale1.lambda1`, `mlp.up_proj`, ...) so that released weights
load by name, without a key map.
"""

import math

import torch
import torch.nn.functional as F
from torch import nn


class LayerScale(nn.Module):
    """Per-channel residual scale; a small init keeps every block near the identity at the start of training."""

    def __init__(self, dim: int, init_value: float):
        super().__init__()
        self.lambda1 = nn.Parameter(torch.full((dim,), float(init_value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.lambda1


class Mlp(nn.Module):
    """GELU MLP (DINOv3's plain MLP; DeltaWorld's blocks)."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.up_proj = nn.Linear(dim, hidden)
        self.down_proj = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down_proj(F.gelu(self.up_proj(x)))


class SwiGLU(nn.Module):
    """down(silu(gate(x)) * up(x)) (DeltaTok's blocks)."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.gate_proj = nn.Linear(dim, hidden)
        self.up_proj = nn.Linear(dim, hidden)
        self.down_proj = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down_proj(F.silu(self.gate_proj(x)) * self.up_proj(x))


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat((-x2, x1), dim=-1)


def apply_rope(x_bhld: torch.Tensor, cos_ld: torch.Tensor, sin_ld: torch.Tensor) -> torch.Tensor:
    """Rotate the trailing `cos.shape[-2]` tokens of (B, heads, L, head_dim); leading tokens stay unrotated."""
    num_rotated = cos_ld.shape[-2]
    lead, rot = x_bhld.split((x_bhld.shape[-2] - num_rotated, num_rotated), dim=-2)
    rot = rot * cos_ld + rotate_half(rot) * sin_ld
    return torch.cat((lead, rot), dim=-2)


class PatchRope2D(nn.Module):
    """DINOv3's 2D RoPE over patch centres in [-1, 1] (row-major: y first, then x).

    In training mode the coordinates can be augmented as DINOv3 does (shift, jitter, rescale; one draw per call),
    which the official tokenizer keeps on while it trains.
    """

    def __init__(
        self,
        head_dim: int,
        theta: float = 100.0,
        shift: float | None = None,
        jitter: float | None = None,
        rescale: float | None = None,
    ):
        super().__init__()
        assert head_dim % 4 == 0, f"head_dim {head_dim} must be a multiple of 4 for 2D RoPE"
        self.register_buffer("inv_freq", 1.0 / theta ** torch.arange(0, 1, 4 / head_dim), persistent=False)
        self.shift, self.jitter, self.rescale = shift, jitter, rescale

    @staticmethod
    def patch_centres(grid_hw: tuple[int, int], device: torch.device) -> torch.Tensor:
        h, w = grid_hw
        ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h
        xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w
        yx = torch.stack(torch.meshgrid(ys, xs, indexing="ij"), dim=-1).flatten(0, 1)
        return 2.0 * yx - 1.0  # (N, 2)

    def augment(self, yx: torch.Tensor) -> torch.Tensor:
        if self.shift is not None:
            yx = yx + torch.empty(1, 2, device=yx.device).uniform_(-self.shift, self.shift)
        if self.jitter is not None:
            r = math.log(self.jitter)
            yx = yx * torch.empty(1, 2, device=yx.device).uniform_(-r, r).exp()
        if self.rescale is not None:
            r = math.log(self.rescale)
            yx = yx * torch.empty(1, device=yx.device).uniform_(-r, r).exp()
        return yx

    def forward(self, grid_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin of shape (N, head_dim) for an h x w patch grid, in float32."""
        yx = self.patch_centres(grid_hw, self.inv_freq.device)
        if self.training:
            yx = self.augment(yx)
        angles = (2 * math.pi * yx[:, :, None] * self.inv_freq).flatten(1, 2).tile(2)
        return angles.cos(), angles.sin()


class GatedRopeAttention(nn.Module):
    """Self-attention with RoPE on the trailing patch tokens, QK-norm after RoPE, and a per-head sigmoid output gate."""

    def __init__(self, dim: int, num_heads: int, eps: float = 1e-5):
        super().__init__()
        assert dim % num_heads == 0, f"width {dim} is not divisible by {num_heads} heads"
        self.num_heads, self.head_dim = num_heads, dim // num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim, bias=False)
        self.v_proj = nn.Linear(dim, dim)
        self.o_proj = nn.Linear(dim, dim)
        self.q_norm = nn.LayerNorm(self.head_dim, eps=eps, bias=False)
        self.k_norm = nn.LayerNorm(self.head_dim, eps=eps, bias=False)
        self.attn_gate = nn.Linear(dim, num_heads)

    def forward(self, x_bld: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        b, n, d = x_bld.shape

        def heads(t: torch.Tensor) -> torch.Tensor:
            return t.view(b, n, self.num_heads, self.head_dim).transpose(1, 2)

        cos, sin = (r.to(x_bld.dtype) for r in rope)
        v = heads(self.v_proj(x_bld))
        # Autocast runs LayerNorm (the QK-norm) in fp32: back to v's dtype, or attention silently runs in fp32.
        q = self.q_norm(apply_rope(heads(self.q_proj(x_bld)), cos, sin)).to(v.dtype)
        k = self.k_norm(apply_rope(heads(self.k_proj(x_bld)), cos, sin)).to(v.dtype)
        out_bhld = F.scaled_dot_product_attention(q, k, v)
        gate_bhl1 = torch.sigmoid(self.attn_gate(x_bld)).transpose(1, 2).unsqueeze(-1)
        return self.o_proj((out_bhld * gate_bhl1).transpose(1, 2).reshape(b, n, d))


class TokenizerBlock(nn.Module):
    """Pre-LN block: x + ls1 * attn(LN(x)), then + ls2 * SwiGLU(LN(x))."""

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, layer_scale_init: float, eps: float = 1e-5):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attention = GatedRopeAttention(dim, num_heads, eps)
        self.layer_scale1 = LayerScale(dim, layer_scale_init)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = SwiGLU(dim, mlp_hidden)
        self.layer_scale2 = LayerScale(dim, layer_scale_init)

    def forward(self, x_bld: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        x_bld = x_bld + self.layer_scale1(self.attention(self.norm1(x_bld), rope))
        return x_bld + self.layer_scale2(self.mlp(self.norm2(x_bld)))
