"""DeltaWAM simulation: LIBERO suites and perturbations, a fast built-in pick-and-place task, resumable evaluation."""

import importlib

from .gym_ids import register

register()  # the gym ids, as gym packages do at import

__version__ = "0.1.0"
# Imported on first use (PEP 562): importing the package loads neither MuJoCo nor LIBERO. The function `evaluate` is
# not among them: its name is its module's, which the import system binds on the package once anything imports it.
_EXPORTS = {
    "EnvConfig": "deltawam_envs.base",
    "Episode": "deltawam_envs.demos",
    "HDF5Replay": "deltawam_envs.demos",
    "expert_episodes": "deltawam_envs.demos",
    "exploring_episodes": "deltawam_envs.demos",
    "write_hdf5": "deltawam_envs.demos",
    "EvalConfig": "deltawam_envs.evaluate",
    "merge": "deltawam_envs.evaluate",
    "run_evaluation": "deltawam_envs.evaluate",
    "Perturbation": "deltawam_envs.perturb",
    "PickPlaceEnv": "deltawam_envs.pickplace",
    "ExploringExpert": "deltawam_envs.policies",
    "PickPlaceExpert": "deltawam_envs.policies",
    "RandomPolicy": "deltawam_envs.policies",
    "ReplayPolicy": "deltawam_envs.policies",
    "TaskRef": "deltawam_envs.registry",
    "make_env": "deltawam_envs.registry",
    "resolve_tasks": "deltawam_envs.registry",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'deltawam_envs' has no attribute {name!r}")
