"""DeltaWAM as a LeRobot policy plugin. LeRobot's command lines (`lerobot-train`, `lerobot-eval`, ...) import this
distribution at start (it is named `lerobot_policy_*`), which registers policy type `deltawam`: its config, and the
policy and processors LeRobot finds beside it by naming convention (`deltawam.lerobot`)."""

from deltawam.lerobot import DeltaWAMConfig, DeltaWAMPolicy, make_deltawam_pre_post_processors

__version__ = "0.1.0"
__all__ = ["DeltaWAMConfig", "DeltaWAMPolicy", "make_deltawam_pre_post_processors"]
