"""The SDK's modified-DH forward kinematics (piper_sdk/kinematics/piper_fk.py), the reference the URDF is checked
against and the simulated arm's end-pose feedback."""

from __future__ import annotations

import math

import numpy as np

A_M = (0.0, 0.0, 0.28503, -0.02198, 0.0, 0.0)
ALPHA_RAD = (0.0, -math.pi / 2, 0.0, math.pi / 2, -math.pi / 2, math.pi / 2)
D_M = (0.123, 0.0, 0.0, 0.25075, 0.0, 0.091)
# theta offsets of J2/J3: firmware >= S-V1.6-3 (the SDK default, dh_is_offset=1) and older (dh_is_offset=0)
THETA_OFFSET_RAD = {
    "current": (0.0, math.radians(-172.22), math.radians(-102.78), 0.0, 0.0, 0.0),
    "legacy": (0.0, math.radians(-174.22), math.radians(-100.78), 0.0, 0.0, 0.0),
}


def dh_variant(firmware: str | None) -> str:
    """'legacy' for software versions below S-V1.6-3, 'current' otherwise (and when unknown, as the SDK defaults)."""
    if not firmware or not firmware.startswith("S-V"):
        return "current"
    try:
        major_minor, patch = firmware[3:].split("-")
        version = (*(int(v) for v in major_minor.split(".")), int(patch))
    except ValueError:
        return "current"
    return "legacy" if version < (1, 6, 3) else "current"


def _link(alpha: float, a: float, theta: float, d: float) -> np.ndarray:
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_fk(q_rad, variant: str = "current") -> np.ndarray:
    """4x4 pose of link6 (the flange) in the base frame, metres."""
    offsets = THETA_OFFSET_RAD[variant]
    T = np.eye(4)
    for i in range(6):
        T = T @ _link(ALPHA_RAD[i], A_M[i], float(q_rad[i]) + offsets[i], D_M[i])
    return T


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Euler XYZ extrinsic angles (R = Rz*Ry*Rx), the PiPER's pose convention, radians."""
    ry = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    rx = math.atan2(R[2, 1], R[2, 2])
    rz = math.atan2(R[1, 0], R[0, 0])
    return np.array([rx, ry, rz])


def matrix_from_rpy(rpy_rad) -> np.ndarray:
    rx, ry, rz = (float(v) for v in rpy_rad)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose_matrix(xyz_m, rpy_rad) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_rpy(rpy_rad)
    T[:3, 3] = np.asarray(xyz_m, dtype=float)
    return T


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) unit quaternion of a rotation matrix (Shepperd's method, stable near 180 degrees)."""
    t = np.trace(R)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)
