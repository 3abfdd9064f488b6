import subprocess
import sys

import numpy as np
import pytest
from deltawam_envs.base import EnvConfig
from deltawam_envs.convention import ActionError
from deltawam_envs.expert import PickPlaceExpert
from deltawam_envs.perturb import FAMILIES, Perturbation
from deltawam_envs.pickplace import OBJECT_STATE, PickPlaceEnv
from deltawam_envs.pickplace_scene import BLOCK_HALF, PAD_COLORS
from deltawam_envs.policies import RandomPolicy
from deltawam_envs.registry import resolve_tasks


@pytest.fixture(scope="module")
def env():
    e = PickPlaceEnv(EnvConfig(resolution=64))
    yield e
    e.close()


def test_expert_succeeds_in_at_least_95_percent_of_50_episodes(env):
    expert, successes, lengths = PickPlaceExpert(), 0, []
    expert.bind(env)
    for seed in range(50):
        obs, _ = env.reset(seed=1000 + seed)
        expert.reset(obs["instruction"])
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(expert.act(obs))
        successes += info["success"]
        lengths.append(env.steps)
    assert successes >= 48, f"expert succeeded in {successes}/50"
    assert np.mean(lengths) < 0.6 * env.max_steps  # it finishes well inside the episode limit


def test_observation_convention_and_per_episode_layout(env):
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs["agentview"].shape == obs["eye_in_hand"].shape == (64, 64, 3)
    assert obs["agentview"].dtype == np.uint8 and obs["state"].shape == (9,)
    target = list(PAD_COLORS)[env.layout.target]
    assert target in obs["instruction"] and "block" in obs["instruction"]
    np.testing.assert_allclose(obs["state"][:3], env.tcp_pos(), atol=1e-6)
    assert obs["state"][8] == pytest.approx(obs["state"][6] - obs["state"][7])
    layout, block = env.layout.pads.copy(), env.block_pos()
    env.reset(seed=3)
    np.testing.assert_array_equal(env.layout.pads, layout)  # same seed, same episode
    np.testing.assert_allclose(env.block_pos(), block, atol=1e-9)
    env.reset(seed=4)
    assert not np.allclose(env.layout.pads, layout)
    assert not np.allclose(env.block_pos(), block)


def test_object_state_is_the_true_block_pose_and_target_appended_to_the_state(env):
    privileged = PickPlaceEnv(EnvConfig(resolution=32, object_state=True))
    try:
        obs, _ = privileged.reset(seed=3)
        plain, _ = env.reset(seed=3)
        assert privileged.observation_space.contains(obs) and obs["state"].shape == (9 + len(OBJECT_STATE),)
        assert PickPlaceEnv.state_width(True) == 9 + len(OBJECT_STATE) and PickPlaceEnv.state_width() == 9
        np.testing.assert_allclose(obs["state"][:9], plain["state"], atol=1e-6)  # the same episode, state first
        named = dict(zip(OBJECT_STATE, obs["state"][9:], strict=True))
        block, target, tcp = privileged.block_pos(), privileged.target_xy(), privileged.tcp_pos()
        yaw4 = 4 * privileged.block_yaw()
        assert named["block_z"] == pytest.approx(block[2], abs=1e-6)
        assert named["block_sin_4yaw"] == pytest.approx(np.sin(yaw4), abs=1e-6)
        assert (named["target_x"], named["target_y"]) == pytest.approx(tuple(target), abs=1e-6)
        for _ in range(3):  # move and turn the hand: the relative values follow it, the absolute ones do not
            obs, *_ = privileged.step([1, 0, 0, 0, 0, 1, -1])
        named = dict(zip(OBJECT_STATE, obs["state"][9:], strict=True))
        tcp = privileged.tcp_pos()
        np.testing.assert_allclose(obs["state"][:3], tcp, atol=1e-6)
        np.testing.assert_allclose([named[f"block_to_tcp_{a}"] for a in "xyz"], block - tcp, atol=1e-5)
        np.testing.assert_allclose([named["target_to_tcp_x"], named["target_to_tcp_y"]], target - tcp[:2], atol=1e-5)
        rel4 = 4 * (privileged.block_yaw() - privileged.hand_yaw())
        assert privileged.hand_yaw() > 0.5  # it turned
        assert (named["block_to_hand_sin_4yaw"], named["block_to_hand_cos_4yaw"]) == pytest.approx(
            (np.sin(rel4), np.cos(rel4)), abs=1e-5)  # fmt: skip
        assert named["block_sin_4yaw"] == pytest.approx(np.sin(yaw4), abs=1e-4)
    finally:
        privileged.close()


def test_gripper_sign_and_success_predicate(env):
    obs, _ = env.reset(seed=5)
    for _ in range(4):
        obs, *_ = env.step([0, 0, 0, 0, 0, 0, 1.0])  # +1 closes
    closed = obs["state"][8]
    for _ in range(4):
        obs, *_ = env.step([0, 0, 0, 0, 0, 0, -1.0])  # -1 opens
    assert obs["state"][8] > closed + 0.05
    wrong = (env.layout.target + 1) % 3
    for pad, expected in ((wrong, False), (env.layout.target, True)):
        q = env.data.qpos
        q[env._block_q : env._block_q + 3] = [*env.layout.pads[pad], BLOCK_HALF]
        env.data.qvel[:] = 0
        _, reward, terminated, _, info = env.step([0, 0, 1, 0, 0, 0, -1])
        assert info["success"] is expected and terminated is expected and reward == float(expected)


def test_the_outcome_names_how_the_episode_ended(env):
    expert = PickPlaceExpert()
    expert.bind(env)
    obs, _ = env.reset(seed=11)
    expert.reset(obs["instruction"])
    start = env.block_pos()[:2]  # clear of every pad
    assert env.outcome() == "never lifted"
    seen = []
    for _ in range(env.max_steps):
        obs, _, terminated, truncated, _ = env.step(expert.act(obs))
        seen.append(env.outcome())
        if terminated or truncated:
            break
    assert seen[-1] == "success" and "wrong pad" not in seen  # carried, brought over the pad, placed and released
    assert 0 < seen.index("held elsewhere") < seen.index("held over the target") < seen.index("success")

    def place(xy, height, steps=1):
        env.data.qpos[env._block_q : env._block_q + 3] = [*xy, height]
        env.data.qvel[:] = 0
        for _ in range(steps):
            env.step([0, 0, 0, 0, 0, 0, -1])

    env.reset(seed=11)
    place(env.layout.pads[(env.layout.target + 1) % 3], BLOCK_HALF)
    assert env.outcome() == "wrong pad" and not env._success()
    env.reset(seed=11)
    place(start, BLOCK_HALF)
    assert env.outcome() == "never lifted"  # pushed along the table is not lifted
    place(start, BLOCK_HALF + 0.1, steps=10)  # let go in the air: it falls where no pad is
    assert env.block_pos()[2] < BLOCK_HALF + 0.005 and env.outcome() == "dropped off the pads"
    env.reset(seed=11)
    assert env.outcome() == "never lifted"  # a reset forgets the lift


def test_random_policy_does_not_succeed(env):
    policy = RandomPolicy(seed=0)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(40):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            assert not info["success"]


def test_bad_actions_fail_clearly_and_large_ones_are_clipped(env):
    env.reset(seed=0)
    with pytest.raises(ActionError, match=r"shape \(7,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ActionError, match="NaN"):
        env.step([0, 0, np.nan, 0, 0, 0, 1])
    z0 = env.tcp_pos()[2]
    env.step([0, 0, 50.0, 0, 0, 0, -1])
    assert 0.005 < env.tcp_pos()[2] - z0 <= 0.0301  # at most one full step (3 cm), not 50 of them


def test_episode_truncates_at_the_limit():
    e = PickPlaceEnv(EnvConfig(resolution=32, max_steps=5))
    e.reset(seed=0)
    flags = [e.step([0, 0, 0, 0, 0, 0, -1])[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    e.close()


@pytest.mark.parametrize("family", ["camera", "lighting", "robot_init"])
def test_perturbation_families_scale_with_severity(family):
    def first(severity):
        e = PickPlaceEnv(EnvConfig(resolution=64, perturbation=Perturbation(family, severity)))
        obs, _ = e.reset(seed=11)
        out = obs["agentview"].astype(float), obs["eye_in_hand"].astype(float), e.tcp_pos()
        e.close()
        return out

    clean, mild, strong, again = first(0.0), first(0.3), first(1.0), first(1.0)
    np.testing.assert_array_equal(strong[0], again[0])  # reproducible per seed
    if family == "robot_init":
        d_mild, d_strong = (np.linalg.norm(x[2] - clean[2]) for x in (mild, strong))
    else:
        d_mild, d_strong = (np.abs(x[0] - clean[0]).mean() for x in (mild, strong))
    assert 0 < d_mild < d_strong
    if family == "camera":
        np.testing.assert_array_equal(strong[1], clean[1])  # only the agentview camera moves
    with pytest.raises(ValueError, match="valid: camera, lighting, robot_init"):
        Perturbation("fog")


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match="libero_spatial.*libero_object"):
        resolve_tasks("libero_spatil")
    with pytest.raises(ValueError, match="valid: pick_place"):
        resolve_tasks("builtin:stack")
    assert [t.key for t in resolve_tasks(["builtin"])] == ["builtin:pick_place"]


def test_missing_gl_backend_names_the_backends_to_try():
    code = "from deltawam_envs.pickplace import PickPlaceEnv; PickPlaceEnv().reset(seed=0)"
    env = {"MUJOCO_GL": "glfw", "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "GLBackendError" in r.stderr and "MUJOCO_GL=egl" in r.stderr and "osmesa" in r.stderr


def test_gymnasium_make_and_env_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("deltawam_envs/PickPlace-v0", resolution=32, render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["agentview"].shape == (32, 32, 3) and env.render().shape == (32, 64, 3)
    env.close()


def test_segmentation_labels_each_object_and_the_table_point_inverts_the_camera():
    from deltawam_envs.pickplace import SEGMENTS

    env = PickPlaceEnv(EnvConfig(resolution=96))
    try:
        obs, _ = env.reset(seed=3)
        seg = env.segment("agentview")
        assert seg.shape == obs["agentview"].shape[:2] and seg.dtype == np.uint8
        assert set(np.unique(seg)) <= set(range(len(SEGMENTS)))
        block = seg == SEGMENTS.index("block")
        assert block.sum() > 10
        # the labelled block pixels are the yellow ones of the image, and their centre casts onto the block
        assert obs["agentview"][block].astype(int)[:, 2].mean() < 80 < obs["agentview"][block].astype(int)[:, 0].mean()
        v, u = np.nonzero(block)
        point = env.table_point("agentview", np.array([u.mean() + 0.5, v.mean() + 0.5]), env.block_pos()[2])
        assert np.linalg.norm(point[:2] - env.block_pos()[:2]) < 0.01
        for i, colour in enumerate(PAD_COLORS):
            v, u = np.nonzero(seg == SEGMENTS.index(f"pad_{colour}"))
            point = env.table_point("agentview", np.array([u.mean() + 0.5, v.mean() + 0.5]), 0.0005)
            assert np.linalg.norm(point[:2] - env.layout.pads[i]) < 0.015, colour
        assert (env.segment("eye_in_hand") == SEGMENTS.index("gripper")).any()  # the fingers are in the wrist view
    finally:
        env.close()


def test_the_exploring_expert_mixes_random_segments_into_the_expert_and_keeps_every_episode():
    from deltawam_envs import ExploringExpert, exploring_episodes

    env = PickPlaceEnv(EnvConfig(resolution=32))
    try:
        obs, _ = env.reset(seed=5)
        expert, explorer = PickPlaceExpert(), ExploringExpert(random_prob=0.2, seed=1)
        for p in (expert, explorer):
            p.bind(env)
            p.reset(obs["instruction"])
        differ = sum(not np.array_equal(expert.act(obs), explorer.act(obs)) for _ in range(60))
        assert 10 < differ < 60  # random segments, and the expert between them
    finally:
        env.close()
    with pytest.raises(ValueError, match="random_prob"):
        ExploringExpert(random_prob=1.5)
    episodes = list(exploring_episodes(3, resolution=32, seed=40, random_prob=1.0))  # random motion throughout
    assert [e.source for e in episodes] == ["exploring seed 40", "exploring seed 41", "exploring seed 42"]
    assert not any(e.success for e in episodes)  # failures are kept: renders, not demonstrations
    again = next(exploring_episodes(1, resolution=32, seed=40, random_prob=1.0))
    assert np.array_equal(again.actions, episodes[0].actions)  # a pure function of the seed


def _episode(perturbation, seed=11, steps=3):
    """The observations of a reset and `steps` fixed actions under `perturbation`, and the block's position."""
    e = PickPlaceEnv(EnvConfig(resolution=64, perturbation=perturbation))
    try:
        obs, info = e.reset(seed=seed)
        frames = [obs] + [e.step([0.5, -0.3, -0.2, 0, 0, 0.4, -1])[0] for _ in range(steps)]
        return frames, info["instruction"], e.block_pos()
    finally:
        e.close()


def _same(a, b) -> bool:
    return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_clean_at_severity_zero_reproducible_and_changes_the_episode(family):
    clean, clean_instruction, clean_block = _episode(None)
    zero, zero_instruction, _ = _episode(Perturbation(family, 0.0))
    assert _same(zero, clean) and zero_instruction == clean_instruction  # severity 0: the clean episode, bit for bit
    strong, instruction, block = _episode(Perturbation(family, 0.8))
    again, instruction_again, _ = _episode(Perturbation(family, 0.8))
    assert _same(strong, again) and instruction == instruction_again  # the draw is a function of (seed, family)
    changed = instruction != clean_instruction or not _same(strong, clean) or not np.allclose(block, clean_block)
    assert changed


def test_language_rewrites_the_instruction_and_leaves_the_task_alone():
    for seed in range(5):
        _, clean, _ = _episode(None, seed=seed, steps=0)
        _, rewritten, _ = _episode(Perturbation("language", 1.0), seed=seed, steps=0)
        colour = next(c for c in PAD_COLORS if c in clean)
        assert rewritten != clean and colour in rewritten and "yellow" in rewritten  # the same block, the same pad
    expert = PickPlaceExpert()
    for perturbation in (None, Perturbation("language", 1.0)):
        env = PickPlaceEnv(EnvConfig(resolution=32, perturbation=perturbation))
        obs, info = env.reset(seed=5)
        assert obs["instruction"] == info["instruction"] == env.instruction  # what evaluate hands the policy
        expert.bind(env)
        expert.reset(obs["instruction"])
        done = False
        while not done:
            obs, _, terminated, truncated, step_info = env.step(expert.act(obs))
            done = terminated or truncated
        if perturbation is None:
            clean_end = (step_info["success"], env.steps, env.block_pos())
        else:
            assert (step_info["success"], env.steps) == clean_end[:2] and clean_end[0]
            np.testing.assert_array_equal(env.block_pos(), clean_end[2])  # the physics never saw the rewrite
        env.close()


def test_language_rewrites_grow_with_severity():
    from deltawam_envs.instructions import CONTEXT, rewrite

    text = "put the yellow block on the green pad"
    draw = lambda s: rewrite(text, s, np.random.default_rng(3))
    assert draw(0.0) == text
    contexts = [sum(c in draw(s) for c in CONTEXT) for s in (0.2, 0.5, 1.0)]
    assert contexts == [0, 1, 2]
    words = draw(1.0).split()
    assert "block" not in words and "pad" not in words and "yellow" in words and "green" in words


def test_noise_corrupts_the_agentview_more_with_severity_and_only_what_the_policy_sees():
    from deltawam_envs.corruptions import KINDS, corrupt

    env = PickPlaceEnv(EnvConfig(resolution=64, perturbation=Perturbation("noise", 0.6)))
    try:
        (clean, *_), _, _ = _episode(None, seed=3, steps=0)
        obs, _ = env.reset(seed=3)
        assert np.abs(obs["agentview"].astype(float) - clean["agentview"]).mean() > 1
        np.testing.assert_array_equal(obs["eye_in_hand"], clean["eye_in_hand"])  # LIBERO-Plus corrupts agentview only
        np.testing.assert_array_equal(obs["state"], clean["state"])
        np.testing.assert_array_equal(env.rerender()["agentview"], clean["agentview"])  # the clean render stays
        image = clean["agentview"]
        for kind in KINDS:
            diff = [np.abs(corrupt(image, kind, s, np.random.default_rng(0)).astype(float) - image).mean()
                    for s in (0.0, 0.3, 1.0)]  # fmt: skip
            assert diff[0] == 0 < diff[1] < diff[2], kind
        fogs = [corrupt(image, "fog", 0.5, np.random.default_rng(step)) for step in (1, 2)]
        assert not np.array_equal(*fogs)  # a new fog each step
    finally:
        env.close()


def test_background_recolours_the_floor_and_table_not_the_task_objects_and_restores_each_reset():
    from deltawam_envs.pickplace import SEGMENTS

    env = PickPlaceEnv(EnvConfig(resolution=64, perturbation=Perturbation("background", 1.0)))
    try:
        (clean, *_), _, _ = _episode(None, seed=3, steps=0)
        obs, _ = env.reset(seed=3)
        seg = env.segment("agentview")
        background = seg == SEGMENTS.index("background")  # the floor and the table
        diff = np.abs(obs["agentview"].astype(float) - clean["agentview"]).sum(-1)
        assert diff[background].mean() > 30 and diff[~background].max() == 0  # block, pads and gripper untouched
        env.reset(seed=4)
        again, _ = env.reset(seed=3)
        np.testing.assert_array_equal(again["agentview"], obs["agentview"])  # from the clean colours, every reset
    finally:
        env.close()


def test_layout_moves_the_block_clear_of_the_pads_and_the_expert_still_succeeds():
    from deltawam_envs.pickplace import WORKSPACE

    expert = PickPlaceExpert()
    for seed in range(4):
        _, _, clean = _episode(None, seed=seed, steps=0)
        env = PickPlaceEnv(EnvConfig(resolution=32, perturbation=Perturbation("layout", 0.5)))
        obs, _ = env.reset(seed=seed)
        block = env.block_pos()
        assert np.linalg.norm(block[:2] - clean[:2]) == pytest.approx(0.05, abs=0.003)  # severity x 10 cm
        assert np.all(np.abs(block[:2]) <= WORKSPACE + 1e-6)
        assert np.linalg.norm(env.layout.pads - block[:2], axis=1).min() > 0.09  # on no pad
        expert.bind(env)
        expert.reset(obs["instruction"])
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(expert.act(obs))
            done = terminated or truncated
        assert info["success"], f"seed {seed}"
        env.close()
