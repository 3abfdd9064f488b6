"""DeltaWAM simulation: LIBERO suites and perturbations, a fast built-in pick-and-place task, resumable evaluation."""

from ._gl import default_gl_backend

default_gl_backend()  # before anything imports mujoco

from .base import EnvConfig  # noqa: E402
from .demos import Episode, HDF5Replay, expert_episodes, exploring_episodes, write_hdf5  # noqa: E402
from .evaluate import EvalConfig, evaluate, merge, run_evaluation  # noqa: E402
from .gym_ids import register  # noqa: E402
from .perturb import Perturbation  # noqa: E402
from .pickplace import PickPlaceEnv  # noqa: E402
from .policies import ExploringExpert, PickPlaceExpert, RandomPolicy, ReplayPolicy  # noqa: E402
from .registry import TaskRef, make_env, resolve_tasks  # noqa: E402

register()

__version__ = "0.1.0"
__all__ = [
    "EnvConfig",
    "EvalConfig",
    "Episode",
    "ExploringExpert",
    "HDF5Replay",
    "Perturbation",
    "PickPlaceEnv",
    "PickPlaceExpert",
    "RandomPolicy",
    "ReplayPolicy",
    "TaskRef",
    "evaluate",
    "expert_episodes",
    "exploring_episodes",
    "make_env",
    "resolve_tasks",
    "merge",
    "run_evaluation",
    "write_hdf5",
]
