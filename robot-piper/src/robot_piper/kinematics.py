"""PlaCo IK and FK on the shipped PiPER URDF (meshes stripped, limits corrected, see urdf/piper.urdf)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import placo

from .limits import JOINT_NAMES, SDK_LIMITS, JointLimits

FINGER_JOINTS = ("joint7", "joint8")
FLANGE_FRAME = "link6"


URDF_FILES = {"current": "piper.urdf", "legacy": "piper_pre_s_v163.urdf"}  # see dh.THETA_OFFSET_RAD


def packaged_urdf(variant: str = "current") -> Path:
    return Path(str(resources.files("robot_piper") / "urdf" / URDF_FILES[variant]))


@dataclass(frozen=True)
class KinematicsConfig:
    variant: str = "auto"  # "current" (fw >= S-V1.6-3), "legacy", or "auto": from the firmware read at connect
    urdf_path: str = ""  # empty: the URDF shipped in the package for the variant
    tcp_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.145)  # TCP in the link6 frame; (0, 0, 0) = flange
    limits: JointLimits = field(default_factory=lambda: SDK_LIMITS)
    seed_margin_rad: float = 1e-4  # seeds sit this far inside the limits: PlaCo's bounds are hard (placo #6)
    max_iterations: int = 100
    restarts: int = 32  # random seeds (fixed RNG, so results repeat) tried when the caller's seed does not converge
    position_tolerance_m: float = 1e-4
    orientation_tolerance_rad: float = math.radians(0.05)
    orientation_weight: float = 1.0


@dataclass(frozen=True)
class IKResult:
    q_rad: np.ndarray  # (6,) joint targets inside the limits
    reachable: bool
    position_error_m: float
    orientation_error_rad: float
    iterations: int
    message: str = ""


def _rotation_angle(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


class PiperKinematics:
    """FK of any URDF frame and iterative IK for a TCP pose (4x4, base frame, metres)."""

    def __init__(self, config: KinematicsConfig | None = None):
        self.config = config or KinematicsConfig()
        variant = "current" if self.config.variant == "auto" else self.config.variant
        self.urdf_path = Path(self.config.urdf_path) if self.config.urdf_path else packaged_urdf(variant)
        self.robot = placo.RobotWrapper(str(self.urdf_path), placo.Flags.ignore_collisions)
        lo, hi = self.config.limits.lower(), self.config.limits.upper()
        for name, a, b in zip(JOINT_NAMES, lo, hi, strict=True):
            self.robot.set_joint_limits(name, float(a), float(b))
        for name in FINGER_JOINTS:  # fingers stay mid-stroke so their hard bounds never bind
            self.robot.set_joint(name, 0.0175 if name == "joint7" else -0.0175)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        for name in FINGER_JOINTS:
            self.solver.mask_dof(name)
        self.solver.enable_joint_limits(True)
        self.task = self.solver.add_frame_task(FLANGE_FRAME, np.eye(4))
        self.task.configure("tcp", "soft", 1.0, self.config.orientation_weight)
        self.T_flange_tcp = np.eye(4)
        self.T_flange_tcp[:3, 3] = self.config.tcp_offset_m
        self._parents = self._frame_parents(self.urdf_path)

    @staticmethod
    def _frame_parents(urdf_path: Path) -> dict[str, str]:
        root = ET.parse(urdf_path).getroot()
        return {j.find("child").get("link"): j.find("parent").get("link") for j in root.iter("joint")}

    def clamp_seed(self, q_rad) -> np.ndarray:
        eps = self.config.seed_margin_rad
        q = np.nan_to_num(np.asarray(q_rad, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(q, self.config.limits.lower() + eps, self.config.limits.upper() - eps)

    def _set_q(self, q_rad) -> None:
        for name, v in zip(JOINT_NAMES, q_rad, strict=True):
            self.robot.set_joint(name, float(v))
        self.robot.update_kinematics()

    def _q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(name) for name in JOINT_NAMES])

    def fk(self, q_rad, frame: str = "tcp") -> np.ndarray:
        """4x4 pose of `frame` ('tcp' is the configured TCP offset, any URDF link otherwise)."""
        self._set_q(q_rad)
        T_flange = self.robot.get_T_world_frame(FLANGE_FRAME)
        if frame == "tcp":
            return T_flange @ self.T_flange_tcp
        return self.robot.get_T_world_frame(frame)

    def link_transforms(self, q_rad) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, T_parent_child) for every joint of the URDF tree at q, for a TF tree."""
        self._set_q(q_rad)
        world = {name: self.robot.get_T_world_frame(name) for name in {*self._parents, *self._parents.values()}}
        world["tcp"] = world[FLANGE_FRAME] @ self.T_flange_tcp
        parents = {**self._parents, "tcp": FLANGE_FRAME}
        return [(p, c, np.linalg.solve(world[p], world[c])) for c, p in parents.items()]

    def ik(self, T_target_tcp: np.ndarray, q_seed_rad) -> IKResult:
        """Joint targets (within the limits) that put the TCP at `T_target_tcp`, from a seed that is clamped first;
        if that seed does not converge, from `restarts` random seeds (the converged result closest to the seed)."""
        T_target = np.asarray(T_target_tcp, dtype=float)
        seed = self.clamp_seed(q_seed_rad)
        if T_target.shape != (4, 4) or not np.all(np.isfinite(T_target)):
            return IKResult(seed, False, math.inf, math.inf, 0, "target is not a finite 4x4")
        self.task.T_world_frame = T_target @ np.linalg.inv(self.T_flange_tcp)
        best = self._solve_from(T_target, seed)
        rng = np.random.default_rng(0)
        lo, hi = self.config.limits.lower(), self.config.limits.upper()
        iterations = best.iterations
        for _ in range(self.config.restarts if not best.reachable else 0):
            r = self._solve_from(T_target, self.clamp_seed(rng.uniform(lo, hi)))
            iterations += r.iterations
            if r.reachable:
                best = r
                break
            if r.position_error_m < best.position_error_m:
                best = r
        return IKResult(
            best.q_rad, best.reachable, best.position_error_m, best.orientation_error_rad, iterations, best.message
        )

    def _solve_from(self, T_target: np.ndarray, seed: np.ndarray) -> IKResult:
        self._set_q(seed)
        cfg, message = self.config, ""
        pos_err = rot_err = last_err = math.inf
        iterations = 0
        for iterations in range(1, cfg.max_iterations + 1):  # noqa: B007 (the count is reported)
            try:
                self.solver.solve(True)
            except RuntimeError as e:  # an infeasible QP: report, never raise into a control loop
                message = f"QP failed: {e}"
                break
            self.robot.update_kinematics()
            T = self.robot.get_T_world_frame(FLANGE_FRAME) @ self.T_flange_tcp
            pos_err = float(np.linalg.norm(T[:3, 3] - T_target[:3, 3]))
            rot_err = _rotation_angle(T[:3, :3].T @ T_target[:3, :3])
            if pos_err < cfg.position_tolerance_m and rot_err < cfg.orientation_tolerance_rad:
                break
            err = pos_err + rot_err * 0.1  # 0.1 m per radian: a degree weighs like 1.7 mm
            if iterations % 10 == 0:  # stalled against a limit or out of reach: stop this seed early
                if err > 0.95 * last_err:
                    break
                last_err = err
        q = cfg.limits.clip(self._q())
        reachable = pos_err < cfg.position_tolerance_m * 10 and rot_err < cfg.orientation_tolerance_rad * 10
        if not reachable and not message:
            message = f"unreachable: residual {pos_err * 1000:.1f} mm, {math.degrees(rot_err):.2f} deg"
        return IKResult(q, reachable, pos_err, rot_err, iterations, message)
