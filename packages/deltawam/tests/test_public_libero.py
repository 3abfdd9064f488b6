"""Data as users have it: a dataset in the public LIBERO layout (cameras `image` / `wrist_image`, 8-d state, 10 fps)
trains both stages as it is, its policy runs in LIBERO under `deltawam eval`, and LeRobot's LIBERO env finds the
initial states deltawam-envs writes for it."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch
from deltawam.configuration_deltawam import WAMConfig
from deltawam.data.samples import match_dataset, open_metadata
from deltawam.data.synthetic import write_public_libero_layout
from deltawam.evaluate import CheckpointPolicy, EvalConfig, check_widths, evaluate, view_map
from deltawam.train import policy as policy_stage
from deltawam.train import world as world_stage


@pytest.fixture(scope="module")
def public(tmp_path_factory):
    return write_public_libero_layout(tmp_path_factory.mktemp("public") / "libero", episodes=2, length=24)


def test_the_fixture_has_the_public_layout(public):
    info = json.loads((public / "meta" / "info.json").read_text())
    assert info["fps"] == 10 and info["codebase_version"] == "v3.0"
    features = info["features"]
    for cam in ("image", "wrist_image"):
        assert features[f"observation.images.{cam}"]["dtype"] == "video"
        assert features[f"observation.images.{cam}"]["shape"] == [256, 256, 3]
    assert features["observation.state"]["shape"] == [8] and features["observation.state"]["dtype"] == "float32"
    assert features["action"]["shape"] == [7] and features["action"]["names"][-1] == "gripper"


def test_the_model_follows_the_dataset(public):
    fitted = match_dataset(WAMConfig.tiny(), open_metadata(public))
    assert fitted.cameras == ("image", "wrist_image") and fitted.state_dim == 8 and fitted.action_dim == 7
    assert (fitted.fps, fitted.stride) == (10.0, 1) and fitted.dt == pytest.approx(WAMConfig.tiny().dt)
    assert WAMConfig.tiny().at_fps(30).stride == 3
    with pytest.raises(ValueError, match="not a whole number"):
        WAMConfig.tiny().at_fps(15)


def test_checkpoint_names_and_widths_map_onto_the_simulator():
    assert view_map(("image", "wrist_image"), {}) == {"image": "agentview", "wrist_image": "eye_in_hand"}
    assert view_map(("front", "agentview"), {"front": "eye_in_hand"}) == {"front": "eye_in_hand",
                                                                          "agentview": "agentview"}  # fmt: skip
    with pytest.raises(ValueError, match="--camera-map front agentview"):
        view_map(("front",), {})
    assert check_widths({"state_dim": 8, "action_dim": 7}, False) == 8
    assert check_widths({"state_dim": 9, "action_dim": 7}, False) == 9
    with pytest.raises(ValueError, match="state_dim is 5"):
        check_widths({"state_dim": 5, "action_dim": 7}, False)
    with pytest.raises(ValueError, match="add --object-state"):
        check_widths({"state_dim": 23, "action_dim": 7}, False)
    policy = CheckpointPolicy("unused", views={"image": "agentview"}, state_dim=8)
    obs = {"agentview": np.zeros((4, 4, 3), np.uint8), "state": np.arange(9.0), "instruction": "x"}
    adapted = policy.adapt(obs)
    assert adapted["image"] is obs["agentview"] and adapted["state"].tolist() == list(range(8))


@pytest.mark.slow
def test_both_stages_on_the_public_layout_then_one_libero_episode(public, tmp_path):
    torch.set_num_threads(2)
    w = dataclasses.replace(world_stage.WorldStageConfig.tiny(), sources=[str(public)], out=str(tmp_path / "world"),
                            steps=1, batch_size=2, save_every=1, log_every=1, num_workers=0)  # fmt: skip
    world = world_stage.train(w)
    run = dataclasses.replace(policy_stage.PolicyStageConfig.tiny(), sources=[str(public)], world=str(world),
                              out=str(tmp_path / "policy"), steps=1, save_every=1, log_every=1,
                              num_workers=0)  # fmt: skip
    folder = policy_stage.train(run)
    saved = json.loads((folder / "config.json").read_text())
    assert saved["cameras"] == ["image", "wrist_image"] and saved["state_dim"] == 8
    assert (saved["fps"], saved["stride"]) == (10.0, 1)

    summary = evaluate(EvalConfig(checkpoint=str(folder), env="libero", suite=("libero_spatial",), task=("0",),
                                  trials=1, max_steps=4, workers=0, device="cpu", videos_per_task=0,
                                  out_dir=str(tmp_path / "eval")))  # fmt: skip
    row = summary["tasks"]["libero_spatial:0"]
    assert row["episodes"] == 1 and row["errors"] == 0


def test_lerobots_libero_env_loads_the_initial_states_we_write(tmp_path, monkeypatch):
    from deltawam_envs import libero_setup
    from deltawam_envs.libero_suites import suite_tasks

    monkeypatch.setattr(libero_setup, "CONFIG_DIR", tmp_path / "cache")
    folder = libero_setup.write_lerobot_init_states(tmp_path / "libero-config")
    monkeypatch.setenv("LIBERO_CONFIG_PATH", str(folder))
    from lerobot.envs.libero import get_task_init_states
    from libero.libero import benchmark

    for suite, i in (("libero_spatial", 0), ("libero_10", 3)):
        theirs = get_task_init_states(benchmark.get_benchmark_dict()[suite](), i)
        ours = suite_tasks(suite)[i].init_states()
        assert isinstance(theirs, np.ndarray) and theirs.shape == ours.shape and theirs.shape[0] == 50
        np.testing.assert_array_equal(theirs, ours)
    assert os.path.islink(next((tmp_path / "cache").rglob("*.npz")))  # deltawam-envs' own files stay readable there
