"""What the policy does to its inputs and outputs: frames to its square resolution, the state standardised and the
actions min-max scaled to [-1, 1] by the dataset's statistics (DESIGN.md section 2), by LeRobot's normaliser steps
and saved as LeRobot's processor files."""

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.processor import (
    NormalizerProcessorStep,
    PolicyProcessorPipeline,
    TransitionKey,
    UnnormalizerProcessorStep,
    create_transition,
)
from torch import nn


def fit_resolution(frames: torch.Tensor, resolution: int) -> torch.Tensor:
    """uint8 (..., 3, H, W) square frames at `resolution` (bilinear, antialiased, when they are another size; the
    official LIBERO recipe upsamples 256 -> 512 the same way). Non-square frames are refused: crop them first."""
    h, w = frames.shape[-2:]
    if (h, w) == (resolution, resolution):
        return frames
    if h != w:
        raise ValueError(f"frames are {h}x{w}: crop them square (the policy runs at {resolution}x{resolution})")
    lead = frames.shape[:-3]
    x = frames.reshape(-1, 3, h, w).float()
    x = nn.functional.interpolate(x, size=(resolution, resolution), mode="bilinear", antialias=True)
    return x.round().clamp(0, 255).to(torch.uint8).reshape(*lead, 3, resolution, resolution)


NORM_MAP = {FeatureType.STATE: NormalizationMode.MEAN_STD, FeatureType.ACTION: NormalizationMode.MIN_MAX}
STATE, ACTION = "observation.state", "action"
PREPROCESSOR, POSTPROCESSOR = "policy_preprocessor", "policy_postprocessor"  # LeRobot's pipeline names
USED_STATS = {STATE: ("mean", "std"), ACTION: ("min", "max")}


class Normalizer(nn.Module):
    """The policy's normalisation as LeRobot's own processor steps (`NormalizerProcessorStep` for the state and the
    executed actions, `UnnormalizerProcessorStep` for predicted actions, `NORM_MAP`): the statistics and the
    arithmetic are LeRobot's, saved as the processor files LeRobot writes beside a policy and read back from them.
    Identity until `set_stats`; the LeRobot plugin leaves it so, as its processors normalise outside the policy."""

    def __init__(self, state_dim: int, action_dim: int):
        super().__init__()
        self.features = {STATE: PolicyFeature(FeatureType.STATE, (state_dim,)),
                         ACTION: PolicyFeature(FeatureType.ACTION, (action_dim,))}  # fmt: skip
        self._build({})

    def _build(self, stats: dict) -> None:
        self.normalize = NormalizerProcessorStep(features=self.features, norm_map=NORM_MAP, stats=stats)
        self.unnormalize = UnnormalizerProcessorStep(features={ACTION: self.features[ACTION]}, norm_map=NORM_MAP,
                                                     stats={k: v for k, v in stats.items() if k == ACTION})  # fmt: skip

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """From LeRobot's `meta.stats` layout: {"observation.state": {"mean", "std"}, "action": {"min", "max"}}."""
        kept: dict[str, dict[str, np.ndarray]] = {}
        for key, names in USED_STATS.items():
            width = self.features[key].shape[0]
            for name in names:
                if key not in stats or name not in stats[key]:
                    raise KeyError(f"normalisation statistics lack {key}.{name} (have {sorted(stats)})")
                value = np.asarray(torch.as_tensor(stats[key][name]).cpu(), dtype=np.float32).reshape(-1)
                if value.shape != (width,):
                    raise ValueError(f"{key}.{name} has {value.size} values, the model expects {width}")
                if not np.isfinite(value).all():
                    raise ValueError(f"{key}.{name} contains NaN or Inf")
                kept.setdefault(key, {})[name] = value
        self._build(kept)

    def stats(self) -> dict[str, dict[str, list[float]]]:
        return {k: {n: np.asarray(v).tolist() for n, v in s.items()} for k, s in self.normalize.stats.items()}

    @property
    def has_stats(self) -> bool:
        return bool(self.normalize.stats)

    def save(self, folder: Path) -> None:
        """The two pipelines as LeRobot saves a policy's processors (a JSON and a safetensors per pipeline)."""
        PolicyProcessorPipeline(steps=[self.normalize], name=PREPROCESSOR).save_pretrained(folder)
        PolicyProcessorPipeline(steps=[self.unnormalize], name=POSTPROCESSOR).save_pretrained(folder)

    def load(self, model_id: str, **hub: Any) -> None:
        """The statistics of the normaliser step of a saved preprocessor: ours, or one `lerobot-train` saved."""
        pipeline = PolicyProcessorPipeline.from_pretrained(model_id, config_filename=f"{PREPROCESSOR}.json", **hub)
        steps = [s for s in pipeline.steps if isinstance(s, NormalizerProcessorStep)]
        if len(steps) != 1:
            raise ValueError(f"{model_id}: {PREPROCESSOR}.json holds {len(steps)} normaliser steps, not one")
        modes = {t: steps[0].norm_map.get(t, NormalizationMode.IDENTITY) for t in NORM_MAP}
        if modes != NORM_MAP:
            raise ValueError(f"{model_id}: its preprocessor normalises {modes}; the policy was built for {NORM_MAP}")
        if steps[0].stats:  # a policy never given statistics saved the identity
            self.set_stats(steps[0].stats)

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        return self.normalize(create_transition(observation={STATE: state}))[TransitionKey.OBSERVATION][STATE]

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.normalize(create_transition(action=actions))[TransitionKey.ACTION]

    def unnormalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.unnormalize(create_transition(action=actions))[TransitionKey.ACTION]
