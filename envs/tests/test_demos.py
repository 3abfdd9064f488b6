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


def test_dart_noise_executes_a_perturbed_action_and_records_the_experts_own():
    from deltawam_envs.base import EnvConfig
    from deltawam_envs.demos import rollout
    from deltawam_envs.expert import PickPlaceExpert
    from deltawam_envs.pickplace import PickPlaceEnv

    class Recording(PickPlaceEnv):
        def step(self, action):
            self.executed.append(np.array(action))
            return super().step(action)

    env = Recording(EnvConfig(resolution=32))
    try:
        env.executed = []
        clean = rollout(env, PickPlaceExpert(), {"seed": 3})
        np.testing.assert_array_equal(np.array(env.executed), clean.actions)
        env.executed = []
        noisy = rollout(env, PickPlaceExpert(), {"seed": 3}, noise=0.3, rng=np.random.default_rng(0))
        executed = np.array(env.executed)
        assert noisy.success and len(noisy) > len(clean)  # the expert corrects the noise, which costs steps
        arm = np.abs(executed[:, :6] - noisy.actions[:, :6])
        assert arm[:, [0, 1, 2, 5]].mean() > 0.1 and (np.abs(executed[:, :6]) <= 1).all()  # perturbed, in range
        np.testing.assert_array_equal(executed[:, 6], noisy.actions[:, 6])  # the gripper never is
        with pytest.raises(ValueError, match="standard deviation"):
            rollout(env, PickPlaceExpert(), {"seed": 3}, noise=-0.1)
    finally:
        env.close()


def test_an_expert_that_never_turns_the_gripper_still_succeeds():
    for noise in (0.0, 0.3):
        episodes = list(expert_episodes(2, resolution=32, seed=40, turn=False, noise=noise))
        assert len(episodes) == 2 and all(ep.success for ep in episodes)
        for ep in episodes:
            assert not ep.actions[:, 5].any()  # no yaw command, ever
            axis_angle = np.array([obs["state"][3:6] for obs in ep.observations])
            if not noise:  # (the noise itself turns the gripper, and the expert leaves it turned)
                assert np.abs(axis_angle - axis_angle[0]).max() < 0.01  # (contacts nudge it by ~2 mrad)


def test_every_package_name_is_what_it_says_even_after_its_modules_are_imported():
    """The package's names are imported on first use; one named like a submodule would turn into that module as soon
    as anything imported it (the demo's evaluation once did)."""
    import importlib
    import pkgutil
    import types

    import deltawam_envs

    for m in pkgutil.iter_modules(deltawam_envs.__path__):
        if m.name not in ("__main__", "libero_env", "libero_plus", "bench"):  # LIBERO's, and the benchmark CLI's
            importlib.import_module(f"deltawam_envs.{m.name}")
    for name in deltawam_envs.__all__:
        assert not isinstance(getattr(deltawam_envs, name), types.ModuleType), name
