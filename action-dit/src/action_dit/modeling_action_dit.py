"""The Action DiT (after facebookresearch/DiT's models.py): a transformer over the H action tokens of a chunk, modulated
by the flow time with adaLN-Zero and conditioned on a memory by cross-attention.

    c = t_embedder(s) [+ cond_embedder(cond)]
    per block:  x = x + gate_sa  * SelfAttn (modulate(LN(x), shift_sa,  scale_sa))     RoPE over the H positions
                x = x + gate_ca  * CrossAttn(modulate(LN(x), shift_ca,  scale_ca), K, V of the memory)
                x = x + gate_mlp * MLP      (modulate(LN(x), shift_mlp, scale_mlp))
    final:      v = Linear(modulate(LN(x), shift, scale))

Every adaLN Linear and the output Linear start at zero, so at initialisation every block is the identity and v = 0.
Nothing on the memory side depends on s or on the noisy actions: ``precompute(memory)`` computes each block's keys and
values once and every flow step reuses them (the ``MemoryCache``). Likewise the modulation depends on s (and ``cond``)
alone, so ``sample`` computes it for all of its Euler steps in one batched call (``time_conditioning``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from deltawam_common.hub import PretrainedMixin
from torch import Tensor, nn

from . import flow_matching as fm
from .configuration_action_dit import ActionDiTConfig
from .memory import Memory, MemoryEncoder


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


def rope_tables(length: int, head_dim: int, theta: float) -> tuple[Tensor, Tensor]:
    """cos, sin of shape (length, head_dim // 2) for 1-D rotary positions 0 .. length-1."""
    inv_freq = 1.0 / theta ** (torch.arange(0, head_dim, 2, dtype=torch.float32) / head_dim)
    angles = torch.arange(length, dtype=torch.float32)[:, None] * inv_freq[None, :]
    return torch.cos(angles), torch.sin(angles)


def apply_rope(x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotates (x1, x2) halves of the head dimension; x is (B, heads, L, head_dim)."""
    x1, x2 = x.float().chunk(2, dim=-1)
    out = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)
    return out.to(x.dtype)


class TimestepEmbedder(nn.Module):
    """DiT's timestep embedding: sinusoid of s * time_scale (max period 10000) -> Linear -> SiLU -> Linear."""

    def __init__(self, width: int, freq_dim: int, time_scale: float):
        super().__init__()
        self.freq_dim = freq_dim
        self.time_scale = time_scale
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    @staticmethod
    def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
        args = t.float()[:, None] * freqs[None]
        return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)

    def forward(self, s: Tensor) -> Tensor:
        feats = self.timestep_embedding(s * self.time_scale, self.freq_dim)
        return self.mlp(feats.to(self.mlp[0].weight.dtype))


class SelfAttention(nn.Module):
    def __init__(self, width: int, num_heads: int, qk_norm: bool, eps: float):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        head_dim = width // num_heads
        self.q_norm = nn.RMSNorm(head_dim, eps=eps) if qk_norm else nn.Identity()
        self.k_norm = nn.RMSNorm(head_dim, eps=eps) if qk_norm else nn.Identity()

    def forward(self, x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        b, n, w = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.num_heads, w // self.num_heads).permute(2, 0, 3, 1, 4)
        q, k = apply_rope(self.q_norm(q), cos, sin), apply_rope(self.k_norm(k), cos, sin)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, w))


class CrossAttention(nn.Module):
    """Queries from the action tokens; keys and values from the memory, computable ahead by ``memory_kv``."""

    def __init__(self, width: int, num_heads: int, qk_norm: bool, eps: float):
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.proj = nn.Linear(width, width)
        head_dim = width // num_heads
        self.q_norm = nn.RMSNorm(head_dim, eps=eps) if qk_norm else nn.Identity()
        self.k_norm = nn.RMSNorm(head_dim, eps=eps) if qk_norm else nn.Identity()

    def memory_kv(self, memory: Tensor) -> tuple[Tensor, Tensor]:
        """memory (B, M, width) -> k, v of shape (B, heads, M, head_dim)."""
        b, m, w = memory.shape
        k, v = self.kv(memory).view(b, m, 2, self.num_heads, w // self.num_heads).permute(2, 0, 3, 1, 4)
        return self.k_norm(k), v

    def forward(self, x: Tensor, k: Tensor, v: Tensor, mask: Tensor | None) -> Tensor:
        b, n, w = x.shape
        q = self.q_norm(self.q(x).view(b, n, self.num_heads, w // self.num_heads).transpose(1, 2))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(b, n, w))


class Mlp(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.act = nn.GELU(approximate="tanh")
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class ActionDiTBlock(nn.Module):
    """One block: self-attention, cross-attention and MLP, each with adaLN-Zero shift, scale and gate."""

    def __init__(self, config: ActionDiTConfig):
        super().__init__()
        w, eps = config.width, config.norm_eps
        self.norm1 = nn.LayerNorm(w, elementwise_affine=False, eps=eps)
        self.attn = SelfAttention(w, config.num_heads, config.qk_norm, eps)
        self.norm2 = nn.LayerNorm(w, elementwise_affine=False, eps=eps)
        self.cross_attn = CrossAttention(w, config.num_heads, config.qk_norm, eps)
        self.norm3 = nn.LayerNorm(w, elementwise_affine=False, eps=eps)
        self.mlp = Mlp(w, int(w * config.mlp_ratio))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(w, 9 * w))

    def modulation(self, c: Tensor) -> Tensor:
        """(B, width) conditioning -> (B, 9 * width): it depends on the flow time alone, never on x."""
        return self.adaLN_modulation(c)

    def forward(self, x: Tensor, mod: Tensor, kv: tuple[Tensor, Tensor], mask: Tensor | None, rope) -> Tensor:
        (
            shift_sa, scale_sa, gate_sa,
            shift_ca, scale_ca, gate_ca,
            shift_mlp, scale_mlp, gate_mlp,
        ) = mod.chunk(9, dim=1)  # fmt: skip
        x = x + gate_sa.unsqueeze(1) * self.attn(modulate(self.norm1(x), shift_sa, scale_sa), *rope)
        x = x + gate_ca.unsqueeze(1) * self.cross_attn(modulate(self.norm2(x), shift_ca, scale_ca), *kv, mask)
        x = x + gate_mlp.unsqueeze(1) * self.mlp(modulate(self.norm3(x), shift_mlp, scale_mlp))
        return x


class FinalLayer(nn.Module):
    def __init__(self, width: int, out_dim: int, eps: float):
        super().__init__()
        self.norm_final = nn.LayerNorm(width, elementwise_affine=False, eps=eps)
        self.linear = nn.Linear(width, out_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))

    def modulation(self, c: Tensor) -> Tensor:
        return self.adaLN_modulation(c)

    def forward(self, x: Tensor, mod: Tensor) -> Tensor:
        shift, scale = mod.chunk(2, dim=1)
        return self.linear(modulate(self.norm_final(x), shift, scale))


@dataclass
class MemoryCache:
    """Per-block keys and values of one memory, computed once by ``ActionDiT.precompute``. ``mask`` is (B, 1, 1, M)
    bool (True = attend) or None; ``spans`` gives each part's token range."""

    kv: list[tuple[Tensor, Tensor]]
    mask: Tensor | None
    spans: dict[str, tuple[int, int]]

    @property
    def batch_size(self) -> int:
        return self.kv[0][0].shape[0]

    @property
    def num_tokens(self) -> int:
        return self.kv[0][0].shape[2]

    def repeat_interleave(self, repeats: int) -> MemoryCache:
        """The cache of each memory repeated ``repeats`` times along the batch (several samples per memory)."""
        rep = lambda t: t.repeat_interleave(repeats, dim=0)  # noqa: E731
        return MemoryCache(
            [(rep(k), rep(v)) for k, v in self.kv], None if self.mask is None else rep(self.mask), dict(self.spans)
        )


class ActionDiT(nn.Module, PretrainedMixin):
    """The flow-matching Action DiT. ``forward`` predicts the velocity v = eps - a at flow time s; ``loss`` is the
    flow-matching loss; ``sample`` integrates with Euler from s = 1 to 0."""

    config_class = ActionDiTConfig

    def __init__(self, config: ActionDiTConfig, *, initialize: bool = True):
        """``initialize=False`` skips the weight initialisation (weights about to be loaded, or parameter counting)."""
        super().__init__()
        self.config = config
        w = config.width
        self.memory_encoder = MemoryEncoder(config)
        self.action_in = nn.Linear(config.action_dim, w)
        self.t_embedder = TimestepEmbedder(w, config.freq_dim, config.time_scale)
        self.cond_embedder = (
            nn.Sequential(nn.Linear(config.cond_dim, w), nn.SiLU(), nn.Linear(w, w)) if config.cond_dim > 0 else None
        )
        self.blocks = nn.ModuleList(ActionDiTBlock(config) for _ in range(config.depth))
        self.final_layer = FinalLayer(w, config.action_dim, config.norm_eps)
        cos, sin = rope_tables(config.horizon, config.head_dim, config.rope_theta)
        self.register_buffer("rope_cos", cos, persistent=False)
        self.register_buffer("rope_sin", sin, persistent=False)
        if initialize:
            self.initialize_weights()

    @classmethod
    def for_loading(cls, config: ActionDiTConfig) -> ActionDiT:
        return cls(config, initialize=False)

    @classmethod
    def _from_pretrained(cls, *, model_id: str, device: torch.device | str | None = None,
                         dtype: torch.dtype | None = None, **hub) -> ActionDiT:  # fmt: skip
        """In eval mode, on `device` and in `dtype` (the RoPE tables stay float32)."""
        return super()._from_pretrained(model_id=model_id, **hub).to(device=device, dtype=dtype)

    def initialize_weights(self) -> None:
        """DiT's initialisation: Xavier-uniform Linears with zero bias, N(0, 0.02) for the timestep MLP and the memory
        embeddings, and zero for every adaLN Linear, the conditioning MLP's output and the output layer."""

        def _basic_init(module: nn.Module) -> None:
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

        self.apply(_basic_init)
        for part in self.memory_encoder.parts.values():
            nn.init.normal_(part.type_embed, std=0.02)
            for emb in (part.camera_embed, part.position_embed):
                if emb is not None:
                    nn.init.normal_(emb.weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        if self.cond_embedder is not None:
            nn.init.zeros_(self.cond_embedder[2].weight)
            nn.init.zeros_(self.cond_embedder[2].bias)
        for block in self.blocks:
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.linear.weight)
        nn.init.zeros_(self.final_layer.linear.bias)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        # the rotary tables stay float32 whatever dtype the weights are cast to
        self.rope_cos, self.rope_sin = self.rope_cos.float(), self.rope_sin.float()
        return self

    @property
    def device(self) -> torch.device:
        return self.action_in.weight.device

    @property
    def dtype(self) -> torch.dtype:
        return self.action_in.weight.dtype

    # -- the memory side, once per query ------------------------------------------------------------------------------
    def precompute(self, memory: Memory, *, drop_parts: bool = False) -> MemoryCache:
        """Encodes the memory and computes every block's cross-attention keys and values, to be reused by every flow
        step of a query. ``drop_parts`` applies the parts' training-time ``drop_prob``."""
        enc = self.memory_encoder(memory, drop_parts=drop_parts)
        kv = [block.cross_attn.memory_kv(enc.tokens) for block in self.blocks]
        mask = None if enc.mask is None else enc.mask[:, None, None, :]
        return MemoryCache(kv, mask, enc.spans)

    # -- the action side, once per flow step --------------------------------------------------------------------------
    def _check_actions(self, x: Tensor, what: str) -> None:
        h, a = self.config.horizon, self.config.action_dim
        if x.ndim != 3 or x.shape[1:] != (h, a):
            raise ValueError(f"{what} must be (B, {h}, {a}), got shape {tuple(x.shape)}")

    def _conditioning(self, s: Tensor, batch: int, cond: Tensor | None) -> Tensor:
        s = torch.as_tensor(s, device=self.device, dtype=torch.float32)
        if s.ndim == 0:
            s = s.expand(batch)
        if s.shape != (batch,):
            raise ValueError(f"flow time s must be a scalar or of shape ({batch},), got {tuple(s.shape)}")
        c = self.t_embedder(s)
        if self.cond_embedder is not None:
            if cond is None:
                raise ValueError(f"this model needs cond of shape (B, {self.config.cond_dim})")
            if cond.shape != (batch, self.config.cond_dim):
                raise ValueError(f"cond must be ({batch}, {self.config.cond_dim}), got {tuple(cond.shape)}")
            c = c + self.cond_embedder(cond.to(c.dtype))
        elif cond is not None:
            raise ValueError("this model has no global conditioning (cond_dim = 0) but cond was given")
        return c

    def time_conditioning(self, s: Tensor | float, batch: int, cond: Tensor | None = None) -> list[Tensor]:
        """Every block's adaLN modulation, then the final layer's, for flow times s (scalar or (batch,)): what
        ``forward`` takes as ``modulation``. It depends on s and ``cond`` alone, so several steps' worth can be
        computed in one call."""
        c = self._conditioning(s, batch, cond)
        return [block.modulation(c) for block in self.blocks] + [self.final_layer.modulation(c)]

    def forward(
        self,
        noisy_actions: Tensor,
        s: Tensor | float | None,
        memory: Memory | None = None,
        *,
        cache: MemoryCache | None = None,
        cond: Tensor | None = None,
        modulation: list[Tensor] | None = None,
    ) -> Tensor:
        """Velocity v(a_s, s) of shape (B, H, A). Give either the ``memory`` (encoded here, every call) or its
        ``cache`` from ``precompute``; and either the flow time ``s`` (with ``cond`` if the model has one) or its
        ``modulation`` from ``time_conditioning``."""
        if (memory is None) == (cache is None):
            raise ValueError("give exactly one of memory or cache")
        if (s is None) == (modulation is None):
            raise ValueError("give exactly one of s or modulation")
        if cache is None:
            cache = self.precompute(memory)
        self._check_actions(noisy_actions, "noisy actions")
        b = noisy_actions.shape[0]
        if cache.batch_size != b:
            raise ValueError(f"the memory has batch {cache.batch_size}, the actions {b}")
        mods = self.time_conditioning(s, b, cond) if modulation is None else modulation
        x = self.action_in(noisy_actions.to(self.dtype))
        rope = (self.rope_cos, self.rope_sin)
        for block, kv, mod in zip(self.blocks, cache.kv, mods[:-1], strict=True):
            x = block(x, mod, kv, cache.mask, rope)
        return self.final_layer(x, mods[-1])

    # -- training -----------------------------------------------------------------------------------------------------
    def loss(
        self,
        actions: Tensor,
        memory: Memory,
        *,
        cond: Tensor | None = None,
        action_mask: Tensor | None = None,
        generator: torch.Generator | None = None,
        reduction: str = "mean",
    ) -> Tensor:
        """Flow-matching loss w(s) * mean ||v(a_s, s) - (eps - a)||^2 with s from ``config.flow``.

        ``action_mask`` (B, H) bool marks the real steps of each chunk (False = padding past an episode's end). In
        training mode the memory parts' ``drop_prob`` applies. ``reduction``: "mean" or "none" (per sample, (B,))."""
        self._check_actions(actions, "actions")
        if self.config.check_values and not torch.isfinite(actions).all():
            raise ValueError("actions contain NaN or Inf")
        b = actions.shape[0]
        actions = actions.float()
        s = fm.sample_time(b, self.config.flow, generator=generator, device=actions.device)
        gen_device = generator.device if generator is not None else actions.device
        noise = torch.randn(actions.shape, generator=generator, device=gen_device).to(actions.device)
        a_s = fm.interpolate(actions, noise, s)
        cache = self.precompute(memory, drop_parts=self.training)
        v = self(a_s, s, cache=cache, cond=cond).float()
        err = (v - fm.velocity_target(actions, noise)).pow(2).mean(dim=-1)  # (B, H)
        if action_mask is None:
            per_sample = err.mean(dim=1)
        else:
            if action_mask.shape != err.shape:
                raise ValueError(f"action_mask must be ({b}, {self.config.horizon}), got {tuple(action_mask.shape)}")
            m = action_mask.to(err.dtype)
            per_sample = (err * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)
        per_sample = per_sample * fm.loss_weight(s, self.config.flow)
        if reduction == "none":
            return per_sample
        if reduction != "mean":
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        return per_sample.mean()

    # -- inference ----------------------------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        memory: Memory | None = None,
        *,
        cache: MemoryCache | None = None,
        steps: int | None = None,
        shift: float | None = None,
        num_samples: int = 1,
        generator: torch.Generator | int | None = None,
        noise: Tensor | None = None,
        cond: Tensor | None = None,
        use_cache: bool = True,
    ) -> Tensor:
        """An action chunk (B, H, A) in float32, or (B, num_samples, H, A) when ``num_samples > 1``: Euler from s = 1
        to 0 in ``steps`` (default ``config.flow.num_steps``) on a grid shifted by ``shift`` (default
        ``config.flow.sample_shift``).

        Whatever does not depend on the noisy actions is computed once per call: the memory's keys and values
        (``precompute``) and the modulation of every step (``time_conditioning``, one batched call).
        ``use_cache=False`` recomputes both at every step instead, as a plain sampler would (for comparison).

        ``generator`` (or an int seed) draws the starting noise on the CPU, so a seed gives the same noise on every
        device; or pass ``noise`` (B * num_samples, H, A) directly."""
        if (memory is None) == (cache is None):
            raise ValueError("give exactly one of memory or cache")
        if cache is None and use_cache:
            cache = self.precompute(memory)
        batch = cache.batch_size if cache is not None else self._memory_batch(memory)
        if num_samples > 1:
            if cache is not None:
                cache = cache.repeat_interleave(num_samples)
            else:
                memory = _repeat_memory(memory, num_samples)
            if cond is not None:
                cond = cond.repeat_interleave(num_samples, dim=0)
        n = batch * num_samples
        shape = (n, self.config.horizon, self.config.action_dim)
        if noise is None:
            if isinstance(generator, int):
                generator = torch.Generator().manual_seed(generator)
            gen_device = generator.device if generator is not None else "cpu"
            noise = torch.randn(shape, generator=generator, device=gen_device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"noise must be {shape}, got {tuple(noise.shape)}")
        noise = noise.to(self.device, torch.float32)
        grid = fm.sampling_grid(
            steps or self.config.flow.num_steps,
            self.config.flow.sample_shift if shift is None else shift,
            device=self.device,
        )
        if cache is not None:
            velocity = self.cached_velocity(cache, grid, cond)
        else:
            velocity = lambda a, s, k: self(a, s, memory, cond=cond)  # noqa: E731
        out = fm.euler_sample(velocity, noise, grid)
        return out.view(batch, num_samples, *shape[1:]) if num_samples > 1 else out

    def cached_velocity(self, cache: MemoryCache, grid: Tensor, cond: Tensor | None = None, forward=None):
        """The velocity ``(a, s, k) -> v`` of Euler step k on ``grid``, with the memory's ``cache`` and the modulation
        of all steps computed here, in one batched call. ``forward`` runs the network (default: this model; e.g. a
        ``torch.compile``-d one)."""
        forward = self if forward is None else forward
        n, steps = cache.batch_size, grid.numel() - 1
        s_all = grid[:-1].repeat_interleave(n)  # step-major: row k * n + i is step k of sample i
        cond_all = None if cond is None else cond.repeat(steps, 1)
        mods = [m.view(steps, n, -1) for m in self.time_conditioning(s_all, steps * n, cond_all)]
        return lambda a, s, k: forward(a, None, cache=cache, modulation=[m[k] for m in mods])

    def _memory_batch(self, memory: Memory) -> int:
        for value in memory.values():
            if value is not None:
                return (value.tokens if hasattr(value, "tokens") else value).shape[0]
        raise ValueError("the memory is empty")

    # -- bookkeeping --------------------------------------------------------------------------------------------------
    def num_parameters_by_part(self) -> OrderedDict[str, int]:
        """Parameter counts per part of the model: each memory part's projection + embeddings, then the action side.
        ``blocks.cross_attn_kv`` is the memory-side share of the blocks (what ``precompute`` runs)."""
        counts: OrderedDict[str, int] = OrderedDict()
        for name in self.memory_encoder.parts:
            counts[f"memory.{name}"] = 0
        for key in (
            "memory.norm", "action_in", "t_embedder", "cond_embedder", "blocks.self_attn", "blocks.cross_attn_q_out",
            "blocks.cross_attn_kv", "blocks.mlp", "blocks.adaLN", "final_layer",
        ):  # fmt: skip
            counts[key] = 0
        for pname, p in self.named_parameters():
            parts = pname.split(".")
            if parts[0] == "memory_encoder":
                key = f"memory.{parts[2]}" if parts[1] == "parts" else "memory.norm"
            elif parts[0] == "blocks":
                sub = parts[2]
                if sub == "cross_attn":
                    key = "blocks.cross_attn_kv" if parts[3] in ("kv", "k_norm") else "blocks.cross_attn_q_out"
                else:
                    key = {"attn": "blocks.self_attn", "mlp": "blocks.mlp", "adaLN_modulation": "blocks.adaLN"}[sub]
            else:
                key = parts[0]
            counts[key] += p.numel()
        if self.cond_embedder is None:
            del counts["cond_embedder"]
        counts["total"] = sum(p.numel() for p in self.parameters())
        return counts


def _repeat_memory(memory: Memory, repeats: int) -> dict:
    from .memory import MemoryPart

    out = {}
    for name, value in memory.items():
        if value is None:
            continue
        if isinstance(value, MemoryPart):

            def rep(t, lead_ndim=value.tokens.ndim - 1, batch=value.tokens.shape[0]):
                if t is None:
                    return None
                t = torch.as_tensor(t)
                if t.ndim == lead_ndim and t.shape[0] == batch:  # one row per memory: repeat it with its memory
                    return t.repeat_interleave(repeats, dim=0)
                return t  # broadcasts over the batch as it is

            out[name] = MemoryPart(
                value.tokens.repeat_interleave(repeats, dim=0),
                rep(value.camera),
                rep(value.position),
                rep(value.time),
                rep(value.mask),
            )
        else:
            out[name] = value.repeat_interleave(repeats, dim=0)
    return out
