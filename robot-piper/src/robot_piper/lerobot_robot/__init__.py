"""The PiPER as a LeRobot robot (needs `robot-piper[lerobot]`): `--robot.type=piper` after
`--robot.discover_packages_path=robot_piper.lerobot_robot` (or importing this module)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

from ..cameras import CameraConfig
from ..driver import BusConfig
from ..robot import PiperRobot, PiperRobotConfig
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
    include_gripper: bool = True
    cameras: dict[str, CameraConfig] = field(default_factory=dict)

    def robot_config(self) -> PiperRobotConfig:
        safety = SafetyConfig(
            speed_pct=self.speed_pct, max_step_rad=self.max_step_rad, max_speed_rad_s=self.max_speed_rad_s
        )
        arm = ArmConfig(robot=self.robot, bus=BusConfig(self.interface, self.channel), safety=safety)
        return PiperRobotConfig(arm=arm, cameras=dict(self.cameras), include_gripper=self.include_gripper)


class Piper(Robot):
    config_class = PiperConfig
    name = "piper"

    def __init__(self, config: PiperConfig):
        super().__init__(config)
        self.config = config
        self.impl = PiperRobot(config.robot_config())

    @property
    def observation_features(self) -> dict:
        return self.impl.observation_features

    @property
    def action_features(self) -> dict:
        return self.impl.action_features

    @property
    def is_connected(self) -> bool:
        return self.impl.is_connected

    @property
    def is_calibrated(self) -> bool:
        return self.impl.is_calibrated

    def connect(self, calibrate: bool = True) -> None:
        self.impl.connect(calibrate)

    def calibrate(self) -> None:
        self.impl.calibrate()

    def configure(self) -> None:
        self.impl.configure()

    def get_observation(self) -> dict:
        return self.impl.get_observation()

    def send_action(self, action: dict) -> dict:
        return self.impl.send_action(action)

    def disconnect(self) -> None:
        self.impl.disconnect()
