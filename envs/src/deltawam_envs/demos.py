"""Demonstrations as iterators of (observation, action, instruction): from the built-in expert, or replayed from
LIBERO/robomimic-layout HDF5 files and re-rendered at any resolution.

HDF5 layout (LIBERO's): ``data/demo_<i>/actions`` (T, 7) and ``data/demo_<i>/states`` (T, S), the simulator state
before each action; ``data`` attributes ``problem_info`` (JSON with ``language_instruction``) and ``bddl_file_name``
(LIBERO), or ``suite`` / ``task`` (the built-in task). A replay starts from ``states[0]`` and executes the recorded
actions open-loop; a replay that does not end in success is reported in ``failed`` and left out.
"""

import json
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from .base import EnvConfig
from .convention import DEFAULT_RESOLUTION
from .expert import PickPlaceExpert
from .pickplace import SUITE as BUILTIN
from .pickplace import PickPlaceEnv
from .policies import ExploringExpert
from .registry import TaskRef, make_env


@dataclass
class Episode:
    instruction: str
    observations: list[dict]  # the observation before each action
    actions: np.ndarray  # (T, 7)
    states: np.ndarray  # (T, S) simulator state before each action
    success: bool
    source: str = ""

    def __len__(self) -> int:
        return len(self.actions)

    def __iter__(self):
        for obs, action in zip(self.observations, self.actions, strict=True):
            yield obs, action, self.instruction


def rollout(env, policy, reset_kwargs: dict, source: str = "", noise: float = 0.0, rng=None) -> Episode:
    """One episode of `policy`. `noise` > 0 (DART, Laskey et al. 2017): the environment executes the policy's arm
    action plus Gaussian noise of that standard deviation, while the episode records the policy's own action, so
    that imitation sees states off the expert's path labelled with the way back (the gripper is never perturbed)."""
    if noise < 0:
        raise ValueError(f"noise is a standard deviation, >= 0; got {noise}")
    rng = rng if rng is not None else np.random.default_rng(0)
    obs, _ = env.reset(**reset_kwargs)
    if hasattr(policy, "bind"):
        policy.bind(env)
    policy.reset(obs["instruction"])
    observations, actions, states, success = [], [], [], False
    for _ in range(env.max_steps):
        states.append(env.get_state())
        a = np.asarray(policy.act(obs), dtype=np.float64)
        observations.append(obs)
        actions.append(a)
        if noise:
            a = a.copy()
            a[:-1] = np.clip(a[:-1] + rng.normal(0.0, noise, len(a) - 1), -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(a)
        success = info["success"]
        if terminated or truncated:
            break
    return Episode(obs["instruction"], observations, np.array(actions), np.array(states), success, source)


def expert_episodes(
    n: int,
    resolution: int = DEFAULT_RESOLUTION,
    seed: int = 0,
    failed: list | None = None,
    object_state: bool = False,
    noise: float = 0.0,
    turn: bool = True,
) -> Iterator[Episode]:
    """``n`` successful expert episodes of the built-in task (seeds ``seed, seed+1, ...``); failed seeds go to
    ``failed``. ``object_state``: observations with the true object state (``EnvConfig.object_state``). ``noise``:
    DART noise on the executed arm actions (`rollout`), drawn from the episode's seed. ``turn``: the expert turns the
    gripper to the block's yaw (``PickPlaceExpert``)."""
    env = PickPlaceEnv(EnvConfig(resolution=resolution, object_state=object_state))
    expert = PickPlaceExpert(turn=turn)
    made, s = 0, seed
    try:
        while made < n:
            rng = np.random.default_rng([s, 1])
            ep = rollout(env, expert, {"seed": s}, source=f"expert seed {s}", noise=noise, rng=rng)
            s += 1
            if ep.success:
                made += 1
                yield ep
            elif failed is not None:
                failed.append(ep.source)
    finally:
        env.close()


def exploring_episodes(
    n: int, resolution: int = DEFAULT_RESOLUTION, seed: int = 0, random_prob: float = 0.05
) -> Iterator[Episode]:
    """``n`` episodes of the built-in task (seeds ``seed, seed+1, ...``) driven by ``ExploringExpert``: every one is
    kept, successful or not (renders to pretrain or probe a backbone on, not demonstrations to imitate)."""
    env = PickPlaceEnv(EnvConfig(resolution=resolution))
    try:
        for s in range(seed, seed + n):
            policy = ExploringExpert(random_prob, seed=s)
            yield rollout(env, policy, {"seed": s}, source=f"exploring seed {s}")
    finally:
        env.close()


def write_hdf5(path: str | Path, episodes, suite: str = BUILTIN, task: str = "pick_place") -> Path:
    """Store episodes (states + actions + instruction) in the LIBERO layout; observations are not stored."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["suite"], data.attrs["task"] = suite, task
        for i, ep in enumerate(episodes):
            g = data.create_group(f"demo_{i}")
            g.create_dataset("actions", data=ep.actions)
            g.create_dataset("states", data=ep.states)
            g.attrs["instruction"] = ep.instruction
    return path


@dataclass
class HDF5Replay:
    """Iterate the successful replays of ``path`` at ``resolution``; ``failed`` lists (demo, reason) afterwards.
    Demos named in ``skip`` (e.g. those a resumed conversion already has) are not replayed."""

    path: str | Path
    resolution: int = DEFAULT_RESOLUTION
    failed: list = field(default_factory=list)
    skip: tuple[str, ...] = ()

    def __iter__(self) -> Iterator[Episode]:
        with h5py.File(self.path, "r") as f:
            data = f["data"]
            ref = _task_of(data.attrs)
            names = sorted(data.keys(), key=lambda k: int(k.split("_")[-1]))
            names = [n for n in names if n not in set(self.skip)]
            if not names:
                return
            # Replays start from the recorded state: no settle steps, and room for the whole recording.
            longest = max(len(data[n]["actions"]) for n in names)
            env = make_env(ref, EnvConfig(self.resolution, max_steps=longest, settle_steps=0))
            try:
                for name in names:
                    actions, states = data[name]["actions"][()], data[name]["states"][()]
                    ep = _replay(env, actions, states, f"{self.path}:{name}")
                    if ep.success:
                        yield ep
                    else:
                        self.failed.append((name, "replay did not reach the task's success predicates"))
                        warnings.warn(
                            f"replay of {name} in {self.path} failed its success check; left out", stacklevel=2
                        )
            finally:
                env.close()


def _replay(env, actions, states, source) -> Episode:
    obs, _ = env.reset(options={"state": states[0]})
    observations, success = [], False
    for a in actions:
        observations.append(obs)
        obs, _, terminated, _, info = env.step(a)
        success = info["success"]
        if terminated:
            break
    n = len(observations)
    return Episode(obs["instruction"], observations, np.asarray(actions[:n]), np.asarray(states[:n]), success, source)


def _task_of(attrs) -> TaskRef:
    if "suite" in attrs:
        return TaskRef(str(attrs["suite"]), str(attrs["task"]))
    # LIBERO demos name their BDDL file; its folder is the suite and its name the task.
    from .libero_suites import suite_tasks

    bddl = Path(str(attrs["bddl_file_name"]))
    for t in suite_tasks(bddl.parent.name):
        if t.bddl.name == bddl.name:
            return TaskRef(t.suite, str(t.task_id), t.instruction)
    info = json.loads(attrs.get("problem_info", "{}"))
    raise ValueError(f"no LIBERO task has the BDDL file {bddl} ({info.get('language_instruction', '')})")
