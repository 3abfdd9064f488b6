"""The LeRobot plugin: policy type `deltawam`, env type `deltawam_pickplace` and robot type `deltawam_pickplace` (the
built-in task as a simulated robot, for LeRobot's async robot client). Importing this package registers all three;
LeRobot's CLIs import it through the `lerobot_policy_deltawam` distribution."""

from deltawam.lerobot.configuration_deltawam import DeltaWAMConfig
from deltawam.lerobot.env_deltawam import DeltaWAMPickPlaceEnv
from deltawam.lerobot.modeling_deltawam import DeltaWAMPolicy
from deltawam.lerobot.processor_deltawam import make_deltawam_pre_post_processors
from deltawam.lerobot.robot_deltawam import DeltaWAMPickPlaceRobot, DeltaWAMPickPlaceRobotConfig

__all__ = ["DeltaWAMConfig", "DeltaWAMPickPlaceEnv", "DeltaWAMPickPlaceRobot", "DeltaWAMPickPlaceRobotConfig",
           "DeltaWAMPolicy", "make_deltawam_pre_post_processors"]  # fmt: skip
