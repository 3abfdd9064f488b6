"""`make_deltawam_pre_post_processors`: LeRobot's default pipeline (rename -> batch -> device -> normalise, and
unnormalise -> cpu), normalising as `DeltaWAMConfig.normalization_mapping` says (the state mean/std, actions and the
executed-action history min-max). Their files hold the policy's only copy of the statistics."""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from deltawam.lerobot.configuration_deltawam import DeltaWAMConfig


def make_deltawam_pre_post_processors(
    config: DeltaWAMConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]
]:
    return make_default_pre_post_processors(config, dataset_stats)
