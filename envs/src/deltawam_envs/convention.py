"""The one observation/action convention shared by every environment in the package (DESIGN.md §2).

Observation: ``{"agentview": uint8 (H, W, 3), "eye_in_hand": uint8 (H, W, 3), "state": float32 (9,),
"instruction": str}``, images upright RGB. State (9): end-effector position (3), axis-angle orientation (3), the two
gripper finger joints (2) -- exactly LIBERO's 8-d state as in ``lerobot/libero`` -- then the gripper opening (finger 0
minus finger 1): DESIGN.md and the paper give nine dimensions but name only those eight, so the ninth is the one derived
quantity and ``state[:8]`` stays comparable with public LIBERO data. Actions: float (7,) in [-1, 1], six arm
deltas (position, rotation) and the gripper, -1 open / +1 closed.
"""

import gymnasium as gym
import numpy as np

VIEWS = ("agentview", "eye_in_hand")
# What public LIBERO data calls the views (lerobot/libero, HuggingFaceVLA/libero: image, wrist_image; LeRobot's LIBERO
# env: image, image2), and the width of LIBERO's own state there: state[:LIBERO_STATE_DIM].
PUBLIC_VIEW_NAMES = {"image": "agentview", "wrist_image": "eye_in_hand", "image2": "eye_in_hand"}
LIBERO_STATE_DIM = 8
STATE_DIM = 9
ACTION_DIM = 7
STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_finger_0", "gripper_finger_1", "gripper_opening")  # fmt: skip
ACTION_NAMES = ("eef_dx", "eef_dy", "eef_dz", "eef_droll", "eef_dpitch", "eef_dyaw", "gripper")
GRIPPER_OPEN, GRIPPER_CLOSED = -1.0, 1.0
DEFAULT_RESOLUTION = 256


class ActionError(ValueError):
    pass


def validate_action(action) -> np.ndarray:
    """A finite (7,) action, clipped to [-1, 1]; wrong shapes and NaN/inf fail loudly instead of reaching physics."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (ACTION_DIM,):
        raise ActionError(f"action must have shape ({ACTION_DIM},) (6 arm deltas + gripper), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ActionError(f"action contains NaN or inf: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


def observation_space(resolution: int, state_dim: int = STATE_DIM) -> gym.spaces.Dict:
    image = gym.spaces.Box(0, 255, (resolution, resolution, 3), np.uint8)
    return gym.spaces.Dict(
        {
            **{v: image for v in VIEWS},
            "state": gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32),
            "instruction": gym.spaces.Text(max_length=512, min_length=1, charset=_CHARSET),
        }
    )


_CHARSET = "".join(chr(c) for c in range(32, 127))


def action_space() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)


def quat_to_axis_angle(quat_xyzw) -> np.ndarray:
    """Axis-angle (3,) of a unit quaternion given as (x, y, z, w), robosuite's order; angle in [0, pi]."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    s = np.sqrt(max(0.0, 1.0 - q[3] * q[3]))
    if s < 1e-8:
        return np.zeros(3)
    return q[:3] / s * 2.0 * np.arccos(np.clip(q[3], -1.0, 1.0))


def make_state(eef_pos, eef_quat_xyzw, gripper_qpos) -> np.ndarray:
    """The 9-d state: eef position, axis-angle, the two finger joints, the opening between them."""
    g = np.asarray(gripper_qpos, dtype=np.float64)
    return np.concatenate([eef_pos, quat_to_axis_angle(eef_quat_xyzw), g, [g[0] - g[1]]]).astype(np.float32)


def rotate_upright(image: np.ndarray) -> np.ndarray:
    """LIBERO renders upside down; this 180-degree rotation is the only place the project flips images."""
    return np.ascontiguousarray(image[::-1, ::-1])
