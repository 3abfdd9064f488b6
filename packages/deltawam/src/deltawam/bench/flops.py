"""FLOPs of one chunk query, counted by hand from the architectures (2 FLOPs per multiply-add; matrix products,
convolutions and attention only, the operations `torch.utils.flop_counter.FlopCounterMode` counts), as a cross-check of
the counter: a stage whose counted and analytic figures disagree has either a bug in this arithmetic or work nobody
expected (a recomputed history, a quadratic attention where a linear one was meant)."""

from action_dit import ActionDiTConfig
from deltatok.configuration_deltatok import BackboneConfig, DeltaTokConfig
from deltaworld.configuration_deltaworld import DeltaWorldConfig


def attention(queries: int, keys: int, width: int) -> int:
    """Scores q k^T and the weighted sum of values, over all heads together."""
    return 2 * 2 * queries * keys * width


def linear(tokens: int, fan_in: int, fan_out: int) -> int:
    return 2 * tokens * fan_in * fan_out


def backbone(c: BackboneConfig, views: int, resolution: int) -> int:
    """DINOv3 ViT on one new frame per view: patch embedding, then blocks over patches + CLS + registers."""
    n = (resolution // c.patch_size) ** 2
    t = n + 1 + c.num_register_tokens
    d = c.hidden_size
    embed = linear(n, 3 * c.patch_size**2, d)
    block = linear(t, d, 3 * d) + linear(t, d, d) + attention(t, t, d) + linear(t, d, c.intermediate_size) * 2
    return views * (embed + c.num_layers * block)


def tokenizer_encoder(c: DeltaTokConfig, views: int, patches: int) -> int:
    """DeltaTok g(prev, cur) per view: one latent + both maps (1 + 2N tokens) through the encoder blocks (q, k, v, o
    projections, the per-head output gate, SwiGLU with three matrices)."""
    t, d = 1 + 2 * patches, c.hidden_size
    block = linear(t, d, 4 * d) + linear(t, d, c.num_heads) + attention(t, t, d) + 3 * linear(t, d, c.mlp_hidden)
    return views * c.num_encoder_layers * block


def world_rollout(
    c: DeltaWorldConfig, views: int, context: int, future: int, samples: int = 1, text_tokens: int = 0
) -> int:
    """DeltaWorld: the context's keys/values once, then per future step the V queries through every block (cross-
    attention to every key so far, as the masked kernel computes them), the head, and the new tokens' keys/values
    (computed at every step, the last included, as `deltaworld.rollout` does). Text: the AdaLN modulation once."""
    h, td, layers = c.hidden_size, c.token_dim, c.num_layers
    total = 0
    if text_tokens and c.text_dim:
        total += linear(text_tokens, c.text_dim, h) + linear(1, h, h) + linear(1, h, layers * 6 * h)
    kv = lambda tokens: layers * linear(tokens, td, 2 * h)  # noqa: E731
    total += kv(context * views)  # before repeat_interleave: computed once for all samples
    for step in range(future):
        q, keys = samples * views, (context + step) * views
        block = linear(q, h, h) * 2 + attention(q, keys, h) + linear(q, h, c.mlp_ratio * h) * 2
        total += layers * block + linear(q, h, td) + kv(samples * views)
    return total


def dit_precompute(c: ActionDiTConfig, part_tokens: dict[str, int]) -> int:
    """Action DiT memory side, once per query: each part's projection (and time projection), then every block's
    cross-attention keys and values over all M memory tokens."""
    total, m = 0, sum(part_tokens.values())
    for name, n in part_tokens.items():
        part = c.part(name)
        total += linear(n, part.dim, c.width) + (linear(n, c.freq_dim, c.width) if part.time else 0)
    return total + c.depth * linear(m, c.width, 2 * c.width)


def dit_steps(c: ActionDiTConfig, memory_tokens: int, steps: int) -> int:
    """Action DiT action side: the adaLN modulation of all steps (one batched call), then per Euler step the H action
    tokens through self-attention, cross-attention to the cached memory and the MLP."""
    w, h = c.width, c.horizon
    ff = int(w * c.mlp_ratio)
    modulation = steps * (
        linear(1, c.freq_dim, w) + linear(1, w, w) + c.depth * linear(1, w, 9 * w) + linear(1, w, 2 * w)
    )
    if c.cond_dim:
        modulation += steps * (linear(1, c.cond_dim, w) + linear(1, w, w))
    block = (
        linear(h, w, 3 * w)
        + linear(h, w, w)
        + attention(h, h, w)
        + linear(h, w, w) * 2
        + attention(h, memory_tokens, w)
        + linear(h, w, ff) * 2
    )
    step = linear(h, c.action_dim, w) + c.depth * block + linear(h, w, c.action_dim)
    return modulation + steps * step
