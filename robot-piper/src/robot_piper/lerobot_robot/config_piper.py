"""LeRobot config of the PiPER (`--robot.type=piper`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.robots.config import RobotConfig

from ..cameras import CameraConfig
from ..driver import BusConfig
from ..robot import PiperRobotConfig
from ..safety import SafetyConfig
from ..session import ArmConfig


@RobotConfig.register_subclass("piper")
@dataclass(kw_only=True)
class PiperConfig(RobotConfig):
    robot: str = "piper"  # or "piper-sim"
    interface: str = "socketcan"
    channel: str = "can0"
    speed_pct: int = 50
    max_step_rad: float = 0.05
    max_speed_rad_s: float = 1.0
    feedback_timeout_s: float = 0.05
    include_gripper: bool = True
    cameras: dict[str, CameraConfig] = field(default_factory=dict)

    def robot_config(self) -> PiperRobotConfig:
        safety = SafetyConfig(
            speed_pct=self.speed_pct,
            max_step_rad=self.max_step_rad,
            max_speed_rad_s=self.max_speed_rad_s,
            feedback_timeout_s=self.feedback_timeout_s,
        )
        arm = ArmConfig(robot=self.robot, bus=BusConfig(self.interface, self.channel), safety=safety)
        return PiperRobotConfig(arm=arm, cameras=dict(self.cameras), include_gripper=self.include_gripper)
