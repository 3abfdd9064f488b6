"""A LIBERO task behind the package's Gymnasium convention: upright images, 9-d state, 7-d actions, LIBERO's success."""

import contextlib
import io

import numpy as np

from ._gl import gl_error
from ._mujoco import mujoco
from .base import BACKGROUND_BODIES, DeltaWAMEnv, EnvConfig
from .convention import make_state, rotate_upright
from .libero_setup import libero_modules
from .libero_suites import LiberoTask, get_task
from .perturb import LAYOUT_SHIFT, LayoutSpace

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
        self.instruction = self.task.instruction  # the language family rewrites it per episode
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

    def layout_space(self) -> LayoutSpace:
        """The task's free objects move; the fixtures (cabinets, stoves, ...) are obstacles. Centres stay within the
        box around the objects' clean positions widened by half the largest shift, and on the table top if there is
        one (LIBERO's floor scenes have none). Footprints: the circles around each body's geoms' bounding spheres."""
        model, data = self.mj_model_data()
        free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        objects = model.jnt_bodyid[free]
        xy = data.xpos[objects, :2]
        low, high = xy.min(axis=0) - LAYOUT_SHIFT / 2, xy.max(axis=0) + LAYOUT_SHIFT / 2
        top = self._table_top(margin=0.03)
        if top is not None:
            low, high = np.maximum(low, top[0]), np.minimum(high, top[1])
        fixtures = self._fixtures()
        return LayoutSpace(list(model.jnt_qposadr[free]), list(model.jnt_dofadr[free]), self._footprints(objects),
                           data.xpos[fixtures, :2].reshape(-1, 2), self._footprints(fixtures), low, high)  # fmt: skip

    def _table_top(self, margin: float):
        """(low, high) xy corners of the table's top box shrunk by `margin`, or None without a "table" body."""
        model, data = self.mj_model_data()
        tables = [b for b in range(model.nbody) if model.body(b).name == "table"]
        if not tables:
            return None
        boxes = [
            g for g in np.flatnonzero(model.geom_bodyid == tables[0]) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        ]
        half = max((model.geom_size[g, :2] for g in boxes), key=np.prod)
        centre = data.xpos[tables[0], :2]
        return centre - half + margin, centre + half - margin

    def _fixtures(self) -> list[int]:
        """The scene's fixed bodies other than the robot, table and floor: cabinets, stoves, racks, ..."""
        model, _ = self.mj_model_data()
        robot = {model.body_rootid[b] for b in range(model.nbody) if model.body(b).name.startswith("robot")}
        return [b for b in range(1, model.nbody) if model.body_parentid[b] == 0 and model.body_jntnum[b] == 0
                and b not in robot and model.body(b).name not in BACKGROUND_BODIES]  # fmt: skip

    def _footprints(self, bodies) -> np.ndarray:
        model, data = self.mj_model_data()
        geom_root = model.body_rootid[model.geom_bodyid]
        out = []
        for b in bodies:
            g = np.flatnonzero(geom_root == b)
            reach = np.linalg.norm(data.geom_xpos[g, :2] - data.xpos[b, :2], axis=1) + model.geom_rbound[g]
            out.append(reach.max(initial=0.0))
        return np.array(out)

    def after_state_edit(self):
        self._env.env.sim.forward()
        self.rerender()

    def rerender(self) -> dict:
        # A forced update renders every observable once, but also advances each observable's sampling clock by a
        # physics step and marks its period sampled: restored, so that the steps after it sample (render) at the
        # same physics steps as without it, and a perturbation of severity 0 gives the clean images exactly.
        observables = list(self._env.env._observables.values())
        clocks = [(o._time_since_last_sample, o._sampled) for o in observables]
        self._raw = self._env.env._get_observations(force_update=True)
        for o, (elapsed, sampled) in zip(observables, clocks, strict=True):
            o._time_since_last_sample, o._sampled = elapsed, sampled
        return self._observe()

    def close(self):
        env, self._env = getattr(self, "_env", None), None
        if env is not None:
            with contextlib.suppress(Exception):
                env.close()
