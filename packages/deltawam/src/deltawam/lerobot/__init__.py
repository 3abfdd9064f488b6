"""The LeRobot plugin: policy type `deltawam`. Importing this package registers it; LeRobot's CLIs find it with
`--policy.discover_packages_path=deltawam.lerobot`."""

from deltawam.lerobot.configuration_deltawam import DeltaWAMConfig
from deltawam.lerobot.modeling_deltawam import DeltaWAMPolicy
from deltawam.lerobot.processor_deltawam import make_deltawam_pre_post_processors

__all__ = ["DeltaWAMConfig", "DeltaWAMPolicy", "make_deltawam_pre_post_processors"]
