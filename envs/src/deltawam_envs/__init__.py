"""DeltaWAM simulation: LIBERO suites and perturbations, a fast built-in pick-and-place task, resumable evaluation."""

from deltawam_common.exports import lazy_exports

from .gym_ids import register

register()  # the gym ids, as gym packages do at import

__version__ = "0.1.0"
# Imported on first use: importing the package loads neither MuJoCo nor LIBERO. The function `evaluate` is not among
# them: its name is its module's.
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
__all__, __getattr__ = lazy_exports(__name__, _EXPORTS)
