"""The PiPER as a LeRobot robot (needs `robot-piper[lerobot]`): `--robot.type=piper` after
`--robot.discover_packages_path=robot_piper.lerobot_robot` (or importing this module)."""

from .config_piper import PiperConfig
from .piper import Piper

__all__ = ["Piper", "PiperConfig"]
