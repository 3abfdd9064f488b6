"""A LIBERO task behind the package's Gymnasium convention: upright images, 9-d state, 7-d actions, LIBERO's success."""

import contextlib
import io

import numpy as np

from ._gl import gl_error
from .base import DeltaWAMEnv, EnvConfig
from .convention import make_state, rotate_upright
from .libero_setup import libero_modules
from .libero_suites import LiberoTask, get_task

CAMERAS = {"agentview": "agentview", "eye_in_hand": "robot0_eye_in_hand"}


class LiberoEnv(DeltaWAMEnv):
    """``reset(seed=s, options={"init_state": i})`` seeds LIBERO with ``s`` and loads the task's stored initial state
    ``i`` (modulo their number); ``options={"state": flat}`` loads any flattened MuJoCo state instead (demo replay).
    Tasks without stored states (LIBERO-Pro environment swaps) start from LIBERO's own object samplers."""

    robot_init_scale = 0.15  # rad per arm joint at severity 1

    def __init__(self, suite: str, task: int | str, config: EnvConfig | None = None):
        self.task: LiberoTask = get_task(suite, task)
        self.default_max_steps = self.task.max_steps
        super().__init__(config or EnvConfig())
        self.instruction = self.task.instruction
        self._states = self.task.init_states()
        _, OffScreenRenderEnv = libero_modules()
        res = self.config.resolution
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self._env = OffScreenRenderEnv(
                    bddl_file_name=str(self.task.bddl),
                    camera_heights=res,
                    camera_widths=res,
                    camera_names=list(CAMERAS.values()),
                )
        except Exception as e:
            if "OpenGL" in str(e) or "EGL" in type(e).__name__ or "GL" in str(e)[:40]:
                raise gl_error(e) from e
            raise
        self._raw = None
        self._done = False

    @property
    def num_init_states(self) -> int:
        return 0 if self._states is None else len(self._states)

    def _reset_sim(self, seed, options):
        if seed is not None:
            self._env.seed(int(seed))
        self._raw = self._env.reset()
        self._done = False
        if "state" in options:
            self._raw = self._env.set_init_state(np.asarray(options["state"]))
        elif self._states is not None:
            self._raw = self._env.set_init_state(self._states[int(options.get("init_state", 0)) % len(self._states)])

    def _physics_step(self, action):
        self._raw, _, done, _ = self._env.step(action)
        self._done = bool(done)

    def _success(self) -> bool:
        return self._done  # LIBERO's done is the conjunction of the BDDL goal predicates

    def _observe(self):
        raw = self._raw
        obs = {view: rotate_upright(raw[f"{cam}_image"]) for view, cam in CAMERAS.items()}
        obs["state"] = make_state(raw["robot0_eef_pos"], raw["robot0_eef_quat"], raw["robot0_gripper_qpos"])
        obs["instruction"] = self.instruction
        return obs

    def get_state(self) -> np.ndarray:
        return np.asarray(self._env.get_sim_state()).copy()

    def check_success(self) -> bool:
        return bool(self._env.check_success())

    @property
    def sim(self):
        return self._env.sim

    def mj_model_data(self):
        return self._env.sim.model._model, self._env.sim.data._data

    def robot_joint_qpos_indices(self) -> np.ndarray:
        return np.asarray(self._env.env.robots[0]._ref_joint_pos_indexes)

    def after_state_edit(self):
        self._env.env.sim.forward()
        self.rerender()

    def rerender(self) -> dict:
        self._raw = self._env.env._get_observations(force_update=True)  # updates (renders) every observable once
        return self._observe()

    def close(self):
        env, self._env = getattr(self, "_env", None), None
        if env is not None:
            with contextlib.suppress(Exception):
                env.close()
