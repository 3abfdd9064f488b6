"""A LeRobot-shaped `Robot` for the PiPER (no lerobot import here; `robot_piper.lerobot_robot` registers it).

Actions and observations are flat dicts: `joint1.pos` ... `joint6.pos` in radians, `gripper.pos` as the total opening
in metres, and one `(H, W, 3)` uint8 image per camera. `send_action` never blocks on feedback or cameras and returns
what was actually sent (after the safety layer).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cameras import CameraConfig, CameraRig, make_camera
from .limits import JOINT_NAMES
from .safety import SafeArm
from .session import ArmConfig, ArmSession

JOINT_KEYS = tuple(f"{name}.pos" for name in JOINT_NAMES)
GRIPPER_KEY = "gripper.pos"


@dataclass(frozen=True)
class PiperRobotConfig:
    arm: ArmConfig = field(default_factory=ArmConfig)
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    camera_rate_hz: float = 30.0
    include_gripper: bool = True
    gripper_effort_nm: float = 1.0
    gripper_deadband_m: float = 0.0005  # resend the gripper only when its target moves more than this


class PiperRobot:
    name = "piper"

    def __init__(self, config: PiperRobotConfig | None = None):
        self.config = config or PiperRobotConfig()
        self.session: ArmSession | None = None
        self.cameras: CameraRig | None = None
        self._last_gripper_m: float | None = None

    # --- features (valid while disconnected) -----------------------------------------------------------------
    @property
    def _motor_features(self) -> dict[str, type]:
        keys = (*JOINT_KEYS, GRIPPER_KEY) if self.config.include_gripper else JOINT_KEYS
        return dict.fromkeys(keys, float)

    @property
    def observation_features(self) -> dict:
        cams = {name: (c.height, c.width, 3) for name, c in self.config.cameras.items()}
        return {**self._motor_features, **cams}

    @property
    def action_features(self) -> dict:
        return self._motor_features

    # --- lifecycle -------------------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self.session is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # the PiPER's encoders are absolute; zeroing (0x475) is a vendor procedure, not done here

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass  # the control mode is set by SafeArm.enable (MOVE J, position-velocity)

    @property
    def arm(self) -> SafeArm:
        if self.session is None:
            raise ConnectionError(f"{self.name} is not connected")
        return self.session.arm

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise ConnectionError(f"{self.name} is already connected")
        session = ArmSession(self.config.arm).open()
        try:
            session.arm.enable()
            if self.config.cameras:
                cams = [make_camera(c) for c in self.config.cameras.values()]
                self.cameras = CameraRig(cams, self.config.camera_rate_hz).start()
        except BaseException:
            session.close()
            raise
        self.session = session
        self._last_gripper_m = None

    def disconnect(self) -> None:
        """Leaves the arm enabled and held where it is (disabling would drop a raised arm)."""
        if self.cameras is not None:
            self.cameras.stop()
            self.cameras = None
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> PiperRobot:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()

    # --- I/O -------------------------------------------------------------------------------------------------
    def get_observation(self) -> dict:
        snap = self.arm.driver.snapshot()
        if snap.q_rad is None:
            raise ConnectionError("no joint feedback yet")
        obs: dict = {key: float(v) for key, v in zip(JOINT_KEYS, snap.q_rad, strict=True)}
        if self.config.include_gripper:
            obs[GRIPPER_KEY] = float(snap.gripper.opening_m) if snap.gripper else 0.0
        if self.cameras is not None:
            latest = self.cameras.latest()
            for name, cam in self.config.cameras.items():
                frame = latest.get(name)
                obs[name] = frame.image_rgb if frame else np.zeros((cam.height, cam.width, 3), np.uint8)
        return obs

    def send_action(self, action: dict) -> dict:
        missing = [k for k in JOINT_KEYS if k not in action]
        if missing:
            raise ValueError(f"action lacks {missing}")
        cmd = self.arm.move_joints([float(action[k]) for k in JOINT_KEYS])
        sent = {key: float(v) for key, v in zip(JOINT_KEYS, cmd.safe_rad, strict=True)}
        if self.config.include_gripper and GRIPPER_KEY in action:
            target = float(action[GRIPPER_KEY])
            last = self._last_gripper_m
            if last is None or abs(target - last) > self.config.gripper_deadband_m:
                self._last_gripper_m, _ = self.arm.gripper(target, self.config.gripper_effort_nm)
            sent[GRIPPER_KEY] = self._last_gripper_m
        return sent
