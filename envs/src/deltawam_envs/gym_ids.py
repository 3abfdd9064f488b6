"""Gymnasium ids: ``gym.make("deltawam_envs/PickPlace-v0", resolution=128)`` and
``gym.make("deltawam_envs/LIBERO-v0", suite="libero_spatial", task=5)``; keyword arguments are EnvConfig fields.
``deltawam_envs/PickPlace-LeRobot-v0`` is the built-in task under LeRobot's env contract (lerobot_contract.py)."""

import gymnasium as gym


def make_pickplace(task: str = "pick_place", render_mode: str | None = None, **config):
    from .base import EnvConfig
    from .pickplace import PickPlaceEnv

    return _with_render_mode(PickPlaceEnv(EnvConfig(**config), task), render_mode)


def make_libero(suite: str = "libero_spatial", task: int | str = 0, render_mode: str | None = None, **config):
    from .base import EnvConfig
    from .libero_env import LiberoEnv

    return _with_render_mode(LiberoEnv(suite, task, EnvConfig(**config)), render_mode)


def make_pickplace_lerobot(**kwargs):
    from .lerobot_contract import LeRobotContract

    return LeRobotContract(make_pickplace(**kwargs))


def _with_render_mode(env, render_mode):
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be 'rgb_array' (both views side by side), got {render_mode!r}")
    env.render_mode = render_mode
    return env


def register() -> None:
    # The environments end their own episodes at the suite's limit (truncated=True), so no TimeLimit wrapper.
    for name, entry in (("PickPlace-v0", make_pickplace), ("LIBERO-v0", make_libero),
                        ("PickPlace-LeRobot-v0", make_pickplace_lerobot)):  # fmt: skip
        if f"deltawam_envs/{name}" not in gym.registry:
            gym.register(f"deltawam_envs/{name}", entry_point=entry, disable_env_checker=False)
