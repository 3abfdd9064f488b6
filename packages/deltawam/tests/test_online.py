"""OnlinePolicy: ring buffers equal recomputation, the query schedule, units, pickling, one built-in episode."""

import pickle

import numpy as np
import pytest
import torch
from deltawam import online
from deltawam.configuration_deltawam import WAMConfig
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy, observe_all, select_actions


@pytest.fixture(scope="module")
def model() -> DeltaWAM:
    m = DeltaWAM(WAMConfig.tiny()).eval()
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in [*m.world.parameters(), *m.dit.parameters()]:
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    m.set_stats(
        {
            "observation.state": {"mean": [0.0] * 9, "std": [1.0] * 9},
            "action": {"min": [-0.5] * 6 + [-1.0], "max": [0.5] * 6 + [1.0]},
        }
    )
    return m


def observation(config: WAMConfig, t: int, seed: int = 0) -> dict:
    rng = np.random.default_rng([seed, t])
    r = config.resolution
    obs = {cam: rng.integers(0, 256, (r, r, 3), dtype=np.uint8) for cam in config.cameras}
    return obs | {"state": rng.normal(size=config.state_dim).astype(np.float32), "instruction": "open the drawer"}


def test_ring_buffers_give_the_tokens_of_recomputing_from_scratch(model):
    c = model.config
    policy = OnlinePolicy(model)
    policy.reset("open the drawer")
    frames = []
    for t in range(12):  # past the buffer span (7), so the buffers have wrapped
        obs = observation(c, t)
        policy.observe(obs)
        frames.append(policy.frames_of(obs))
        context, anchor = policy.context()
        # from scratch: the context frames at the stride, clamped to the first frame, tokenised as a clip
        picks = [max(0, t - (c.context - 1 - i) * c.stride) for i in range(c.context)]
        feats = model.features(torch.stack([frames[p] for p in picks])[None])  # (1, C, V, N, D)
        expected = model.context_tokens(feats)
        expected_tokens = [
            model.tokenize(model.features(frames[max(0, p - c.stride)]), model.features(frames[p])) for p in picks[1:]
        ]
        assert torch.allclose(anchor, feats[:, -1], atol=1e-6)
        assert torch.allclose(context[0, 0], expected[0, 0], atol=1e-5)
        for i, tok in enumerate(expected_tokens, start=1):
            assert torch.allclose(context[0, i], tok, atol=1e-5), (t, i)
        if t >= (c.context - 1) * c.stride:  # no padding left: the clip tokens are exactly the buffered ones
            assert torch.allclose(context, expected, atol=1e-5)


def test_one_backbone_and_one_encoder_pass_per_frame(model, monkeypatch):
    c = model.config
    policy = OnlinePolicy(model)
    policy.reset("open the drawer")
    for t in range(9):
        policy.observe(observation(c, t))
    calls = {"backbone": [], "encode": []}
    real_backbone, real_encode = model.backbone.forward, model.tokenizer.encode
    monkeypatch.setattr(model.backbone, "forward", lambda x: calls["backbone"].append(x.shape) or real_backbone(x))
    monkeypatch.setattr(
        model.tokenizer, "encode", lambda p, q, *a: calls["encode"].append(p.shape) or real_encode(p, q, *a)
    )
    policy.observe(observation(c, 9))
    assert calls["backbone"] == [(c.num_views, 3, c.resolution, c.resolution)]  # all views, one pass
    assert calls["encode"] == [(1, c.num_views, c.num_patches, c.backbone.hidden_size)]


def test_queries_happen_every_execute_steps_and_actions_are_valid(model, monkeypatch):
    c = model.config
    policy = OnlinePolicy(model)
    queried = []
    real = online.query_all  # every query goes through it, batched or alone
    monkeypatch.setattr(online, "query_all", lambda ps: queried.append(policy.steps - 1) or real(ps))
    policy.reset("open the drawer")
    actions = np.stack([policy.select_action(observation(c, t)) for t in range(20)])
    assert queried == [0, 8, 16]
    assert actions.shape == (20, 7) and actions.dtype == np.float32
    assert (np.abs(actions[:, :6]) <= 0.5 + 1e-6).all()  # arm clipped to [-1, 1] normalised = the data's range
    assert set(np.unique(actions[:, 6])) <= {-1.0, 1.0}  # gripper thresholded
    history, mask = policy.history()
    assert mask.all() and torch.allclose(model.unnormalize_actions(history[-1]), torch.from_numpy(actions[-1]))
    # a new episode starts from nothing
    policy.reset("close the microwave")
    assert policy.steps == 0 and not policy.executed
    policy.select_action(observation(c, 0))
    assert queried[-1] == 0


def test_predict_chunk_is_reproducible_per_episode_and_in_dataset_units(model):
    c = model.config

    def episode_chunks(policy):
        policy.reset("open the drawer")
        return [policy.predict_chunk(observation(c, t)) for t in range(3)]

    a = episode_chunks(OnlinePolicy(model, seed=1))
    b = episode_chunks(OnlinePolicy(model, seed=1))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert a[0].shape == (c.horizon, c.action_dim)
    raw = OnlinePolicy(model, seed=1, decode_future=True)
    raw.reset("open the drawer")
    raw.observe(observation(c, 0))
    norm = raw.query()
    shape = (c.future_steps, c.num_views, c.num_patches, c.backbone.hidden_size)
    assert raw.last_query["future_features"].shape == shape  # decoded future maps, for pictures
    assert np.allclose(model.unnormalize_actions(norm).numpy(), a[0], atol=1e-6)
    assert raw.last_query["future_tokens"].shape == (c.future_steps, c.num_views, c.world_config.token_dim)
    assert {"backbone", "encoder", "world", "dit"} <= set(raw.last_query["latency_s"])


def test_record_executed_feeds_the_history(model):
    c = model.config
    policy = OnlinePolicy(model)
    policy.reset("open the drawer")
    policy.observe(observation(c, 0))
    policy.record_executed(np.full(7, 0.25, np.float32))
    history, mask = policy.history()
    assert mask.tolist() == [False] * 7 + [True]
    assert torch.allclose(history[-1, :6], torch.full((6,), 0.5))  # 0.25 in [-0.5, 0.5] -> 0.5 normalised
    with pytest.raises(ValueError, match="7 values"):
        policy.record_executed(np.zeros(3))


def test_the_policy_pickles_and_acts_the_same(model):
    c = model.config
    policy = OnlinePolicy(model, seed=3)
    clone = pickle.loads(pickle.dumps(policy))
    for p in (policy, clone):
        p.reset("open the drawer")
    for t in range(3):
        assert np.array_equal(policy.act(observation(c, t)), clone.act(observation(c, t)))


def test_bad_observations_say_what_is_wrong(model):
    c = model.config
    policy = OnlinePolicy(model)
    with pytest.raises(RuntimeError, match="reset"):
        policy.select_action(observation(c, 0))
    policy.reset("open the drawer")
    obs = observation(c, 0)
    with pytest.raises(KeyError, match="eye_in_hand"):
        policy.select_action({k: v for k, v in obs.items() if k != "eye_in_hand"})
    with pytest.raises(ValueError, match="crop it square"):
        policy.select_action(obs | {"agentview": np.zeros((64, 48, 3), np.uint8)})
    with pytest.raises(ValueError, match="uint8"):
        policy.select_action(obs | {"agentview": np.zeros((64, 64, 3), np.float32)})
    with pytest.raises(ValueError, match="state must be 9"):
        policy.select_action(obs | {"state": np.zeros(8, np.float32)})


def test_conditioning_modes_run_online(model):
    c = model.config
    for changes in ({"conditioning": "current_dino"}, {"future_steps": 0}, {"future_steps": 3}):
        model.configure(**changes)
        try:
            policy = OnlinePolicy(model)
            policy.reset("open the drawer")
            chunk = policy.predict_chunk(observation(c, 0))
            assert chunk.shape == (16, 7) and np.isfinite(chunk).all()
            if model.uses_future:
                assert policy.last_query["future_tokens"].shape[0] == 3
            else:
                assert policy.last_query["future_tokens"] is None
        finally:
            model.configure(conditioning="delta_tokens", future_steps=6)


def test_one_episode_of_the_built_in_task(model):
    import deltawam_envs  # noqa: F401  (registers the environments)
    import gymnasium as gym

    c = model.config
    env = gym.make("deltawam_envs/PickPlace-v0", resolution=c.resolution, max_steps=12)
    policy = OnlinePolicy(model)
    obs, _ = env.reset(seed=0)
    policy.reset(obs["instruction"])
    steps = 0
    done = False
    while not done:
        action = policy.act(obs)
        assert env.action_space.contains(action.astype(env.action_space.dtype))
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        steps += 1
    assert steps == 12 and policy.steps == 12
    env.close()


def test_reset_seed_fixes_the_episode_noise(model):
    c = model.config
    policy = OnlinePolicy(model)

    def chunks(seed):
        policy.reset("open the drawer", seed=seed)
        return [policy.predict_chunk(observation(c, t)) for t in range(2)]

    a, b, other = chunks(11), chunks(11), chunks(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # same seed, same chunks, any episode
    assert not np.allclose(a[0], other[0])  # another seed, other noise
    fresh = OnlinePolicy(model, seed=99)  # the episode's seed alone decides, not the policy's or the episode count
    fresh.reset("open the drawer", seed=11)
    assert np.array_equal(fresh.predict_chunk(observation(c, 0)), a[0])
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed"):
            policy.reset("open the drawer", seed=bad)


def test_queries_run_in_eval_mode_and_leave_the_training_flags(model):
    c = model.config
    seen = []
    hook = model.dit.register_forward_pre_hook(lambda m, args: seen.append(m.training))
    model.train()  # DeltaWAM.train keeps its frozen parts in eval mode: those flags must survive too
    flags = {name: m.training for name, m in model.named_modules()}
    try:
        assert model.dit.training and not model.backbone.training
        policy = OnlinePolicy(model, seed=4)
        assert {name: m.training for name, m in model.named_modules()} == flags
        policy.reset("open the drawer", seed=4)
        in_training = [policy.select_action(observation(c, t)) for t in range(3)]
        assert {name: m.training for name, m in model.named_modules()} == flags
        assert seen and not any(seen)  # the DiT ran in eval mode
    finally:
        hook.remove()
        model.eval()
    policy.reset("open the drawer", seed=4)
    in_eval = [policy.select_action(observation(c, t)) for t in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(in_training, in_eval, strict=True))


def test_history_zero_leaves_the_executed_actions_out_of_the_memory(model):
    import dataclasses

    def chunk_after(m, executed):
        policy = OnlinePolicy(m)
        policy.reset("open the drawer", seed=3)
        policy.observe(observation(m.config, 0))
        for _ in range(3):
            policy.record_executed(executed)
        return policy.predict_chunk()

    still, moving = np.zeros(7, np.float32), np.full(7, 0.5, np.float32)
    assert not np.allclose(chunk_after(model, still), chunk_after(model, moving))  # K = 8: the history counts
    blind = DeltaWAM(dataclasses.replace(model.config, history=0)).eval()
    blind.set_stats(model.normalizer.stats())
    assert "actions" not in blind.dit.memory_encoder.parts
    assert np.array_equal(chunk_after(blind, still), chunk_after(blind, moving))  # K = 0: it cannot
    with pytest.raises(ValueError, match="history"):
        dataclasses.replace(model.config, history=-1)


def chunk_after(policy: OnlinePolicy, frames: int = 6) -> torch.Tensor:
    policy.reset("open the drawer", seed=3)
    for t in range(frames):
        policy.observe(observation(policy.model.config, t))
    return policy.query()


def test_bf16_queries_agree_with_fp32_and_bf16_weights_need_cuda(model):
    fp32 = chunk_after(OnlinePolicy(model))
    bf16 = chunk_after(OnlinePolicy(model, precision="bf16"))
    assert bf16.dtype == torch.float32 and next(model.parameters()).dtype == torch.float32  # autocast, weights kept
    # bf16 products keep ~3 significant digits: measured 0.009 at most on chunk values up to 4 (normalised units)
    torch.testing.assert_close(bf16, fp32, atol=0.05, rtol=0.02)
    assert not torch.equal(bf16, fp32)  # it did run in bf16
    with pytest.raises(ValueError, match="needs a CUDA device"):
        OnlinePolicy(model, precision="bf16-weights")
    with pytest.raises(ValueError, match="unknown precision"):
        OnlinePolicy(model, precision="fp16")


def test_compile_compiles_every_block_once(model, monkeypatch):
    # Compiling the tiny model on this CPU takes minutes (its chunk then equals eager's within 5e-7, measured), so
    # here only that the option reaches the blocks; `./run gpu-check` runs compiled queries for real.
    compiled = []
    monkeypatch.setattr(torch.nn.Module, "compile", lambda self, *a, **k: compiled.append(self))
    policy = OnlinePolicy(model, compile=True)
    blocks = [b for m in model.modules() if isinstance(m, torch.nn.ModuleList) for b in m]
    assert policy.compiled and len(compiled) == len(blocks) > 4 and {id(b) for b in compiled} == {id(b) for b in blocks}
    assert not OnlinePolicy(model).compiled


def graph_inputs(model: DeltaWAM, b: int) -> dict:
    policies = [OnlinePolicy(model, seed=i) for i in range(b)]
    for i, p in enumerate(policies):
        p.reset(["open the drawer", "put the red block on the blue pad"][i % 2])
    observe_all(policies, [observation(model.config, 0, seed=i) for i in range(b)])
    with torch.no_grad():
        return online.query_inputs(policies)


@pytest.mark.parametrize("conditioning", ["delta_tokens", "current_dino"])
def test_the_whole_query_traces_as_one_graph_with_no_break(model, conditioning):
    """What `graph` needs: the device side of a query (rollout of K futures, memory, K/V, Euler steps) is one graph
    for torch.compile, so that CUDA replays it whole (a break would leave host work and syncs between graphs)."""
    try:
        model.configure(futures=2, conditioning=conditioning)
        inputs = graph_inputs(model, b=2)
        with torch.no_grad():
            explained = torch._dynamo.explain(online.answer_query)(model, inputs)
    finally:
        model.configure(futures=1, conditioning="delta_tokens")
    assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons


def test_graph_mode_answers_the_eager_chunks(model, monkeypatch):
    """`OnlinePolicy(graph=True)`: every query of an episode through the one compiled graph equals eager's, each
    with its own inputs (nothing of the first query is baked in). Inductor takes minutes to build the tiny model's
    graph on this CPU, so the graph runs on torch's reference backend here (the same traced graph, fullgraph,
    static shapes); `./run gpu-check` runs it as a CUDA graph."""
    compile_ = torch.compile
    calls = []

    def reference(fn, **options):
        calls.append(options)
        return compile_(fn, backend="aot_eager", fullgraph=options["fullgraph"], dynamic=options["dynamic"])

    monkeypatch.setattr(torch, "compile", reference)
    torch._dynamo.reset()
    eager, graph = OnlinePolicy(model, seed=1), OnlinePolicy(model, seed=1, graph=True)
    assert calls == [{"fullgraph": True, "dynamic": False, "mode": "reduce-overhead"}]
    for p in (eager, graph):
        p.reset("open the drawer", seed=5)
    for t in range(10):  # queries at steps 0, 4 and 8, each with new frames and noise
        obs = observation(model.config, t)
        np.testing.assert_allclose(graph.select_action(obs), eager.select_action(obs), atol=1e-5)
        if t % model.config.execute == 0:
            torch.testing.assert_close(graph.last_query["chunk"], eager.last_query["chunk"], atol=1e-5, rtol=1e-5)
            assert "query" in graph.last_query["latency_s"] and "world" in eager.last_query["latency_s"]
    again = pickle.loads(pickle.dumps(graph))  # deltawam_envs workers pickle the policy: compiled again there
    assert again.graph and again.answer is not online.answer_query
    with pytest.raises(ValueError, match="pick one"):
        OnlinePolicy(model, compile=True, graph=True)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_graph_mode_on_cuda_replays_the_eager_chunks():
    """The real thing: the whole query compiled (inductor) and captured as a CUDA graph, replayed with each query's
    own inputs copied into its static buffers; its chunks equal eager's (fp32, TF32 off)."""
    torch.backends.cuda.matmul.allow_tf32 = False
    m = DeltaWAM(WAMConfig.tiny()).to("cuda").eval()
    eager, graph = OnlinePolicy(m, seed=1), OnlinePolicy(m, seed=1, graph=True)
    for p in (eager, graph):
        p.reset("open the drawer", seed=5)
    for t in range(13):
        obs = observation(m.config, t)
        np.testing.assert_allclose(graph.select_action(obs), eager.select_action(obs), atol=1e-4)


def test_several_futures_answer_one_chunk_their_mean(model, monkeypatch):
    """`futures` K: one rollout of K futures, one DiT batch of K chunks, each conditioned on its own future, and the
    mean chunk; K = 1 is the single-future query."""
    seen = {}
    rollout, sample = model.rollout, model.sample

    def spy_rollout(*args, **kw):
        seen["futures"] = out = rollout(*args, **kw)
        return out

    def spy_sample(cache, **kw):
        seen["chunks"] = out = sample(cache, **kw)
        return out

    monkeypatch.setattr(model, "rollout", spy_rollout)
    monkeypatch.setattr(model, "sample", spy_sample)
    try:
        model.configure(futures=4)
        policy = OnlinePolicy(model)
        policy.reset("open the drawer")
        policy.observe(observation(model.config, 0))
        chunk = policy.query()
        futures, chunks = seen["futures"][0], seen["chunks"]
        assert futures.shape[0] == 4 and not torch.allclose(futures[0], futures[1])  # four distinct futures
        assert chunks.shape == (4, 16, 7) and not torch.allclose(chunks[0], chunks[1])  # each answered on its own
        torch.testing.assert_close(chunk, chunks.mean(0))
        # without a future, the same ensemble: K draws of the DiT from the one memory, their mean
        model.configure(futures=3, conditioning="current_dino")
        seen.clear()
        policy = OnlinePolicy(model)
        policy.reset("open the drawer")
        policy.observe(observation(model.config, 0))
        chunk, chunks = policy.query(), seen["chunks"]
        assert "futures" not in seen and chunks.shape == (3, 16, 7) and not torch.allclose(chunks[0], chunks[1])
        torch.testing.assert_close(chunk, chunks.mean(0))
    finally:
        model.configure(futures=1, conditioning="delta_tokens")
    with pytest.raises(ValueError, match="futures must be >= 1"):
        WAMConfig.tiny().replace(futures=0)


def test_environments_batched_act_as_each_alone_in_one_pass_per_model_call(model, monkeypatch):
    """`select_actions` over B environments (their own instructions, seeds, and an episode that starts later): the
    actions of B policies run one by one, with one backbone and one encoder pass per step and one DeltaWorld and one
    DiT pass per query step for all environments."""
    c = model.config
    instructions = ["open the drawer", "put the red block on the blue pad and then wait", "close it"]

    def run(batched: bool, steps: int = 12) -> list[list[np.ndarray]]:
        policies = [OnlinePolicy(model) for _ in instructions]
        for i, (p, text) in enumerate(zip(policies, instructions, strict=True)):
            p.reset(text, seed=10 + i)
        out = []
        for t in range(steps):
            if t == 5:  # the third environment starts a new episode: its own buffers and query times from here
                policies[2].reset("close it", seed=99)
            obs = [observation(c, t, seed=i) for i in range(len(policies))]
            out.append(select_actions(policies, obs) if batched else [p.select_action(o) for p, o in
                                                                     zip(policies, obs, strict=True)])  # fmt: skip
        return out

    model.configure(futures=2)
    try:
        alone = run(batched=False)
        calls = {"backbone": 0, "world": 0, "dit": 0}
        for name, obj, attr in (("backbone", model.backbone, "forward"), ("world", model, "rollout"),
                                ("dit", model, "sample")):  # fmt: skip
            real = getattr(obj, attr)
            monkeypatch.setattr(obj, attr, lambda *a, _r=real, _n=name, **kw: calls.__setitem__(_n, calls[_n] + 1)
                                or _r(*a, **kw))  # fmt: skip
        together = run(batched=True)
    finally:
        model.configure(futures=1)
    for step_alone, step_together in zip(alone, together, strict=True):
        for a, b in zip(step_alone, step_together, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4)
    # queries at steps 0, 8 for envs 0-1 and 0, 5, 13.. for env 2 (reset at 5): query steps 0, 5, 8 -> 3 calls
    assert calls == {"backbone": 12, "world": 3, "dit": 3}
    with pytest.raises(ValueError, match="2 policies, 1 observations"):
        observe_all([OnlinePolicy(model), OnlinePolicy(model)], [observation(c, 0)])
