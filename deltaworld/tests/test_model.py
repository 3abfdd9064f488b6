"""The predictor's structure: causality over frames, multi-view keys and queries, zero-init language, RoPE."""

import pytest
import torch
from conftest import randomise
from deltaworld.configuration_deltaworld import DeltaWorldConfig, TextEncoderConfig
from deltaworld.language import TextEncoder
from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.rope import TemporalRope

B, T, V = 2, 5, 3


def clip(config: DeltaWorldConfig, views: int = V, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(B, T, views, config.token_dim, generator=g)
    times = torch.cumsum(torch.rand(B, T, generator=g) * 0.3 + 0.04, dim=1)
    noise = torch.randn(B, T - 1, config.hidden_size, generator=g) * 0.02
    return tokens, times, noise


def test_causal_over_frames_and_all_views_see_all_past_views():
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, noise = clip(model.config)
    with torch.no_grad():
        out = model(tokens, times, noise)
        changed = tokens.clone()
        changed[:, 2, 1] += 1.0  # frame 2, view 1
        out2 = model(changed, times, noise)
    diff = (out - out2).abs().amax(dim=(0, 3))  # (T-1, V): predicted frames 1..T-1
    assert diff[:2].max() == 0  # frames 1, 2 never see frame 2
    assert (diff[2:] > 1e-4).all()  # frames 3, 4: every view sees view 1 of frame 2


def test_one_noise_per_step_shared_by_views_camera_embedding_separates_them():
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, noise = clip(model.config)
    with torch.no_grad():
        out = model(tokens, times, noise)
        assert not torch.allclose(out[:, :, 0], out[:, :, 1], atol=1e-4)  # camera embeddings tell views apart
        model.camera_queries.weight.zero_()
        model.camera_keys.weight.zero_()
        same = model(tokens, times, noise)
    # Without camera embeddings, views share queries and keys: all views predict the same token.
    torch.testing.assert_close(same[:, :, 0], same[:, :, 2])


def test_any_number_of_views_and_unknown_views_fail():
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    for views in (1, 2, 4):
        tokens, times, noise = clip(model.config, views)
        assert model(tokens, times, noise).shape == (B, T - 1, views, model.config.token_dim)
    tokens, times, noise = clip(model.config, 5)
    with pytest.raises(ValueError, match="use fewer cameras or set max_cameras"):
        model(tokens, times, noise)


def test_history_extension_equals_one_shot_history():
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, _ = clip(model.config)
    whole = model.history(tokens, times)
    parts = model.history(tokens[:, :2], times[:, :2]).extend(model.history(tokens[:, 2:], times[:, 2:], first_frame=2))
    for a, b in zip(whole.keys + whole.values, parts.keys + parts.values, strict=True):
        torch.testing.assert_close(a, b)
    assert torch.equal(whole.frames, parts.frames)


def test_timestamps_in_seconds_shift_invariant():
    """RoPE makes attention depend on time differences only: shifting all times changes nothing."""
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    tokens, times, noise = clip(model.config)
    with torch.no_grad():
        a = model(tokens, times, noise)
        b = model(tokens, times + 3.7, noise)
        c = model(tokens, times * 2, noise)
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    assert (a - c).abs().max() > 1e-3  # but a different spacing is a different clip


def test_rope_rotates_first_dims_only_and_preserves_norm():
    rope = TemporalRope(60)
    x = torch.randn(2, 3, 4, 64)
    t = torch.rand(2, 4)
    y = rope.rotate(x, rope(t))
    torch.testing.assert_close(y[..., 60:], x[..., 60:])
    torch.testing.assert_close(y[..., :60].norm(dim=-1), x[..., :60].norm(dim=-1))
    inv = rope.inv_freq
    torch.testing.assert_close(inv[[0, -1]], torch.tensor([100.0, 0.01]))


def test_language_zero_init_gives_exactly_the_unconditioned_predictor(text_encoder_dir):
    torch.manual_seed(0)
    model = DeltaWorld(DeltaWorldConfig.tiny())
    with torch.no_grad():  # perturb everything except the zero-initialised language output layer
        for name, p in model.named_parameters():
            if not name.startswith("language.fc2"):
                p.add_(torch.randn_like(p) * 0.05)
    encoder = TextEncoder(TextEncoderConfig(model=str(text_encoder_dir)))
    text = encoder(["pick up the red block", "open the drawer"])
    tokens, times, noise = clip(model.config)
    with torch.no_grad():
        plain = model(tokens, times, noise)
        conditioned = model(tokens, times, noise, text)
    assert torch.equal(plain, conditioned)
    with torch.no_grad():
        model.language.fc2.weight.normal_(std=0.05)
        moved = model(tokens, times, noise, text)
    assert (moved - plain).abs().max() > 1e-3
    assert (moved[0] - moved[1]).abs().max() > 1e-4  # different instructions, different futures


def test_text_encoder_frozen_cached_and_masked(text_encoder_dir):
    encoder = TextEncoder(TextEncoderConfig(model=str(text_encoder_dir), max_length=8))
    assert not any(p.requires_grad for p in encoder.parameters())
    tokens, mask = encoder(["put the bowl on the plate and then turn on the stove please", "open"])
    assert tokens.shape[:2] == mask.shape and mask.shape[1] == 8
    assert mask[0].all() and mask[1].sum() < 8 and (tokens[1][~mask[1]] == 0).all()
    cached = encoder._cache["open"]
    assert encoder.encode_one("open") is cached  # computed once
    # Pooling ignores padding: an instruction alone equals it inside a padded batch.
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    both = model.language(tokens, mask)
    alone = model.language(*encoder(["open"]))
    torch.testing.assert_close(both[1], alone[0])


def test_save_and_load_roundtrip(tmp_path):
    model = randomise(DeltaWorld(DeltaWorldConfig.tiny()))
    model.save_pretrained(tmp_path / "w")
    loaded = DeltaWorld.from_pretrained(tmp_path / "w")
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_an_empty_instruction_encodes_as_one_end_token(text_encoder_dir):
    """`lerobot-eval` sends "" as the task of envs that have none; the tiny tokenizer gives it no token at all."""
    encoder = TextEncoder(TextEncoderConfig(model=str(text_encoder_dir), max_length=8))
    tokens, mask = encoder(["", "open"])
    assert mask[0].sum() == 1 and torch.isfinite(tokens).all()
    assert not torch.equal(tokens[0, 0], tokens[1, 0])  # the end token is not the instruction's first
