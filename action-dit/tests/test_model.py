import dataclasses

import pytest
import torch
from action_dit import ActionDiT, MemoryPart, paper, tiny
from action_dit.modeling_action_dit import ActionDiTBlock
from adit_helpers import make_memory, randomize_


def test_zero_init_blocks_are_identity_and_velocity_is_zero(cfg):
    torch.manual_seed(0)
    model = ActionDiT(cfg).eval()
    mem = make_memory(cfg)
    cache = model.precompute(mem)
    x = torch.randn(2, cfg.horizon, cfg.width)
    c = torch.randn(2, cfg.width)
    for block, kv in zip(model.blocks, cache.kv, strict=True):
        assert isinstance(block, ActionDiTBlock)
        out = block(x, block.modulation(c), kv, cache.mask, (model.rope_cos, model.rope_sin))
        torch.testing.assert_close(out, x, rtol=0, atol=0)
    v = model(torch.randn(2, cfg.horizon, cfg.action_dim), torch.rand(2), mem)
    assert torch.count_nonzero(v) == 0
    # and yet every zero-initialised layer receives a gradient (the output layer first)
    loss = model.loss(torch.randn(2, cfg.horizon, cfg.action_dim), mem)
    loss.backward()
    assert model.final_layer.linear.weight.grad.abs().sum() > 0


def test_cached_equals_uncached(model, cfg):
    mem = make_memory(cfg, batch=3)
    cache = model.precompute(mem)
    g = torch.Generator().manual_seed(1)
    for _ in range(4):  # one cache, reused at several flow times and states
        a = torch.randn(3, cfg.horizon, cfg.action_dim, generator=g)
        s = torch.rand(3, generator=g)
        v_cached = model(a, s, cache=cache)
        v_fresh = model(a, s, mem)
        assert v_fresh.abs().max() > 1e-3  # the check is not vacuous
        torch.testing.assert_close(v_cached, v_fresh, rtol=0, atol=1e-5)
    with_cache = model.sample(mem, steps=10, generator=7)
    without = model.sample(mem, steps=10, generator=7, use_cache=False)
    assert (
        with_cache - torch.randn(3, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(7))
    ).abs().max() > 1e-2
    torch.testing.assert_close(with_cache, without, rtol=0, atol=1e-5)
    torch.testing.assert_close(model.sample(cache=cache, generator=7), with_cache, rtol=0, atol=0)


def test_velocity_depends_on_memory_time_and_actions(model, cfg):
    a = torch.randn(2, cfg.horizon, cfg.action_dim)
    mem = make_memory(cfg, seed=0)
    v = model(a, 0.5, mem)
    assert (v - model(a, 0.5, make_memory(cfg, seed=1))).abs().max() > 1e-3
    assert (v - model(a, 0.9, mem)).abs().max() > 1e-3
    assert (v - model(a + 0.5, 0.5, mem)).abs().max() > 1e-3


def test_parts_can_be_left_out_and_change_the_output(model, cfg):
    a = torch.randn(2, cfg.horizon, cfg.action_dim)
    full = make_memory(cfg, parts=("patches", "summary", "state", "actions", "text"))
    anchor_only = make_memory(cfg, parts=("patches",))
    cache = model.precompute(full)
    assert list(cache.spans) == ["patches", "summary", "state", "actions", "text"]
    assert cache.spans["patches"] == (0, 32) and cache.spans["text"] == (32 + 12 + 1 + 8, 32 + 12 + 1 + 8 + 5)
    assert model.precompute(anchor_only).num_tokens == 32
    assert (model(a, 0.3, full) - model(a, 0.3, anchor_only)).abs().max() > 1e-3
    assert model(a, 0.3, {**anchor_only, "summary": None}).shape == a.shape  # None counts as left out


def test_camera_time_and_positions_matter(model, cfg):
    a = torch.randn(2, cfg.horizon, cfg.action_dim)
    mem = make_memory(cfg)
    v = model(a, 0.5, mem)
    flat = mem["patches"].reshape(2, 32, -1)
    cams = torch.arange(2).repeat_interleave(16)
    pos = torch.arange(16).repeat(2)
    same = {**mem, "patches": MemoryPart(flat, camera=cams, position=pos)}
    torch.testing.assert_close(model(a, 0.5, same), v, rtol=0, atol=1e-6)  # (B, V, n, d) == explicit indices
    other_cams = {**mem, "patches": MemoryPart(flat, camera=1 - cams, position=pos)}
    assert (model(a, 0.5, other_cams) - v).abs().max() > 1e-4
    other_time = {**mem, "summary": MemoryPart(mem["summary"].tokens, time=torch.arange(1, 7) * 0.2)}
    assert (model(a, 0.5, other_time) - v).abs().max() > 1e-4


def test_masked_tokens_are_ignored(model, cfg):
    a = torch.randn(2, cfg.horizon, cfg.action_dim)
    mem = make_memory(cfg)
    text = torch.randn(2, 4, cfg.part("text").dim)
    padded = torch.cat([text, 1e3 * torch.randn(2, 3, text.shape[-1])], dim=1)
    mask = torch.tensor([True] * 4 + [False] * 3)
    v_pad = model(a, 0.4, {**mem, "text": MemoryPart(padded, mask=mask)})
    v_ref = model(a, 0.4, {**mem, "text": text})
    torch.testing.assert_close(v_pad, v_ref, rtol=0, atol=1e-5)


def test_part_dropout_hides_whole_parts(cfg):
    cfg.part("actions").drop_prob = 0.5
    torch.manual_seed(0)
    model = randomize_(ActionDiT(cfg))
    mem = make_memory(cfg, batch=64)
    enc = model.memory_encoder(mem, drop_parts=True)
    lo, hi = enc.spans["actions"]
    kept = enc.mask[:, lo:hi]
    assert ((kept.all(dim=1)) | (~kept.any(dim=1))).all()  # all or nothing per sample
    assert 10 < kept.all(dim=1).sum() < 54
    assert enc.mask[:, :lo].all()  # the other parts are never dropped
    # a sample whose history was dropped sees exactly the memory without the history
    i = int((~kept.all(dim=1)).nonzero()[0])
    cache = model.precompute({k: (v if not hasattr(v, "tokens") else v) for k, v in mem.items()}, drop_parts=False)
    assert cache.mask is None  # no dropout at inference
    a = torch.randn(1, cfg.horizon, cfg.action_dim)
    from action_dit.modeling_action_dit import MemoryCache

    dropped = MemoryCache(
        [blk.cross_attn.memory_kv(enc.tokens[i : i + 1]) for blk in model.blocks],
        enc.mask[i : i + 1, None, None],
        enc.spans,
    )
    sub = {
        k: (v[i : i + 1] if torch.is_tensor(v) else MemoryPart(v.tokens[i : i + 1], time=v.time))
        for k, v in mem.items()
    }
    del sub["actions"]
    torch.testing.assert_close(model(a, 0.5, cache=dropped), model(a, 0.5, sub), rtol=0, atol=1e-5)


def test_seeded_sampling_and_num_samples(model, cfg):
    mem = make_memory(cfg)
    x1, x2 = model.sample(mem, generator=3), model.sample(mem, generator=3)
    torch.testing.assert_close(x1, x2, rtol=0, atol=0)
    assert (x1 - model.sample(mem, generator=4)).abs().max() > 1e-2
    many = model.sample(mem, num_samples=3, generator=5)
    assert many.shape == (2, 3, cfg.horizon, cfg.action_dim)
    noise = torch.randn(6, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(5))
    rep = {
        k: (
            v.repeat_interleave(3, 0)
            if torch.is_tensor(v)
            else MemoryPart(v.tokens.repeat_interleave(3, 0), time=v.time)
        )
        for k, v in mem.items()
    }
    torch.testing.assert_close(many.reshape(6, cfg.horizon, -1), model.sample(rep, noise=noise), rtol=0, atol=1e-5)
    torch.testing.assert_close(model.sample(mem, num_samples=3, generator=5, use_cache=False), many, rtol=0, atol=1e-5)
    # per-sample and broadcast indices survive the repetition on the uncached path too
    timed = {**mem, "actions": MemoryPart(mem["actions"].tokens, time=torch.randn(2, 8))}
    timed["summary"] = MemoryPart(mem["summary"].tokens, time=torch.arange(1, 7)[None, None] * 0.1)
    torch.testing.assert_close(
        model.sample(timed, num_samples=3, generator=5, use_cache=False),
        model.sample(timed, num_samples=3, generator=5),
        rtol=0,
        atol=1e-5,
    )


def test_bf16_weights_follow_fp32(model, cfg):
    mem = make_memory(cfg)
    ref = model.sample(mem, generator=0)
    half = ActionDiT(cfg)
    half.load_state_dict(model.state_dict())
    half = half.to(torch.bfloat16).eval()
    assert half.rope_cos.dtype == torch.float32
    out = half.sample(mem, generator=0)
    assert out.dtype == torch.float32
    assert (out - ref).abs().max() < 0.15 * ref.abs().max()


def test_global_conditioning(cfg):
    cfg = dataclasses.replace(cfg, cond_dim=12)
    torch.manual_seed(0)
    model = ActionDiT(cfg)
    a, mem = torch.randn(2, cfg.horizon, cfg.action_dim), make_memory(cfg)
    randomize_(model)
    torch.nn.init.zeros_(model.cond_embedder[2].weight)
    torch.nn.init.zeros_(model.cond_embedder[2].bias)
    v0 = model(a, 0.5, mem, cond=torch.zeros(2, 12))
    torch.testing.assert_close(model(a, 0.5, mem, cond=torch.randn(2, 12)), v0)  # zero-init: no effect at first
    torch.nn.init.normal_(model.cond_embedder[2].weight, std=0.1)
    assert (model(a, 0.5, mem, cond=torch.randn(2, 12)) - v0).abs().max() > 1e-4
    with pytest.raises(ValueError, match="needs cond"):
        model(a, 0.5, mem)
    with pytest.raises(ValueError, match=r"cond must be \(2, 12\)"):
        model(a, 0.5, mem, cond=torch.randn(2, 5))


# -- errors that name the part ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.update(state=torch.randn(2, 1, 8)), r"memory part 'state' has width 8, expected 9"),
        (lambda m: m.pop("patches"), r"required memory part\(s\) \['patches'\] missing"),
        (lambda m: m.update(depth=torch.randn(2, 3, 9)), r"unknown memory part\(s\) \['depth'\]"),
        (lambda m: m["patches"].__setitem__((0, 0, 3, 1), float("nan")), r"memory part 'patches' contains NaN"),
        (lambda m: m.update(state=torch.randn(3, 1, 9)), r"memory part 'state' has batch 3, part 'patches' has 2"),
        (lambda m: m.update(state=torch.randn(2, 9)), r"memory part 'state' must be \(B, n, 9\)"),
        (
            lambda m: m.update(summary=torch.randn(2, 2, 7, 32)),
            r"memory part 'summary' has 7 tokens per camera, at most 6",
        ),
        (lambda m: m.update(summary=torch.randn(2, 3, 6, 32)), r"memory part 'summary' has 3 cameras, at most 2"),
        (
            lambda m: m.update(patches=MemoryPart(torch.randn(2, 4, 32), camera=torch.tensor([0, 1, 2, 0]))),
            r"'patches': camera indices",
        ),
        (
            lambda m: m.update(actions=MemoryPart(torch.randn(2, 8, 7), time=torch.arange(5.0))),
            r"'actions': time of shape \(5,\)",
        ),
        (lambda m: m.update(state=torch.ones(2, 1, 9, dtype=torch.long)), r"'state' must be a floating-point tensor"),
    ],
)
def test_bad_memory_is_named(model, cfg, edit, message):
    mem = make_memory(cfg)
    edit(mem)
    with pytest.raises((ValueError, TypeError), match=message):
        model.precompute(mem)


def test_bad_actions(model, cfg):
    mem = make_memory(cfg)
    actions = torch.randn(2, cfg.horizon, cfg.action_dim)
    actions[1, 3, 2] = float("nan")
    with pytest.raises(ValueError, match="actions contain NaN"):
        model.loss(actions, mem)
    with pytest.raises(ValueError, match=r"actions must be \(B, 16, 7\)"):
        model.loss(torch.randn(2, 8, 7), mem)
    with pytest.raises(ValueError, match="memory has batch 2, the actions 3"):
        model(torch.randn(3, 16, 7), 0.5, mem)
    with pytest.raises(ValueError, match="exactly one of memory or cache"):
        model.sample()


def test_parameter_counts_per_part():
    model = ActionDiT(paper(), initialize=False)
    counts = model.num_parameters_by_part()
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")
    w = 768
    assert counts["blocks.self_attn"] == 12 * (4 * w * w + 4 * w + 2 * 64)
    assert counts["blocks.cross_attn_kv"] == 12 * (2 * w * w + 2 * w + 64)
    assert counts["blocks.adaLN"] == 12 * (9 * w * w + 9 * w)
    assert counts["memory.state"] == 9 * w + w + w  # projection + type embedding, no LayerNorm
    assert counts["memory.patches"] == 2 * 768 + 768 * w + w + w + 2 * w + 1024 * w
    assert 170e6 < counts["total"] < 190e6
    small = ActionDiT(tiny()).num_parameters_by_part()
    assert small["total"] < 1e6


def test_cached_velocity_runs_the_given_forward(model, cfg):
    mem = make_memory(cfg)
    cache = model.precompute(mem)
    grid = torch.linspace(1, 0, 5)
    calls = []

    class Wrapper(torch.nn.Module):  # like torch.compile's wrapper: a module that is not a container
        def __len__(self):
            raise TypeError("no len()")

        def forward(self, *args, **kwargs):
            calls.append(kwargs["modulation"][0].shape)
            return model(*args, **kwargs)

    velocity = model.cached_velocity(cache, grid, forward=Wrapper())
    a = torch.randn(2, cfg.horizon, cfg.action_dim)
    torch.testing.assert_close(velocity(a, grid[1].expand(2), 1), model(a, grid[1], mem), rtol=0, atol=1e-5)
    assert calls == [(2, 9 * cfg.width)]
