"""The LeRobot plugin: policy type `deltawam` and env type `deltawam_pickplace`. Importing this package registers
both; LeRobot's CLIs import it through the `lerobot_policy_deltawam` distribution."""

from deltawam.lerobot.configuration_deltawam import DeltaWAMConfig
from deltawam.lerobot.env_deltawam import DeltaWAMPickPlaceEnv
from deltawam.lerobot.modeling_deltawam import DeltaWAMPolicy
from deltawam.lerobot.processor_deltawam import make_deltawam_pre_post_processors

__all__ = ["DeltaWAMConfig", "DeltaWAMPickPlaceEnv", "DeltaWAMPolicy", "make_deltawam_pre_post_processors"]
