"""How a trained `DeltaWAM` is saved and loaded (huggingface_hub's mixin through `PretrainedMixin`): only the trained
parts (DeltaWorld, the Action DiT, the history gate) with the resolved config, the normalisation statistics as
LeRobot's processor files (`policy_preprocessor.json`, `policy_postprocessor.json` and their safetensors, what
LeRobot saves beside a policy), package versions, and the tokenizer when it has no hub id. The frozen backbone,
tokenizer and text encoder load from their own sources. A mixin of `DeltaWAM`, as `TrainingObjective` is."""

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from deltawam_common.files import CONFIG_NAME, WEIGHTS_NAME, load_safetensors, read_json, resolve_file
from deltawam_common.hub import PretrainedMixin, check_state_dict

from deltawam.configuration_deltawam import RUNTIME_FIELDS, WAMConfig
from deltawam.parts import TOKENIZER_DIR, bundled_tokenizer, versions

VERSIONS_NAME = "versions.json"
SAVED_PREFIXES = ("world.", "dit.", "history_gate")  # what a checkpoint's weights hold: every trained part
LEROBOT_CONFIG, LEROBOT_PREFIX = "deltawam.json", "model."  # a LeRobot plugin checkpoint: its WAMConfig, its weights
LEGACY_STATS = {"normalizer.state_mean": ("observation.state", "mean"),
                "normalizer.state_std": ("observation.state", "std"), "normalizer.action_min": ("action", "min"),
                "normalizer.action_max": ("action", "max")}  # fmt: skip


def saved_by_lerobot(model_id: str, **hub: Any) -> bool:
    """A `lerobot-train` checkpoint of the plugin: LeRobot's config.json names the policy type."""
    saved = read_json(resolve_file(model_id, CONFIG_NAME, **hub))
    return isinstance(saved, dict) and saved.get("type") == "deltawam"


def wam_config_name(model_id: str, **hub: Any) -> str:
    """The file of a checkpoint that holds its `WAMConfig`: config.json, or deltawam.json in a lerobot-train folder."""
    return LEROBOT_CONFIG if saved_by_lerobot(model_id, **hub) else CONFIG_NAME


class Checkpoints(PretrainedMixin):
    """`save_pretrained(folder)` / `from_pretrained(folder_or_hub_id, **overrides)` of `DeltaWAM`."""

    def trained_state(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if k.startswith(SAVED_PREFIXES)}

    state_to_save = trained_state  # the frozen backbone, tokenizer and text encoder are loaded from their sources

    def _save_pretrained(self, save_directory: Path) -> None:
        """config.json (resolved) + model.safetensors (DeltaWorld, DiT, gate), the statistics as LeRobot's processor
        files, versions.json (+ tokenizer/ when the tokenizer has no hub id: random, or a local folder)."""
        super()._save_pretrained(save_directory)
        self.normalizer.save(save_directory)
        self.save_companions(save_directory)

    def save_companions(self, save_directory: Path) -> None:
        """What a checkpoint keeps beside its config, weights and processors, so that no training folder is needed
        to act: versions.json, and tokenizer/ when the tokenizer has no hub id (random, or a local folder)."""
        (save_directory / VERSIONS_NAME).write_text(json.dumps(versions(), indent=2) + "\n")
        if self.tokenizer_is_local:  # no hub id to load it from elsewhere: keep a copy
            self.tokenizer.save_pretrained(save_directory / TOKENIZER_DIR)

    @staticmethod
    def saved_config(model_id: str, filename: str = CONFIG_NAME, **hub: Any) -> WAMConfig:
        """The config a checkpoint was saved with (in `filename`), its tokenizer read from the checkpoint's own copy
        if it kept one."""
        config = WAMConfig.load(resolve_file(model_id, filename, **hub))
        bundled = bundled_tokenizer(model_id, **hub)
        return config if bundled is None else dataclasses.replace(config, tokenizer=bundled)

    def load_trained_state(self, state: Mapping[str, torch.Tensor], source: str) -> None:
        """The trained tensors; a checkpoint saved before the statistics moved to the processor files keeps them
        among its weights, and they are used from there."""
        state = dict(state)
        if legacy := {k: state.pop(k) for k in LEGACY_STATS if k in state}:
            stats: dict = {}
            for k, v in legacy.items():
                stats.setdefault(LEGACY_STATS[k][0], {})[LEGACY_STATS[k][1]] = v
            self.normalizer.set_stats(stats)
        check_state_dict(self, state, source, expected=self.trained_state())
        self.load_state_dict(state, strict=False)

    @classmethod
    def _from_pretrained(cls, *, model_id: str, device: str | torch.device = "cpu", revision: str | None = None,
                         cache_dir: Any = None, force_download: bool = False, local_files_only: bool = False,
                         token: Any = None, **overrides: Any) -> Any:  # fmt: skip
        """A trained policy from a save_pretrained folder or hub id, or a checkpoint `lerobot-train` saved with the
        plugin (its statistics from its saved processors, as LeRobot's own commands use them). `overrides`: runtime
        fields (conditioning, future_steps, flow_steps, execute, ensemble_decay, ensemble) or any other WAMConfig
        field that leaves the trained weights' shapes as they are (e.g. backbone=BackboneConfig(...) pointing at a
        local copy)."""
        hub = dict(revision=revision, cache_dir=cache_dir, force_download=force_download,
                   local_files_only=local_files_only, token=token)  # fmt: skip
        name = wam_config_name(model_id, **hub)
        config = cls.saved_config(model_id, name, **hub)
        runtime = {k: overrides.pop(k) for k in list(overrides) if k in RUNTIME_FIELDS}
        if overrides:
            config = dataclasses.replace(config, **overrides)
        model = cls(config, load_world=False)
        state = load_safetensors(resolve_file(model_id, WEIGHTS_NAME, **hub))
        if name == LEROBOT_CONFIG:
            state = {k.removeprefix(LEROBOT_PREFIX): v for k, v in state.items()}
        model.load_trained_state(state, model_id)
        if not model.normalizer.has_stats:  # from the saved preprocessor: ours, or the one lerobot-train saved
            model.normalizer.load(model_id, **hub)
        if runtime:
            model.configure(**runtime)
        return model.to(device).eval()
