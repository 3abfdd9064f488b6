"""The PiPER as the policy sees it: observations from the arm and cameras, actions into the safety layer.

Convention (the paper's real-robot setup, and robot_piper's LeRobot `PiperRobot` features, so that a dataset recorded
through it trains a policy this runs): state (7,) = joint1..joint6 positions (rad) + gripper opening (m); action (7,) =
six absolute joint-position targets (rad) + the gripper opening target (m). Frames are centre-cropped and resized to the
policy's resolution exactly as training crops dataset frames (`deltaworld.data.center_resize`).

Every motion goes through `robot_piper.safety.SafeArm.move_joints` / `.gripper` (limits, slew, watchdog, clamps
logged with raw and safe values). `--dry-run` computes the same safe targets with the safety layer's own `JointFilter`
from the measured position and sends nothing (the arm is not even enabled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from deltaworld.data import center_resize
from robot_piper.cameras import CameraRig
from robot_piper.limits import N_JOINTS
from robot_piper.safety import SafeArm

STATE_DIM = ACTION_DIM = N_JOINTS + 1
GRIPPER = N_JOINTS  # index of the gripper in state and action


def square(image: np.ndarray, resolution: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (resolution, resolution, 3): the centre crop and resize training applies to dataset frames
    (deltaworld.data.center_resize), so the policy sees at deployment what it saw in training."""
    frames = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None]
    return center_resize(frames, resolution)[0].permute(1, 2, 0).numpy()


@dataclass(frozen=True)
class Sent:
    joints_raw: np.ndarray
    joints_safe: np.ndarray
    gripper_raw_m: float
    gripper_safe_m: float
    clamps: tuple
    sent: bool

    def action(self) -> np.ndarray:
        """What was executed (or would have been), in the action convention: safe joints + safe gripper."""
        return np.append(self.joints_safe, self.gripper_safe_m).astype(np.float32)


class PiperIO:
    """Reads observations and sends (or, dry, only computes) safe targets."""

    def __init__(self, arm: SafeArm, cameras: CameraRig, camera_names: tuple[str, ...], resolution: int,
                 dry_run: bool, gripper_effort_nm: float = 1.0, gripper_deadband_m: float = 0.0005):  # fmt: skip
        self.arm, self.cameras, self.camera_names, self.resolution = arm, cameras, camera_names, resolution
        self.dry_run, self.gripper_effort_nm, self.gripper_deadband_m = dry_run, gripper_effort_nm, gripper_deadband_m
        self._last_gripper_m: float | None = None
        self._dry_target: np.ndarray | None = None
        self._dry_t: float | None = None
        self.captured_ns: dict[str, int] = {}  # capture time of each camera's frame in the last observation

    def state(self) -> tuple[np.ndarray, float]:
        snap = self.arm.driver.snapshot()
        if snap.q_rad is None:
            raise ConnectionError("no joint feedback from the arm")
        return np.asarray(snap.q_rad, dtype=float), float(snap.gripper.opening_m) if snap.gripper else 0.0

    def observation(self, instruction: str) -> dict:
        q, g = self.state()
        latest = self.cameras.latest()
        missing = [c for c in self.camera_names if c not in latest]
        if missing:
            errors = {c: self.cameras.errors.get(c, "no frame yet") for c in missing}
            raise ConnectionError(f"no frame from camera(s) {errors}")
        obs: dict = {c: square(latest[c].image_rgb, self.resolution) for c in self.camera_names}
        self.captured_ns = {c: latest[c].t_ns for c in self.camera_names}
        obs["state"] = np.append(q, g).astype(np.float32)
        obs["instruction"] = instruction
        return obs

    def send(self, action: np.ndarray, now_s: float) -> Sent:
        """Joint targets action[:6] (rad) and gripper action[6] (m) through the safety layer (or, dry, its filter)."""
        a = np.asarray(action, dtype=float)
        joints, gripper = a[:N_JOINTS], float(a[GRIPPER])
        if self.dry_run:
            if self._dry_target is None:
                self._dry_target = self.arm.config.limits.clip(self.state()[0])
                self._dry_t = now_s
            cmd = self.arm.filter(joints, self._dry_target, now_s - self._dry_t)
            self._dry_target, self._dry_t = cmd.safe_rad, now_s
            g_safe = min(max(gripper, 0.0), self.arm.config.limits.gripper_max_m) if np.isfinite(gripper) else 0.0
            return Sent(cmd.raw_rad, cmd.safe_rad, gripper, g_safe, cmd.clamps, False)
        cmd = self.arm.move_joints(joints)
        g_safe = self._last_gripper_m
        if g_safe is None or abs(gripper - g_safe) > self.gripper_deadband_m:
            g_safe, _ = self.arm.gripper(gripper, self.gripper_effort_nm)
            self._last_gripper_m = g_safe
        return Sent(cmd.raw_rad, cmd.safe_rad, gripper, g_safe, cmd.clamps, True)
