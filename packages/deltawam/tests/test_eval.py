"""`deltawam eval`: a tiny random-weight checkpoint (A's save_pretrained) through deltawam_envs' runner, on the
built-in task and on LIBERO; task selection for the protocols, ablation flags, per-episode seeding, resume."""

import dataclasses
import json
import pickle
import re

import numpy as np
import pytest
import torch
from deltawam import cli
from deltawam.configuration_deltawam import WAMConfig
from deltawam.evaluate import CheckpointPolicy, EvalConfig, _default_out_dir, evaluate, task_names
from deltawam.modeling_deltawam import DeltaWAM


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.set_num_threads(1)  # a shared CPU: threads only fight
    model = DeltaWAM(WAMConfig.tiny())  # agentview + eye_in_hand, 9-d state, 7-d actions, 20 Hz, 64 px
    model.set_stats({"observation.state": {"mean": [0.0] * 9, "std": [1.0] * 9},
                     "action": {"min": [-1.0] * 7, "max": [1.0] * 7}})  # fmt: skip
    return str(model.save_pretrained(tmp_path_factory.mktemp("ckpt") / "model"))


def test_protocol_options_choose_the_tasks():
    assert task_names(EvalConfig(suite=("libero_spatial",))) == ["libero_spatial"]
    assert task_names(EvalConfig(suite=("libero_goal",), task=("0", "3"))) == ["libero_goal:0", "libero_goal:3"]
    assert task_names(EvalConfig(suite=("all",), pro="task")) == [
        "libero_spatial_task", "libero_object_task", "libero_goal_task", "libero_10_task"]  # fmt: skip
    assert task_names(EvalConfig(suite=("libero_10",), pro="position")) == ["libero_10_swap"]
    assert task_names(EvalConfig(plus="camera")) == ["libero_plus:camera"]
    assert task_names(EvalConfig(env="builtin")) == ["builtin"]
    with pytest.raises(ValueError, match="LIBERO-Pro perturbs"):
        task_names(EvalConfig(suite=("libero_90",), pro="task"))
    with pytest.raises(ValueError, match="cannot be combined"):
        task_names(EvalConfig(pro="task", plus="light"))
    with pytest.raises(ValueError, match="--perturbation with --env builtin"):
        task_names(EvalConfig(env="builtin", pro="object"))


def test_the_default_run_folder_names_the_futures_sampled_per_query():
    """Runs with other futures per query go to their own folders (a resumed folder refuses other settings)."""
    one, eight = {"futures": 1, "conditioning": "delta_tokens", "future_steps": 6}, {"futures": 8}
    assert _default_out_dir(EvalConfig(env="builtin"), ["builtin"], one) == "runs/eval/builtin-builtin-delta_tokens-f6"
    assert _default_out_dir(EvalConfig(env="builtin"), ["builtin"], {**one, **eight}).endswith("-f6-k8")
    assert _default_out_dir(EvalConfig(env="builtin", futures=4), ["builtin"], one).endswith("-f6-k4")


def test_ablation_flags_reach_the_model_and_bad_ones_fail_early(checkpoint, tmp_path):
    ablated = CheckpointPolicy(checkpoint, conditioning="current_dino", future_steps=0, device="cpu").policy
    assert ablated.model.config.conditioning == "current_dino" and not ablated.model.uses_future
    two = CheckpointPolicy(checkpoint, future_steps=2, device="cpu").policy
    assert two.model.config.future_steps == 2 and two.model.uses_future
    every_step = CheckpointPolicy(checkpoint, execute=1, device="cpu").policy
    assert every_step.model.config.execute == 1
    base = dict(checkpoint=checkpoint, env="builtin", trials=1, workers=0, device="cpu", out_dir=str(tmp_path))
    with pytest.raises(ValueError, match="needs a policy trained with it"):
        evaluate(EvalConfig(**base, conditioning="decoded_future_dino"))
    with pytest.raises(ValueError, match="0..6"):
        evaluate(EvalConfig(**base, future_steps=7))
    with pytest.raises(ValueError, match="> the checkpoint's horizon"):
        evaluate(EvalConfig(**base, execute=99))
    with pytest.raises(ValueError, match="--execute must be >= 1"):
        EvalConfig(**base, execute=0)
    with pytest.raises(ValueError, match="--checkpoint is required"):
        evaluate(EvalConfig(env="builtin"))


def test_sampling_noise_is_fixed_by_the_episode_not_the_worker(checkpoint):
    rng = np.random.default_rng(0)
    obs = {v: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for v in ("agentview", "eye_in_hand")}
    obs |= {"state": rng.normal(size=9).astype(np.float32), "instruction": "put the yellow block on the red pad"}
    a, b = CheckpointPolicy(checkpoint, device="cpu"), CheckpointPolicy(checkpoint, device="cpu")
    b.reset("warm up another episode first")  # a worker that ran another episode before
    b.act(obs)
    for p in (a, b):
        p.reset(obs["instruction"])
    first = a.act(obs)
    np.testing.assert_array_equal(first, b.act(obs))
    other = dict(obs, state=obs["state"] + 1.0)
    a.reset(obs["instruction"])
    assert not np.array_equal(a.act(other), first)  # another episode start, other noise (and another state)
    assert first.shape == (7,) and np.all(np.abs(first[:6]) <= 1.0) and abs(first[6]) == 1.0


def test_lanes_asked_together_act_as_one_policy_per_episode(checkpoint):
    """`deltawam eval --workers N` holds one model: each worker's episode is a lane, the lanes that ask are answered in
    one batched call, and each acts as its own policy asked alone would (the noise fixed by its episode)."""
    rng = np.random.default_rng(1)

    def observation(instruction):
        obs = {v: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for v in ("agentview", "eye_in_hand")}
        return obs | {"state": rng.normal(size=9).astype(np.float32), "instruction": instruction}

    instructions = ("put the yellow block on the red pad", "put the blue block on the green pad")
    steps = [[observation(i) for i in instructions] for _ in range(12)]  # past one query (execute 8)
    lanes = CheckpointPolicy(checkpoint, device="cpu")
    for lane, instruction in enumerate(instructions):
        lanes.reset_lane(lane, instruction)
    together = [lanes.act_lanes([0, 1], step) for step in steps]
    for lane, instruction in enumerate(instructions):
        alone = CheckpointPolicy(checkpoint, device="cpu")
        alone.reset(instruction)
        for t, step in enumerate(steps):
            np.testing.assert_allclose(alone.act(step[lane]), together[t][lane], atol=1e-4, rtol=0)
    assert lanes._lanes[0].policy.model is lanes._lanes[1].policy.model  # one model for every lane


def test_what_travels_to_a_worker_is_the_settings_not_the_model(checkpoint):
    policy = CheckpointPolicy(checkpoint, conditioning="current_dino", future_steps=3, device="cpu", seed=5)
    assert policy.policy is not None  # loaded here
    copy = pickle.loads(pickle.dumps(policy))  # what a spawned evaluation worker receives
    assert copy._lanes == {} and (copy.checkpoint, copy.runtime, copy.seed) == (
        checkpoint, {"conditioning": "current_dino", "future_steps": 3}, 5)  # fmt: skip
    assert copy.policy.model.config.future_steps == 3  # and loads itself there


def test_builtin_eval_then_resumes_and_refuses_another_policy(checkpoint, tmp_path, capsys):
    out = tmp_path / "builtin"
    summary = evaluate(EvalConfig(checkpoint=checkpoint, env="builtin", trials=2, seeds=(0,), workers=0,
                                  max_steps=12, device="cpu", out_dir=str(out)))  # fmt: skip
    task = summary["tasks"]["builtin:pick_place"]
    assert task["episodes"] == 2 and task["errors"] == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["status"] for r in records] == ["ok", "ok"], records
    assert all(1 <= r["steps"] <= 12 for r in records)
    assert (out / "summary.md").read_text().startswith("| task |") and (out / "summary.json").is_file()
    assert any(p.suffix == ".mp4" and p.stat().st_size > 0 for p in (out / "videos").iterdir())
    run = json.loads((out / "deltawam_eval.json").read_text())
    assert run["model_config"]["cameras"] == ["agentview", "eye_in_hand"] and len(run["sha256"]) == 64
    # the same command through the CLI resumes: both episodes are already there
    argv = ["eval", "--checkpoint", checkpoint, "--env", "builtin", "--trials", "2", "--seeds", "0", "--workers", "0",
            "--max-steps", "12", "--device", "cpu", "--out-dir", str(out)]  # fmt: skip
    cli.main(argv)
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2
    assert cli.main([*argv, "--future-steps", "2"]) == 1  # an ablation needs its own folder
    assert re.search("another policy.*future_steps: 6 -> 2", capsys.readouterr().err)
    assert cli.main([*argv, "--flow-steps", "2", "--ensemble", "False"]) == 1  # as does every way of acting
    assert re.search(r"another policy.*flow_steps: \d+ -> 2, ensemble: True -> False", capsys.readouterr().err)
    for name in ("flow_steps", "ensemble", "ensemble_decay", "futures"):  # a folder from before they were recorded
        run.pop(name)
    (out / "deltawam_eval.json").write_text(json.dumps(run))
    assert cli.main(argv) in (0, None) and len((out / "episodes.jsonl").read_text().splitlines()) == 2


def test_shards_through_the_cli_merge_into_one_folder(checkpoint, tmp_path, capsys):
    argv = ["eval", "--checkpoint", checkpoint, "--env", "builtin", "--trials", "2", "--seeds", "0", "--workers", "0",
            "--max-steps", "6", "--device", "cpu", "--videos-per-task", "0"]  # fmt: skip
    for k in (1, 2):
        assert cli.main([*argv, "--shard", f"{k}/2", "--out-dir", str(tmp_path / f"s{k}")]) == 0
        assert len((tmp_path / f"s{k}" / "episodes.jsonl").read_text().splitlines()) == 1
    assert cli.main(["eval", "merge", str(tmp_path / "s1"), str(tmp_path / "s2"), "--out", str(tmp_path / "m")]) == 0
    keys = {json.loads(line)["key"] for line in (tmp_path / "m" / "episodes.jsonl").read_text().splitlines()}
    assert len(keys) == 2 and json.loads((tmp_path / "m" / "summary.json").read_text())["suites"]["builtin"]
    assert json.loads((tmp_path / "m" / "deltawam_eval.json").read_text())["merged_from"] == [
        str(tmp_path / "s1"), str(tmp_path / "s2")]  # fmt: skip
    capsys.readouterr()
    assert cli.main([*argv, "--shard", "0/2", "--out-dir", str(tmp_path / "bad")]) == 2
    assert "1 <= K <= N" in capsys.readouterr().err


def test_an_object_state_policy_runs_with_object_state_and_says_so_without(tmp_path):
    from deltawam_envs.pickplace import OBJECT_STATE

    s = 9 + len(OBJECT_STATE)
    model = DeltaWAM(dataclasses.replace(WAMConfig.tiny(), state_dim=s))
    model.set_stats({"observation.state": {"mean": [0.0] * s, "std": [1.0] * s},
                     "action": {"min": [-1.0] * 7, "max": [1.0] * 7}})  # fmt: skip
    ckpt = str(model.save_pretrained(tmp_path / "model"))
    base = dict(checkpoint=ckpt, env="builtin", trials=1, seeds=(0,), workers=0, max_steps=3, device="cpu")
    with pytest.raises(ValueError, match=f"state_dim is {s}, the simulator's is 9.*add --object-state"):
        evaluate(EvalConfig(**base, out_dir=str(tmp_path / "plain")))
    summary = evaluate(EvalConfig(**base, object_state=True, out_dir=str(tmp_path / "object")))
    assert summary["tasks"]["builtin:pick_place"]["errors"] == 0
    with pytest.raises(ValueError, match="built-in task's"):
        evaluate(EvalConfig(**base | {"env": "libero"}, object_state=True, out_dir=str(tmp_path / "libero")))


@pytest.mark.slow
def test_libero_eval_one_short_trial(checkpoint, tmp_path):
    summary = evaluate(EvalConfig(checkpoint=checkpoint, env="libero", suite=("libero_spatial",), task=("0",),
                                  trials=1, seeds=(7,), workers=0, max_steps=3, videos_per_task=0, device="cpu",
                                  conditioning="current_dino", out_dir=str(tmp_path)))  # fmt: skip
    row = summary["tasks"]["libero_spatial:0"]
    assert row["episodes"] == 1 and row["errors"] == 0 and "black bowl" in row["instruction"]
    (record,) = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert record["status"] == "ok" and record["steps"] == 3 and record["success"] is False
    assert summary["suites"]["libero_spatial"]["episodes"] == 1
