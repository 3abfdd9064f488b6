"""The built-in pick-and-place task: pick the block up and place it on the target pad the instruction names.

Block position and yaw, the three pad positions, the target colour and the phrasing are drawn per episode from the
reset seed. Control runs at 20 Hz (25 physics steps of 2 ms). Actions follow the package convention: ``a[0:3]`` move the
grasp point by up to 3 cm per step in the world frame, ``a[5]`` turns the gripper by up to 0.3 rad per step about the
vertical (the gantry has no roll or pitch, so ``a[3:5]`` are accepted and have no effect), ``a[6]`` closes (+1) or opens
(-1) the gripper. Success: the block rests on the named pad, released. With ``EnvConfig(object_state=True)`` the state
also holds the true object state (``OBJECT_STATE``), for policies that cannot localise the block from their images.
"""

from dataclasses import dataclass

import numpy as np

from ._gl import gl_error
from ._mujoco import mujoco
from .base import DeltaWAMEnv, EnvConfig
from .convention import VIEWS, make_state
from .perturb import LayoutSpace
from .pickplace_scene import BLOCK_HALF, FINGER_CLOSED, PAD_COLORS, PAD_HALF, SEGMENTS, scene_xml

SUITE = "builtin"
TASKS = ("pick_place",)
MAX_STEPS = 150
POS_SCALE, YAW_SCALE = 0.03, 0.3
SUBSTEPS = 25
WORKSPACE = 0.2  # block and pads lie in [-0.2, 0.2]^2
MIN_SEPARATION = 0.11
PHRASES = (
    "put the yellow block on the {} pad",
    "place the yellow block on the {} square",
    "pick up the yellow block and put it on the {} target",
)
_COLORS = tuple(PAD_COLORS)
# How an episode ended (`PickPlaceEnv.outcome`): the ways of failing say which skill a policy lacks, e.g. a policy that
# ignores the instruction fails on the wrong pad or holds the block elsewhere, one that cannot localise the block never
# lifts it, one that cannot let go holds it over the target.
OUTCOMES = ("success", "wrong pad", "held over the target", "held elsewhere", "dropped off the pads", "never lifted")
LIFTED = 0.02  # m above the block's resting height: it was in the air, not pushed
RESTING = 0.005  # m above it: the block lies on the table or a pad
# As robosuite's object-state: the objects' poses, and the same relative to the gripper (what a grasp servoes on).
# The block is square, so its yaw matters modulo 90 degrees: 4 x yaw as (sin, cos) is continuous where it wraps.
OBJECT_STATE = (
    *("block_x", "block_y", "block_z", "block_sin_4yaw", "block_cos_4yaw"),
    *("block_to_tcp_x", "block_to_tcp_y", "block_to_tcp_z", "block_to_hand_sin_4yaw", "block_to_hand_cos_4yaw"),
    *("target_x", "target_y", "target_to_tcp_x", "target_to_tcp_y"),
)


@dataclass
class Layout:
    pads: np.ndarray  # (3, 2) xy of the red, green, blue pads
    target: int  # index into the pad colours
    phrase: int


class PickPlaceEnv(DeltaWAMEnv):
    default_max_steps = MAX_STEPS
    robot_init_scale = 0.05
    object_state_dim = len(OBJECT_STATE)

    def __init__(self, config: EnvConfig | None = None, task: str = "pick_place"):
        if task not in TASKS:
            raise ValueError(f"unknown built-in task {task!r}; valid: {', '.join(TASKS)}")
        super().__init__(config or EnvConfig())
        self.task = task
        self.model = mujoco.MjModel.from_xml_string(scene_xml(max(512, self.config.resolution)))
        self.data = mujoco.MjData(self.model)
        self._renderer = None
        self._lifted = False  # whether the block has been in the air this episode
        m = self.model
        self._jnt = {n: m.joint(n).qposadr[0] for n in ("x", "y", "z", "yaw", "finger_0", "finger_1")}
        self._act = {n: m.actuator(n).id for n in ("x", "y", "z", "yaw", "finger_0", "finger_1")}
        self._block_q, self._block_v = m.joint("block").qposadr[0], m.joint("block").dofadr[0]
        self._pad_bodies = [m.body(f"pad_{c}").id for c in _COLORS]
        self._tcp = m.site("tcp").id
        self._block_geom = m.geom("block").id
        self._finger_geoms = {m.geom("finger_0").id, m.geom("finger_1").id}
        self.layout = Layout(np.zeros((3, 2)), 0, 0)
        self.last_gripper = -1.0
        self._segmenter = None
        hand = {m.body(n).id for n in ("hand", "finger_0", "finger_1")}
        self._segment_of_geom = np.zeros(m.ngeom, dtype=np.uint8)  # geom id -> index into SEGMENTS
        self._segment_of_geom[self._block_geom] = SEGMENTS.index("block")
        for c in _COLORS:
            self._segment_of_geom[m.geom(f"pad_{c}").id] = SEGMENTS.index(f"pad_{c}")
        self._segment_of_geom[np.isin(m.geom_bodyid, list(hand))] = SEGMENTS.index("gripper")

    # -- episode layout ---------------------------------------------------------------------------------------------
    def _reset_sim(self, seed, options):
        mujoco.mj_resetData(self.model, self.data)
        self._lifted = False
        if "state" in options:
            self.set_state(options["state"])
            return
        rng = self.np_random  # Gymnasium's generator: seeded by reset(seed=...), continued by reset()
        points = _separated_points(rng, 4)
        self.layout = Layout(points[1:], int(rng.integers(3)), int(rng.integers(len(PHRASES))))
        self._apply_layout()
        q = self.data.qpos
        q[self._block_q : self._block_q + 3] = [*points[0], BLOCK_HALF]
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        q[self._block_q + 3 : self._block_q + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        self._hold_position()
        mujoco.mj_forward(self.model, self.data)

    def _apply_layout(self):
        for body, xy in zip(self._pad_bodies, self.layout.pads, strict=True):
            self.model.body_pos[body, :2] = xy
        self.instruction = PHRASES[self.layout.phrase].format(_COLORS[self.layout.target])

    def get_state(self) -> np.ndarray:
        """Everything a replay needs: layout, then qpos and qvel."""
        lay = self.layout
        return np.concatenate([[lay.target, lay.phrase], lay.pads.ravel(), self.data.qpos, self.data.qvel])

    def set_state(self, state) -> None:
        s = np.asarray(state, dtype=np.float64)
        nq, nv = self.model.nq, self.model.nv
        if s.shape != (8 + nq + nv,):
            raise ValueError(f"built-in state must have {8 + nq + nv} values, got {s.shape}")
        self.layout = Layout(s[2:8].reshape(3, 2).copy(), int(s[0]), int(s[1]))
        self._apply_layout()
        self.data.qpos[:] = s[8 : 8 + nq]
        self.data.qvel[:] = s[8 + nq :]
        self._hold_position()
        mujoco.mj_forward(self.model, self.data)

    def _hold_position(self):
        for n in ("x", "y", "z", "yaw", "finger_0", "finger_1"):
            self.data.ctrl[self._act[n]] = self.data.qpos[self._jnt[n]]

    # -- control ----------------------------------------------------------------------------------------------------
    def _physics_step(self, action):
        q, ctrl = self.data.qpos, self.data.ctrl
        for i, n in enumerate(("x", "y", "z")):
            ctrl[self._act[n]] = q[self._jnt[n]] + POS_SCALE * action[i]
        ctrl[self._act["yaw"]] = q[self._jnt["yaw"]] + YAW_SCALE * action[5]
        close = (action[6] + 1.0) / 2.0 * FINGER_CLOSED
        ctrl[self._act["finger_0"]] = ctrl[self._act["finger_1"]] = close
        self.last_gripper = float(action[6])
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        self._lifted |= bool(self.block_pos()[2] > BLOCK_HALF + LIFTED)

    def _observe(self):
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self.config.resolution, self.config.resolution)
            except Exception as e:  # every GL failure surfaces here first
                raise gl_error(e) from e
        obs = {}
        for view in VIEWS:
            self._renderer.update_scene(self.data, camera=view)
            obs[view] = self._renderer.render()
        obs["state"] = (
            np.concatenate([self.proprio(), self.object_state()]) if self.config.object_state else self.proprio()
        )
        obs["instruction"] = self.instruction
        return obs

    def segment(self, view: str) -> np.ndarray:
        """(R, R) uint8 index into `SEGMENTS` of what each pixel of `view` shows now (MuJoCo's segmentation
        rendering, pixel-aligned with the observation's image)."""
        if self._segmenter is None:
            try:
                self._segmenter = mujoco.Renderer(self.model, self.config.resolution, self.config.resolution)
            except Exception as e:
                raise gl_error(e) from e
            self._segmenter.enable_segmentation_rendering()
        self._segmenter.update_scene(self.data, camera=view)
        seg = self._segmenter.render()
        ids, types = seg[..., 0], seg[..., 1]
        is_geom = (types == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        return np.where(is_geom, self._segment_of_geom[np.clip(ids, 0, None)], 0).astype(np.uint8)

    def table_point(self, view: str, uv: np.ndarray, z: float = BLOCK_HALF) -> np.ndarray:
        """World points (..., 3) on the plane at height `z` seen at image coordinates `uv` (..., 2), in pixels of the
        observation (u right, v down, pixel centres at +0.5): the inverse of the camera's projection there."""
        cam = self.model.camera(view).id
        half = np.tan(np.deg2rad(self.model.cam_fovy[cam]) / 2)
        r = self.config.resolution
        x = (2 * np.asarray(uv, dtype=np.float64)[..., 0] / r - 1) * half  # MuJoCo cameras look along -z, y up
        y = (1 - 2 * np.asarray(uv, dtype=np.float64)[..., 1] / r) * half
        rays = np.stack([x, y, -np.ones_like(x)], -1) @ self.data.cam_xmat[cam].reshape(3, 3).T
        origin = self.data.cam_xpos[cam]
        return origin + rays * ((z - origin[2]) / rays[..., 2])[..., None]

    def proprio(self) -> np.ndarray:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._tcp])
        half_gap = 0.046 - self.data.qpos[[self._jnt["finger_0"], self._jnt["finger_1"]]]
        return make_state(self.data.site_xpos[self._tcp], [*quat[1:], quat[0]], [half_gap[0], -half_gap[1]])

    def object_state(self) -> np.ndarray:
        """`OBJECT_STATE`: the block's position (m) and 4 x yaw (sin, cos), both again relative to the gripper (block
        minus tcp; block yaw minus hand yaw), then the named pad's centre (m) and the same minus the tcp."""
        block, tcp, target = self.block_pos(), self.tcp_pos(), self.target_xy()
        yaw4, rel4 = 4 * self.block_yaw(), 4 * (self.block_yaw() - self.hand_yaw())
        return np.array([*block, np.sin(yaw4), np.cos(yaw4), *(block - tcp), np.sin(rel4), np.cos(rel4),
                         *target, *(target - tcp[:2])], dtype=np.float32)  # fmt: skip

    def _success(self) -> bool:
        return self._resting_on() == self.layout.target and not self._fingers_touch_block()

    def _resting_on(self) -> int | None:
        """The pad the block lies on, if any."""
        if self.block_pos()[2] >= BLOCK_HALF + RESTING:
            return None
        on = self._over_pads()
        return int(np.argmax(on)) if on.any() else None

    def _over_pads(self) -> np.ndarray:
        """(pads,) bool: the block's centre is within each pad's square, at whatever height."""
        return np.all(np.abs(self.block_pos()[:2] - self.layout.pads) < PAD_HALF - 0.01, axis=1)

    def outcome(self) -> str:
        """One of `OUTCOMES`; "wrong pad" whether or not the fingers still touch the block there."""
        pad = self._resting_on()
        if pad is not None and pad != self.layout.target:
            return "wrong pad"
        if self._fingers_touch_block():  # resting on the named pad counts as over it
            return "held over the target" if self._over_pads()[self.layout.target] else "held elsewhere"
        if pad is not None:
            return "success"
        return "dropped off the pads" if self._lifted else "never lifted"

    def _fingers_touch_block(self) -> bool:
        for c in self.data.contact[: self.data.ncon]:
            pair = {c.geom1, c.geom2}
            if self._block_geom in pair and pair & self._finger_geoms:
                return True
        return False

    # -- what the scripted expert and the perturbations read --------------------------------------------------------
    def block_pos(self) -> np.ndarray:
        return self.data.qpos[self._block_q : self._block_q + 3].copy()

    def block_yaw(self) -> float:
        w, _, _, z = self.data.qpos[self._block_q + 3 : self._block_q + 7]
        return float(2 * np.arctan2(z, w))

    def tcp_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._tcp].copy()

    def hand_yaw(self) -> float:
        return float(self.data.qpos[self._jnt["yaw"]])

    def target_xy(self) -> np.ndarray:
        return self.layout.pads[self.layout.target].copy()

    def mj_model_data(self):
        return self.model, self.data

    def robot_joint_qpos_indices(self) -> np.ndarray:
        return np.array([self._jnt[n] for n in ("x", "y", "z")])

    def layout_space(self) -> LayoutSpace:
        """The block moves within the workspace, clear of the pads: it must not start on one (or the episode would
        succeed before it began); the pads stay where the instruction's colour names them."""
        corner = np.sqrt(2.0)  # a square's footprint: its circumscribed circle
        return LayoutSpace([self._block_q], [self._block_v], np.array([BLOCK_HALF * corner]), self.layout.pads.copy(),
                           np.full(len(self.layout.pads), PAD_HALF * corner), np.full(2, -WORKSPACE),
                           np.full(2, WORKSPACE))  # fmt: skip

    def after_state_edit(self):
        self._hold_position()

    def close(self):
        for renderer in (self._renderer, self._segmenter):
            if renderer is not None:
                renderer.close()
        self._renderer = self._segmenter = None


def _separated_points(rng, n: int) -> np.ndarray:
    while True:  # rejection sampling; four points at 11 cm in a 40 cm square succeed within a few draws
        p = rng.uniform(-WORKSPACE, WORKSPACE, size=(n, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n)
        if d.min() >= MIN_SEPARATION:
            return p
