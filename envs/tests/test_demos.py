import numpy as np
import pytest
from deltawam_envs.demos import HDF5Replay, expert_episodes, write_hdf5


def test_expert_episodes_write_and_replay_at_another_resolution(tmp_path):
    episodes = list(expert_episodes(3, resolution=32, seed=20))
    assert all(ep.success for ep in episodes)
    obs, action, instruction = next(iter(episodes[0]))
    assert obs["agentview"].shape == (32, 32, 3) and action.shape == (7,) and "block" in instruction
    broken = episodes[1]
    broken.actions = broken.actions.copy()
    broken.actions[:, 6] = -1.0  # never closes the gripper: cannot succeed
    path = write_hdf5(tmp_path / "demos.hdf5", episodes)
    replay = HDF5Replay(path, resolution=48)
    with pytest.warns(UserWarning, match="demo_1"):
        replayed = list(replay)
    assert [name for name, _ in replay.failed] == ["demo_1"]
    assert len(replayed) == 2
    for ep, orig in zip(replayed, (episodes[0], episodes[2]), strict=True):
        assert ep.instruction == orig.instruction and len(ep) == len(orig)
        np.testing.assert_array_equal(ep.actions, orig.actions)
        triples = list(ep)
        assert triples[0][0]["eye_in_hand"].shape == (48, 48, 3) and triples[-1][2] == orig.instruction
        np.testing.assert_allclose(ep.observations[-1]["state"], orig.observations[-1]["state"], atol=1e-3)
