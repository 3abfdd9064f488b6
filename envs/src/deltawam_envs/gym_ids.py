"""Gymnasium ids: ``gym.make("deltawam_envs/PickPlace-v0", resolution=128)`` and
``gym.make("deltawam_envs/LIBERO-v0", suite="libero_spatial", task=5)``; keyword arguments are EnvConfig fields."""

import gymnasium as gym

from .base import EnvConfig


def make_pickplace(task: str = "pick_place", **config):
    from .pickplace import PickPlaceEnv

    return PickPlaceEnv(EnvConfig(**config), task)


def make_libero(suite: str = "libero_spatial", task: int | str = 0, **config):
    from .libero_env import LiberoEnv

    return LiberoEnv(suite, task, EnvConfig(**config))


def register() -> None:
    # The environments end their own episodes at the suite's limit (truncated=True), so no TimeLimit wrapper.
    for name, entry in (("PickPlace-v0", make_pickplace), ("LIBERO-v0", make_libero)):
        if f"deltawam_envs/{name}" not in gym.registry:
            gym.register(f"deltawam_envs/{name}", entry_point=entry, disable_env_checker=False)
