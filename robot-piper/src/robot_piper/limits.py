"""Joint limits of the PiPER: the SDK's soft limits (piper_param_manager.py), not the URDF's (joint1 typo 2.168)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_JOINTS = 6
JOINT_NAMES = tuple(f"joint{i + 1}" for i in range(N_JOINTS))


@dataclass(frozen=True)
class JointLimits:
    lower_rad: tuple[float, ...] = (-2.6179, 0.0, -2.967, -1.745, -1.22, -2.09439)
    upper_rad: tuple[float, ...] = (2.6179, 3.14, 0.0, 1.745, 1.22, 2.09439)
    gripper_max_m: float = 0.07  # total opening of the standard gripper (0.1 m for the large one)

    def lower(self) -> np.ndarray:
        return np.asarray(self.lower_rad, dtype=float)

    def upper(self) -> np.ndarray:
        return np.asarray(self.upper_rad, dtype=float)

    def shrunk(self, margin_rad: float) -> JointLimits:
        """Limits pulled in by `margin_rad`, except the bounds at 0 where J2 and J3 rest: those stay."""
        lo = tuple(v if v == 0.0 else v + margin_rad for v in self.lower_rad)
        hi = tuple(v if v == 0.0 else v - margin_rad for v in self.upper_rad)
        return JointLimits(lo, hi, self.gripper_max_m)

    def clip(self, q_rad: np.ndarray) -> np.ndarray:
        return np.clip(q_rad, self.lower(), self.upper())


SDK_LIMITS = JointLimits()


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box (metres, base frame) that Cartesian targets must lie in."""

    lower_m: tuple[float, float, float] = (-0.65, -0.65, 0.0)
    upper_m: tuple[float, float, float] = (0.65, 0.65, 0.75)

    def contains(self, xyz_m) -> bool:
        p = np.asarray(xyz_m, dtype=float)
        return bool(np.all(p >= self.lower_m) and np.all(p <= self.upper_m))


DEFAULT_WORKSPACE = Workspace()


def firmware_limit_problems(replies: dict) -> list[str]:
    """What is wrong with the 0x473 limits read from the controller (empty when they look sane). Corrupted flash
    (pyAgxArm #55: all limits -0.1 degree on ex-leader/follower S-V1.8-2 arms) must stop an enable."""
    problems = []
    for motor, r in sorted(replies.items()):
        if not r.min_angle_rad < r.max_angle_rad:
            problems.append(f"joint{motor} min {r.min_angle_rad:.3f} >= max {r.max_angle_rad:.3f} rad")
        elif r.max_angle_rad - r.min_angle_rad < 0.5:
            problems.append(f"joint{motor} range only {r.max_angle_rad - r.min_angle_rad:.3f} rad")
        if not 0.0 < r.max_speed_rad_s <= 10.0:
            problems.append(f"joint{motor} max speed {r.max_speed_rad_s:.3f} rad/s")
    return problems
