"""Both training stages on a tiny recorded dataset: exact resume, checkpoints, then the trained policy acting."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch
from deltawam import online
from deltawam.data.record import RecordConfig, record
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy
from deltawam.train import policy as policy_stage
from deltawam.train import world as world_stage
from safetensors.torch import load_file


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> str:
    """Two expert episodes of the built-in task at the tiny preset's 64 px (B's `deltawam data record`)."""
    out = tmp_path_factory.mktemp("data") / "builtin"
    record(RecordConfig(episodes=2, resolution=64, out=str(out), commit_every=2))
    return str(out)


def policy_run(dataset, out, steps, **changes):
    c = policy_stage.PolicyStageConfig.tiny()
    return dataclasses.replace(
        c,
        sources=[dataset],
        out=str(out),
        steps=steps,
        batch_size=1,
        grad_accum=2,
        num_rollouts=2,
        save_every=2,
        log_every=1,
        **changes,
    )


def test_policy_resume_is_exact(dataset, tmp_path):
    straight = policy_stage.train(policy_run(dataset, tmp_path / "a", 4))
    policy_stage.train(policy_run(dataset, tmp_path / "b", 2))  # "killed" after step 2 ...
    resumed = policy_stage.train(policy_run(dataset, tmp_path / "b", 4, resume=True))  # ... and resumed
    a, b = load_file(straight / "model.safetensors"), load_file(resumed / "model.safetensors")
    assert a.keys() == b.keys() and any(k.startswith("dit.") for k in a)
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0, msg=k)
    sa = torch.load(tmp_path / "a" / "checkpoints" / "step-0000004" / "training_state.pt", weights_only=True)
    sb = torch.load(tmp_path / "b" / "checkpoints" / "step-0000004" / "training_state.pt", weights_only=True)
    assert sa["scheduler"] == sb["scheduler"]
    for i, state in sa["optimizer"]["state"].items():
        assert torch.equal(state["exp_avg_sq"], sb["optimizer"]["state"][i]["exp_avg_sq"])
    logs = [json.loads(line) for line in (tmp_path / "a" / "metrics.jsonl").open()]
    assert [r["step"] for r in logs] == [1, 2, 3, 4] and all(np.isfinite(r["loss"]) for r in logs)
    # the checkpoint holds the trained parts only (DiT, DeltaWorld, gate, statistics), never the frozen backbone
    ckpt = load_file(tmp_path / "a" / "checkpoints" / "step-0000004" / "model.safetensors")
    assert ckpt.keys() == a.keys() and not any(k.startswith(("backbone.", "tokenizer.")) for k in ckpt)
    # the statistics are the dataset's, in LeRobot's processor files
    stats = DeltaWAM.from_pretrained(straight).normalizer.stats()
    from deltawam.data.samples import policy_stats

    expected = policy_stats(dataset)
    assert np.allclose(stats["action"]["max"], expected["action"]["max"])
    assert np.allclose(stats["observation.state"]["mean"], expected["observation.state"]["mean"])


def test_wrong_data_says_what_to_change(dataset, tmp_path):
    run = policy_run(dataset, tmp_path / "x", 1)
    with pytest.raises(ValueError, match="cameras"):
        policy_stage.train(dataclasses.replace(run, model=dataclasses.replace(run.model, cameras=("front",))))
    with pytest.raises(ValueError, match="--sources"):
        policy_stage.train(dataclasses.replace(run, sources=[]))


@pytest.mark.slow
def test_both_stages_then_the_policy_acts_in_the_built_in_task(dataset, tmp_path, monkeypatch):
    import deltawam_envs  # noqa: F401  (registers the environments)
    import gymnasium as gym

    w = dataclasses.replace(
        world_stage.WorldStageConfig.tiny(),
        sources=[dataset],
        out=str(tmp_path / "world"),
        steps=2,
        batch_size=2,
        save_every=2,
        log_every=1,
    )
    world = world_stage.train(w)
    assert (world / "pipeline.json").is_file() and (tmp_path / "world" / "tokenizer" / "model.safetensors").is_file()
    trained_world = load_file(world / "model.safetensors")

    folder = policy_stage.train(policy_run(dataset, tmp_path / "policy", 2, world=str(world)))
    saved = json.loads((folder / "config.json").read_text())
    assert saved["tokenizer"] == str(tmp_path / "world" / "tokenizer")  # stage 2 read the tokenizer stage 1 saved
    assert saved["text"]["model"] == "tiny-random-t5"  # not this machine's cache path
    # the checkpoint is self-contained: it loads with stage 1's folder gone
    moved = tmp_path / "elsewhere" / "policy"
    shutil.copytree(folder, moved)
    shutil.rmtree(tmp_path / "world")
    model = DeltaWAM.from_pretrained(moved)
    for k, v in trained_world.items():  # stage 2 kept stage 1's DeltaWorld exactly (frozen)
        assert torch.equal(model.world.state_dict()[k], v), k

    policy = OnlinePolicy(model)
    queried = []
    real = online.query_all  # every query goes through it, batched or alone
    monkeypatch.setattr(online, "query_all", lambda ps: queried.append(policy.steps - 1) or real(ps))
    env = gym.make("deltawam_envs/PickPlace-v0", resolution=model.config.resolution, max_steps=17)
    obs, _ = env.reset(seed=0)
    policy.reset(obs["instruction"])
    done, steps = False, 0
    while not done:
        action = policy.act(obs)
        assert action.shape == (7,) and np.isfinite(action).all()
        assert env.action_space.contains(action.astype(env.action_space.dtype))
        assert action[6] in (-1.0, 1.0)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        steps += 1
    env.close()
    assert steps == 17 and queried == [0, 8, 16]


def test_policy_trains_from_the_frame_cache_as_from_frames(dataset, tmp_path):
    frames = policy_stage.train(policy_run(dataset, tmp_path / "frames", 1, cache_dtype="float32"))
    cached = policy_stage.train(
        policy_run(dataset, tmp_path / "cached", 1, cache=str(tmp_path / "cache"), cache_dtype="float32")
    )
    assert len(list((tmp_path / "cache").glob("*/index.json"))) == 1
    logs = [json.loads((tmp_path / name / "metrics.jsonl").read_text()) for name in ("frames", "cached")]
    assert logs[0]["loss"] == pytest.approx(logs[1]["loss"], rel=1e-3)
    assert logs[0]["oracle_mse"] == pytest.approx(logs[1]["oracle_mse"], rel=1e-3)
    a, b = load_file(frames / "model.safetensors"), load_file(cached / "model.safetensors")
    assert all(torch.allclose(a[k], b[k], atol=1e-4) for k in a)
