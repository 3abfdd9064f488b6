"""LeRobot `Robot` of the PiPER: a thin adapter over `robot_piper.robot.PiperRobot`."""

from __future__ import annotations

from lerobot.robots.robot import Robot

from ..robot import PiperRobot
from .config_piper import PiperConfig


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
