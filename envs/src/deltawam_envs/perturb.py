"""Built-in robustness perturbations (LIBERO-Plus style), applied to any environment of the package at reset.

Each family moves one thing by an amount that grows linearly with ``severity`` in [0, 1] (0 = the clean scene):
- ``camera``: the agentview camera shifts up to 15 cm and turns up to 15 degrees about a random axis;
- ``lighting``: every light and the headlight get brighter or darker by up to 3x, each light turns up to 45 degrees;
- ``robot_init``: the robot's joints start off their stored positions by Gaussian noise of up to ``robot_init_scale``
  (0.15 rad per LIBERO arm joint, 5 cm per built-in gantry axis) standard deviation.
The draw depends only on (seed, family), so an episode's perturbation is reproducible.
"""

import zlib
from dataclasses import dataclass

import numpy as np

from ._mujoco import mujoco

FAMILIES = ("camera", "lighting", "robot_init")


@dataclass(frozen=True)
class Perturbation:
    family: str
    severity: float = 0.5

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"unknown perturbation family {self.family!r}; valid: {', '.join(FAMILIES)}")
        if not 0.0 <= self.severity <= 1.0:
            raise ValueError(f"severity must be in [0, 1], got {self.severity}")

    def apply(self, env, seed: int | None) -> None:
        model, data = env.mj_model_data()
        base = _originals(env, model)
        rng = np.random.default_rng([0 if seed is None else seed, zlib.crc32(self.family.encode())])
        s = self.severity
        if self.family == "camera":
            cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, env.agent_camera)
            model.cam_pos[cam] = base["cam_pos"][cam] + 0.15 * s * _unit(rng)
            model.cam_quat[cam] = _quat_mul(_axis_quat(_unit(rng), np.deg2rad(15.0) * s), base["cam_quat"][cam])
        elif self.family == "lighting":
            factor = 3.0 ** (s * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0))
            model.light_diffuse[:] = np.clip(base["light_diffuse"] * factor, 0, 1)
            model.light_ambient[:] = np.clip(base["light_ambient"] * factor, 0, 1)
            model.vis.headlight.diffuse[:] = np.clip(base["head_diffuse"] * factor, 0, 1)
            model.vis.headlight.ambient[:] = np.clip(base["head_ambient"] * factor, 0, 1)
            for i in range(model.nlight):
                r = _axis_quat(_unit(rng), np.deg2rad(45.0) * s)
                model.light_dir[i] = _rotate(r, base["light_dir"][i])
        else:
            idx = env.robot_joint_qpos_indices()
            data.qpos[idx] += rng.normal(0.0, env.robot_init_scale * s, size=len(idx))
            data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        env.after_state_edit()


def _originals(env, model) -> dict:
    # Every reset perturbs from the clean values, never from the previous episode's.
    if env.clean_model_values is None:
        env.clean_model_values = {
            "cam_pos": model.cam_pos.copy(),
            "cam_quat": model.cam_quat.copy(),
            "light_diffuse": model.light_diffuse.copy(),
            "light_ambient": model.light_ambient.copy(),
            "light_dir": model.light_dir.copy(),
            "head_diffuse": model.vis.headlight.diffuse.copy(),
            "head_ambient": model.vis.headlight.ambient.copy(),
        }
    return env.clean_model_values


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _axis_quat(axis, angle) -> np.ndarray:  # (w, x, y, z), MuJoCo's order
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * np.asarray(axis)])


def _quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _rotate(q, v) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=np.float64), q)
    return out
