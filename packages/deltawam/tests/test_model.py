"""DeltaWAM: composition, conditioning modes, the stage-2 loss in both batch forms, save/load."""

import dataclasses
import os

import pytest
import torch
from deltawam.configuration_deltawam import WAMConfig
from deltawam.modeling_deltawam import DeltaWAM
from safetensors.torch import load_file, save_file


def randomise(model: DeltaWAM, seed: int = 0) -> DeltaWAM:
    """The trained parts off their (partly zero) init, so that every output depends on every input."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in (model.world, model.dit):
            for p in module.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.1)
        model.history_gate.fill_(0.7)
    return model


def tiny(**changes) -> DeltaWAM:
    return randomise(DeltaWAM(dataclasses.replace(WAMConfig.tiny(), **changes))).eval()


@pytest.fixture(scope="module")
def model() -> DeltaWAM:
    return tiny()


def make_batch(config: WAMConfig, b: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t = config.context + config.max_future_steps
    r = config.resolution
    return {
        "frames_tv3hw": torch.randint(0, 256, (b, t, config.num_views, 3, r, r), generator=g, dtype=torch.uint8),
        "times_t": torch.tensor([config.context_times() + config.future_times()] * b),
        "frame_is_pad": torch.zeros(b, t, dtype=torch.bool),
        "state": torch.randn(b, config.state_dim, generator=g),
        "actions_ha": torch.rand(b, config.horizon, config.action_dim, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(b, config.horizon, dtype=torch.bool),
        "history_ka": torch.rand(b, config.history, config.action_dim, generator=g) * 2 - 1,
        "history_is_pad": torch.zeros(b, config.history, dtype=torch.bool),
        "instruction": [["pick up the red block", "open the top drawer"][i % 2] for i in range(b)],
    }


def cached_form(model: DeltaWAM, batch: dict) -> dict:
    """The same batch as the frozen cache gives it: the current maps, tokens g(frame - stride, frame) of the T frames
    (the first one clamped), and g(black, first context frame)."""
    c = model.config
    feats = model.features(batch["frames_tv3hw"])
    prev = torch.cat([feats[:, :1], feats[:, :-1]], dim=1)
    out = {k: v for k, v in batch.items() if k != "frames_tv3hw"}
    out["features_vnd"] = feats[:, c.context - 1]
    out["tokens_tvd"] = model.tokenize(prev, feats)
    out["black_token_vd"] = model.tokenize(model.black().expand_as(feats[:, 0]), feats[:, 0])
    return out


def query(model: DeltaWAM, b: int = 1, seed: int = 0) -> torch.Tensor:
    c = model.config
    g = torch.Generator().manual_seed(100 + seed)
    frames = torch.randint(
        0, 256, (b, c.context, c.num_views, 3, c.resolution, c.resolution), generator=g, dtype=torch.uint8
    )
    feats = model.features(frames)
    chunk, _ = model.predict(
        model.context_tokens(feats),
        feats[:, -1],
        torch.randn(b, c.state_dim, generator=g),
        torch.rand(b, c.history, c.action_dim, generator=g),
        torch.ones(b, c.history, dtype=torch.bool),
        ["put the bowl on the plate"] * b,
        generator=seed,
    )
    return chunk


def test_stage_methods_have_the_documented_shapes(model):
    c = model.config
    b, r, v, n, d = 2, c.resolution, c.num_views, c.num_patches, c.backbone.hidden_size
    frames = torch.randint(0, 256, (b, c.context, v, 3, r, r), dtype=torch.uint8)
    feats = model.features(frames)
    assert feats.shape == (b, c.context, v, n, d)
    assert model.tokenize(feats[:, 0], feats[:, 1]).shape == (b, v, c.world_config.token_dim)
    tokens = model.context_tokens(feats)
    times = torch.tensor([c.context_times()] * b)
    future_times = torch.tensor([c.future_times()] * b)
    futures = model.rollout(tokens, times, future_times, ["open the drawer"] * b, num_samples=3)
    assert futures.shape == (b, 3, c.max_future_steps, v, c.world_config.token_dim)
    assert model.decode_future(futures[:, 0], feats[:, -1]).shape == (b, c.max_future_steps, v, n, d)
    memory = model.memory(
        feats[:, -1], futures[:, 0], torch.zeros(b, c.state_dim), torch.zeros(b, 8, 7), model.encode_text(["a", "b"])
    )
    assert set(memory) == {"patches", "summary", "state", "actions", "text"}
    chunk = model.sample(model.precompute(memory), generator=0)
    assert chunk.shape == (b, c.horizon, c.action_dim) and torch.isfinite(chunk).all()


def test_frames_tokens_follow_the_clip_convention(model):
    """Context token 0 is g(black, first context frame); the rest and the future are g(previous, current)."""
    c = model.config
    batch = make_batch(c, b=1)
    feats = model.features(batch["frames_tv3hw"])
    anchor, context, future = model.batch_tokens(batch)
    assert torch.equal(anchor, feats[:, c.context - 1])
    assert torch.allclose(context[:, 0], model.tokenize(model.black().expand_as(feats[:, 0]), feats[:, 0]))
    assert torch.allclose(context[:, 2], model.tokenize(feats[:, 1], feats[:, 2]))
    assert torch.allclose(future[:, 0], model.tokenize(feats[:, c.context - 1], feats[:, c.context]), atol=1e-6)


def test_loss_is_the_same_from_frames_and_from_the_cache(model):
    batch = make_batch(model.config)
    cached = cached_form(model, batch)
    model.train()
    try:
        torch.manual_seed(3)
        from_frames, m1 = model.loss(batch)
        torch.manual_seed(3)
        from_cache, m2 = model.loss(cached)
    finally:
        model.eval()
    assert torch.allclose(from_frames, from_cache, atol=1e-5), (from_frames, from_cache)
    assert m1["oracle_mse"] == pytest.approx(m2["oracle_mse"], abs=1e-6)


def test_per_sample_loss_is_masked_by_padding_and_averages_to_the_mean(model):
    c = model.config
    batch = make_batch(c, b=3)
    batch["action_is_pad"][1, c.horizon // 2 :] = True  # sample 1 ends mid-chunk
    batch["action_is_pad"][2, 3:] = True

    def loss(b, reduction):
        torch.manual_seed(5)  # the same branches, flow times and noise
        return model.loss(b, reduction=reduction)[0]

    model.train()
    try:
        mean, per_sample = loss(batch, "mean"), loss(batch, "none")
        moved = {**batch, "actions_ha": batch["actions_ha"].clone()}
        moved["actions_ha"][0, 0] += 5.0  # a real step of sample 0: only its loss moves
        per_sample_moved = loss(moved, "none")
        unpadded = loss({**batch, "action_is_pad": torch.zeros_like(batch["action_is_pad"])}, "none")
    finally:
        model.eval()
    assert mean.dim() == 0 and per_sample.shape == (3,)
    assert torch.allclose(per_sample.mean(), mean, atol=1e-6)
    assert torch.allclose(per_sample_moved[1:], per_sample[1:], atol=1e-6)
    assert not torch.allclose(per_sample_moved[0], per_sample[0])
    # the mask decides which steps' errors count: only the padded samples' losses change without it
    assert torch.allclose(unpadded[0], per_sample[0], atol=1e-6)
    assert not torch.allclose(unpadded[1:], per_sample[1:])
    with pytest.raises(ValueError, match="reduction"):
        model.loss(batch, reduction="sum")


def test_oracle_branch_is_the_least_error_branch(model):
    batch = make_batch(model.config, b=4)
    _, always = model.loss(batch, num_rollouts=8, p_oracle=1.0)
    assert always["chosen_mse"] == pytest.approx(always["oracle_mse"], rel=1e-6)
    assert always["oracle_mse"] < always["branch_mse"]  # the best of 8 beats their mean
    _, never = model.loss(batch, num_rollouts=8, p_oracle=0.0)
    assert never["oracle_share"] == 0.0


def test_loss_trains_only_the_dit_in_stage_2(model):
    model.train()
    try:
        loss, _ = model.loss(make_batch(model.config))
        loss.backward()
    finally:
        model.eval()
    assert all(p.grad is None for p in model.world.parameters())
    assert all(p.grad is None for p in model.tokenizer.parameters())
    grads = [p.grad for p in model.dit.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)
    assert model.history_gate.grad is not None and model.history_gate.grad.abs() > 0
    model.zero_grad(set_to_none=True)


@pytest.mark.parametrize("steps", range(7))
def test_every_number_of_future_steps_works_and_matters(model, steps):
    base = query(model)
    model.configure(future_steps=steps)
    try:
        chunk = query(model)
    finally:
        model.configure(future_steps=6)
    assert chunk.shape == (1, 16, 7) and torch.isfinite(chunk).all()
    assert torch.equal(chunk, base) == (steps == 6)


def test_current_dino_skips_the_world_model(model, monkeypatch):
    model.configure(conditioning="current_dino")
    calls = []
    monkeypatch.setattr(model.world, "predict", lambda *a, **k: calls.append(1))
    try:
        chunk = query(model)
    finally:
        model.configure(conditioning="delta_tokens")
    assert not calls and torch.isfinite(chunk).all()
    monkeypatch.undo()
    assert torch.equal(query(model, seed=1), query(model, seed=1))
    # future_steps 0 is the same memory: anchor + state + history + text
    model.configure(future_steps=0)
    try:
        zero = query(model)
    finally:
        model.configure(future_steps=6)
    model.configure(conditioning="current_dino")
    try:
        assert torch.equal(query(model), zero)
    finally:
        model.configure(conditioning="delta_tokens")


def test_decoded_future_dino_feeds_decoded_maps():
    model = tiny(conditioning="decoded_future_dino", future_steps=3)
    c = model.config
    feats = torch.randn(1, c.num_views, c.num_patches, c.backbone.hidden_size)
    future = torch.randn(1, 3, c.num_views, c.world_config.token_dim)
    memory = model.memory(feats, future)
    assert "summary" not in memory
    part = memory["future_dino"]
    assert part.tokens.shape == (1, c.num_views, 3 * c.num_patches, c.backbone.hidden_size)
    decoded = model.decode_future(future, feats)  # (1, L, V, N, D)
    assert torch.equal(part.tokens[0, 1, c.num_patches : 2 * c.num_patches], decoded[0, 1, 1])
    assert torch.isfinite(query(model)).all()
    loss, _ = model.loss(make_batch(c))
    assert torch.isfinite(loss)


def test_decoded_conditioning_needs_a_model_trained_with_it(model):
    with pytest.raises(ValueError, match="decoded_future_dino"):
        model.configure(conditioning="decoded_future_dino")
    with pytest.raises(ValueError, match="architecture"):
        model.configure(dit_depth=3)
    with pytest.raises(ValueError, match="future_steps"):
        model.configure(future_steps=7)


def test_normaliser_round_trip_and_bad_stats(model):
    norm = model.normalizer
    stats = {
        "observation.state": {"mean": [0.5] * 9, "std": [2.0] * 9},
        "action": {"min": [-2.0] * 6 + [-1.0], "max": [2.0] * 6 + [1.0]},
    }
    saved = {k: v.clone() for k, v in norm.state_dict().items()}
    try:
        norm.set_stats(stats)
        a = torch.tensor([[2.0, -2.0, 0.0, 1.0, -1.0, 0.5, 1.0]])
        na = norm.normalize_actions(a)
        assert torch.allclose(na[0, :2], torch.tensor([1.0, -1.0]), atol=1e-5)
        assert torch.allclose(norm.unnormalize_actions(na), a, atol=1e-5)
        # (4.5 - 0.5) / 2 = 2; with mean and std swapped it would be (4.5 - 2) / 0.5 = 5
        assert torch.allclose(norm.normalize_state(torch.full((9,), 4.5)), torch.full((9,), 2.0), atol=1e-5)
        with pytest.raises(ValueError, match="action.min has 3 values"):
            norm.set_stats(stats | {"action": {"min": [0.0] * 3, "max": [1.0] * 7}})
        with pytest.raises(KeyError, match="observation.state"):
            norm.set_stats({"action": stats["action"]})
    finally:
        norm.load_state_dict(saved)


def test_saved_policy_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        folder = tiny().save_pretrained(tmp_path / "policy")
    finally:
        os.umask(old)
    modes = {p.relative_to(tmp_path).as_posix(): p.stat().st_mode & 0o777 for p in [folder, *folder.rglob("*")]}
    assert modes["policy"] == 0o755 and modes["policy/tokenizer"] == 0o755, modes  # not mkdtemp's 0700
    assert all(m == 0o644 for p, m in modes.items() if not (tmp_path / p).is_dir()), modes  # not mkstemp's 0600


def test_save_load_round_trip_gives_identical_chunks(tmp_path):
    model = tiny()
    model.set_stats(
        {"observation.state": {"mean": [0.1] * 9, "std": [3.0] * 9}, "action": {"min": [-0.5] * 7, "max": [0.5] * 7}}
    )
    before = query(model, b=2, seed=5)
    folder = model.save_pretrained(tmp_path / "policy")
    processors = {
        "policy_preprocessor.json",
        "policy_preprocessor_step_0_normalizer_processor.safetensors",
        "policy_postprocessor.json",
        "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
    }
    names = {"config.json", "model.safetensors", "versions.json", "tokenizer"}  # random tokenizer: kept
    assert {p.name for p in folder.iterdir()} == names | processors  # the statistics once, as LeRobot saves them
    assert not any(k.startswith("normalizer") for k in load_file(folder / "model.safetensors"))
    again = DeltaWAM.from_pretrained(folder)
    assert torch.equal(query(again, b=2, seed=5), before)
    assert again.normalizer.stats() == model.normalizer.stats()
    # saving again replaces the folder whole; runtime fields can be changed at load
    model.save_pretrained(folder)
    fewer = DeltaWAM.from_pretrained(folder, future_steps=2, conditioning="delta_tokens")
    assert fewer.config.future_steps == 2 and not torch.equal(query(fewer, b=2, seed=5), before)
    with pytest.raises(ValueError, match="does not match"):
        DeltaWAM.from_pretrained(folder, dit_width=32, dit_heads=2)


def test_a_checkpoint_with_its_statistics_among_its_weights_still_loads(tmp_path):
    """Saved before the statistics moved to the processor files: they are read from the weights."""
    model = tiny()
    model.set_stats({"observation.state": {"mean": [0.1] * 9, "std": [3.0] * 9},
                     "action": {"min": [-0.5] * 7, "max": [0.5] * 7}})  # fmt: skip
    folder = model.save_pretrained(tmp_path / "policy")
    for f in folder.glob("policy_*processor*"):
        f.unlink()
    old = {"normalizer.state_mean": [0.1] * 9, "normalizer.state_std": [3.0] * 9, "normalizer.action_min": [-0.5] * 7,
           "normalizer.action_max": [0.5] * 7}  # fmt: skip
    weights = load_file(folder / "model.safetensors") | {k: torch.tensor(v) for k, v in old.items()}
    save_file(weights, folder / "model.safetensors")
    again = DeltaWAM.from_pretrained(folder)
    assert again.normalizer.stats() == model.normalizer.stats()
    assert torch.equal(query(again, b=2, seed=5), query(model, b=2, seed=5))


def test_a_hub_checkpoint_loads_with_its_own_tokenizer_at_its_revision(tmp_path, monkeypatch):
    import huggingface_hub

    model = tiny()
    model.set_stats({"observation.state": {"mean": [0.1] * 9, "std": [3.0] * 9},
                     "action": {"min": [-0.5] * 7, "max": [0.5] * 7}})  # fmt: skip
    folder = model.save_pretrained(tmp_path / "policy")  # a random tokenizer: the checkpoint holds its own copy
    fetched = []

    def hf_hub_download(repo_id, filename, revision=None, **hub):  # a hub cache: one file at a time, as downloaded
        fetched.append((filename, revision))
        target = tmp_path / "cache" / filename
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((folder / filename).read_bytes())
        return str(target)

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", hf_hub_download)
    monkeypatch.setattr("lerobot.processor.pipeline.hf_hub_download", hf_hub_download)
    again = DeltaWAM.from_pretrained("someone/deltawam-tiny", revision="v1")
    assert {name for name, _ in fetched} == {"config.json", "model.safetensors", "tokenizer/config.json",
                                            "tokenizer/model.safetensors", "policy_preprocessor.json",
                                            "policy_preprocessor_step_0_normalizer_processor.safetensors"}  # fmt: skip
    assert {revision for _, revision in fetched} == {"v1"}
    assert again.normalizer.stats() == model.normalizer.stats()
    assert torch.equal(query(again, b=2, seed=5), query(model, b=2, seed=5))
