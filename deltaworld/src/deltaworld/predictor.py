"""The DeltaWorld predictor: cross-attention from queries to past delta tokens (reference doc §2.1 and appendix).

Block:  q <- q + ls1 * CrossAttn(LN1(q), kv);  q <- q + ls2 * MLP(LN2(q));  output = head(LN(q)).
Parameter names are those of the official checkpoints (without the leading `predictor.`), so released weights load
by name. Optional gated AdaLN (DeltaWAM §4.1) modulates both branches: the pre-norm output becomes x (1 + scale) + shift
and the branch output is multiplied by (1 + gate); all-zero modulation is exactly the unconditioned block.
"""

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from deltatok.layers import LayerScale, Mlp
from torch import nn

from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.rope import TemporalRope

NUM_MODULATIONS = 6  # (scale, shift, gate) for the attention branch, then for the MLP branch


@dataclass
class History:
    """Per-layer keys (RoPE applied) and values of the past delta tokens, computed once and extended as frames
    arrive. `frames` (Lk,) is the frame index of each key, shared across the batch; it drives the causal mask."""

    keys: list[torch.Tensor]  # per layer (B, heads, Lk, head_dim)
    values: list[torch.Tensor]
    frames: torch.Tensor

    def extend(self, other: "History") -> "History":
        return History(
            [torch.cat(p, dim=2) for p in zip(self.keys, other.keys, strict=True)],
            [torch.cat(p, dim=2) for p in zip(self.values, other.values, strict=True)],
            torch.cat([self.frames, other.frames]),
        )

    def repeat_interleave(self, k: int) -> "History":
        """Each batch row k times in a row (B -> B * k), e.g. for k sampled futures of one context."""
        return History(
            [t.repeat_interleave(k, dim=0) for t in self.keys],
            [t.repeat_interleave(k, dim=0) for t in self.values],
            self.frames,
        )


class CrossAttention(nn.Module):
    def __init__(self, hidden: int, token_dim: int, num_heads: int, rope: TemporalRope):
        super().__init__()
        self.num_heads, self.head_dim = num_heads, hidden // num_heads
        self.q_proj = nn.Linear(hidden, hidden)
        self.kv_proj = nn.Linear(token_dim, 2 * hidden)
        self.out_proj = nn.Linear(hidden, hidden)
        self.rope = rope

    def heads(self, x_bld: torch.Tensor) -> torch.Tensor:
        b, n, _ = x_bld.shape
        return x_bld.view(b, n, self.num_heads, self.head_dim).transpose(1, 2)

    def keys_values(self, kv_bld: torch.Tensor, rope_k) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = self.kv_proj(kv_bld).chunk(2, dim=-1)
        return self.rope.rotate(self.heads(k), rope_k), self.heads(v)

    def forward(self, x_bqh, rope_q, k_bhkd, v_bhkd, mask_qk) -> torch.Tensor:
        q = self.rope.rotate(self.heads(self.q_proj(x_bqh)), rope_q)
        out = F.scaled_dot_product_attention(q, k_bhkd.to(q.dtype), v_bhkd.to(q.dtype), attn_mask=mask_qk)
        b, _, n, _ = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(b, n, -1))


def modulate(x: torch.Tensor, scale: torch.Tensor | None, shift: torch.Tensor | None) -> torch.Tensor:
    return x if scale is None else x * (1 + scale) + shift


class PredictorBlock(nn.Module):
    def __init__(self, c: DeltaWorldConfig, rope: TemporalRope):
        super().__init__()
        self.norm1 = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self.attention = CrossAttention(c.hidden_size, c.token_dim, c.num_heads, rope)
        self.layer_scale1 = LayerScale(c.hidden_size, c.layer_scale_init)
        self.norm2 = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self.mlp = Mlp(c.hidden_size, c.mlp_ratio * c.hidden_size)
        self.layer_scale2 = LayerScale(c.hidden_size, c.layer_scale_init)

    def forward(self, q_bqh, rope_q, k, v, mask_qk, mod_b6h: torch.Tensor | None = None) -> torch.Tensor:
        s1, b1, g1, s2, b2, g2 = [None] * 6 if mod_b6h is None else mod_b6h.unsqueeze(2).unbind(1)  # each (B, 1, H)
        branch = self.layer_scale1(self.attention(modulate(self.norm1(q_bqh), s1, b1), rope_q, k, v, mask_qk))
        q_bqh = q_bqh + (branch if g1 is None else branch * (1 + g1))
        branch = self.layer_scale2(self.mlp(modulate(self.norm2(q_bqh), s2, b2)))
        return q_bqh + (branch if g2 is None else branch * (1 + g2))


class Predictor(nn.Module):
    """Queries (B, Lq, hidden) at times (B, Lq) attend to a History of delta tokens -> tokens (B, Lq, token_dim)."""

    def __init__(self, config: DeltaWorldConfig):
        super().__init__()
        c = config
        self.rope = TemporalRope(c.rope_rotated, c.rope_min_exp, c.rope_max_exp)
        self.blocks = nn.ModuleList(PredictorBlock(c, self.rope) for _ in range(c.num_layers))
        self.norm = nn.LayerNorm(c.hidden_size, eps=c.layer_norm_eps)
        self.head = nn.Linear(c.hidden_size, c.token_dim)

    def history(self, kv_bld: torch.Tensor, times_bl: torch.Tensor, frames_l: torch.Tensor) -> History:
        """Keys and values of every layer for key tokens (B, Lk, token_dim) at times (B, Lk) of frames (Lk,)."""
        assert kv_bld.shape[:2] == times_bl.shape and frames_l.shape == kv_bld.shape[1:2], (
            f"keys {tuple(kv_bld.shape)}, times {tuple(times_bl.shape)}, frames {tuple(frames_l.shape)}"
        )
        rope_k = self.rope(times_bl)
        pairs = [blk.attention.keys_values(kv_bld, rope_k) for blk in self.blocks]
        return History([k for k, _ in pairs], [v for _, v in pairs], frames_l)

    def forward(
        self,
        queries_bqh: torch.Tensor,
        times_bq: torch.Tensor,
        frames_q: torch.Tensor,
        history: History,
        modulation_bl6h: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """A query of frame f sees the keys of frames < f (causal over frame index, not over position)."""
        assert queries_bqh.shape[:2] == times_bq.shape and frames_q.shape == queries_bqh.shape[1:2]
        mask_qk = frames_q[:, None] > history.frames[None, :]
        if not torch.compiler.is_compiling() and not bool(mask_qk.any(dim=1).all()):  # a host sync: eager only
            raise ValueError("a query has no visible key: every query frame must come after a history frame")
        rope_q = self.rope(times_bq)
        q = queries_bqh
        for i, blk in enumerate(self.blocks):
            mod = None if modulation_bl6h is None else modulation_bl6h[:, i]
            q = blk(q, rope_q, history.keys[i], history.values[i], mask_qk, mod)
        return self.head(self.norm(q))

    def reset_parameters(self, std: float) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=std)
                nn.init.zeros_(m.bias)
