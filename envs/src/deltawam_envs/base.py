"""The Gymnasium base shared by the LIBERO and built-in environments: validation, step limits, settle steps."""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from .convention import (
    DEFAULT_RESOLUTION,
    GRIPPER_OPEN,
    STATE_DIM,
    VIEWS,
    action_space,
    observation_space,
    validate_action,
)
from .perturb import Perturbation


@dataclass
class EnvConfig:
    resolution: int = DEFAULT_RESOLUTION
    max_steps: int | None = None  # None: the suite's standard limit
    settle_steps: int = 10  # no-op steps (gripper open) after reset, as in the standard LIBERO protocol
    perturbation: Perturbation | None = None
    object_state: bool = False
    """append the task's true object state to "state" (privileged, as robosuite's object-state observation: for
    policies that cannot see well enough); only tasks with `object_state_dim > 0` have one"""


BACKGROUND_BODIES = ("table", "floor")  # besides the world body's own geoms: LIBERO's table arena and floor scenes
NOOP = np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], dtype=np.float64)


class DeltaWAMEnv(gym.Env):
    """Subclasses implement ``_reset_sim(seed, options)``, ``_physics_step(action)``, ``_observe()``, ``_success()``;
    ``outcome()`` where they can tell how an episode failed."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # LIBERO and the built-in task run at 20 Hz
    default_max_steps: int = 300
    instruction: str = ""
    agent_camera: str = "agentview"  # the MuJoCo camera behind the "agentview" view (the camera perturbation moves it)
    object_state_dim: int = 0  # values `object_state()` appends to "state" with EnvConfig.object_state

    def __init__(self, config: EnvConfig):
        if config.resolution <= 0 or config.resolution % 16:
            raise ValueError(f"resolution must be a positive multiple of 16 (the patch size), got {config.resolution}")
        if config.object_state and not self.object_state_dim:
            raise ValueError(f"{type(self).__name__} has no object state: only the built-in task gives one")
        self.config = config
        self.max_steps = config.max_steps or self.default_max_steps
        self.observation_space = observation_space(config.resolution, self.state_width(config.object_state))
        self.action_space = action_space()
        self.steps = 0
        self._last_obs = None
        self._seed: int | None = None  # of the episode: the noise family's draws depend on it
        self.clean_model_values: dict | None = None  # what every perturbation starts from (perturb.py fills it once)

    @classmethod
    def state_width(cls, object_state: bool = False) -> int:
        """Values in "state": the robot's `STATE_DIM`, then the task's object state with `EnvConfig.object_state`."""
        return STATE_DIM + (cls.object_state_dim if object_state else 0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._reset_sim(seed, options or {})
        self._seed = seed
        if self.config.perturbation is not None:
            self.config.perturbation.apply(self, seed)
        for _ in range(self.config.settle_steps):
            self._physics_step(NOOP)
        self.steps = 0
        self._last_obs = self._observation()
        return self._last_obs, {"success": False, "instruction": self.instruction}

    def step(self, action):
        a = validate_action(action)
        self._physics_step(a)
        self.steps += 1
        success = self._success()
        self._last_obs = self._observation()
        truncated = self.steps >= self.max_steps and not success
        return self._last_obs, float(success), success, truncated, {"success": success}

    def outcome(self) -> str:
        """How the episode stands now, in a word the evaluation counts: "success" or "failure"; a task that can
        tell why it failed names the way (the built-in task's `OUTCOMES`)."""
        return "success" if self._success() else "failure"

    def _observation(self) -> dict:
        """What the policy sees: the clean render of `_observe()`, through the perturbation (``noise`` corrupts it)."""
        obs = self._observe()
        p = self.config.perturbation
        return obs if p is None else p.observe(obs, self._seed, self.steps)

    def render(self):
        return np.concatenate([self._last_obs[v] for v in VIEWS], axis=1)

    # Hooks for the built-in perturbation families (perturb.py).
    def mj_model_data(self):
        raise NotImplementedError

    def robot_joint_qpos_indices(self) -> np.ndarray:
        raise NotImplementedError

    def background_geoms(self) -> np.ndarray:
        """The geoms of the floor, walls and table, which the ``background`` family recolours: the world body's own
        and those of the `BACKGROUND_BODIES`."""
        model, _ = self.mj_model_data()
        bodies = [0, *(b for b in range(model.nbody) if model.body(b).name in BACKGROUND_BODIES)]
        return np.flatnonzero(np.isin(model.geom_bodyid, bodies))

    def layout_space(self):
        """The `perturb.LayoutSpace` of the task: its free objects and where the ``layout`` family may move them."""
        raise NotImplementedError

    def rerender(self) -> dict:
        """Render both views of the current state again, unperturbed (what a step spends on rendering)."""
        return self._observe()

    def after_state_edit(self):
        """Called after the simulator state or model was edited in place (perturbations)."""
