"""How a trained `DeltaWAM` is saved and loaded (huggingface_hub's mixin through `PretrainedMixin`): only the trained
parts (DeltaWorld, the Action DiT, the history gate, the normaliser's statistics) with the resolved config, the
statistics and package versions as JSON beside them, and the tokenizer when it has no hub id. The frozen backbone,
tokenizer and text encoder load from their own sources. A mixin of `DeltaWAM`, as `TrainingObjective` is."""

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from deltawam_common.files import CONFIG_NAME, WEIGHTS_NAME, load_safetensors, resolve_file
from deltawam_common.hub import PretrainedMixin, check_state_dict

from deltawam.configuration_deltawam import RUNTIME_FIELDS, WAMConfig
from deltawam.parts import TOKENIZER_DIR, bundled_tokenizer, versions

STATS_NAME, VERSIONS_NAME = "stats.json", "versions.json"
SAVED_PREFIXES = ("world.", "dit.", "history_gate", "normalizer.")  # what a checkpoint holds: every trained part


class Checkpoints(PretrainedMixin):
    """`save_pretrained(folder)` / `from_pretrained(folder_or_hub_id, **overrides)` of `DeltaWAM`."""

    def trained_state(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if k.startswith(SAVED_PREFIXES)}

    state_to_save = trained_state  # the frozen backbone, tokenizer and text encoder are loaded from their sources

    def _save_pretrained(self, save_directory: Path) -> None:
        """config.json (resolved) + model.safetensors (DeltaWorld, DiT, gate, statistics), and stats.json +
        versions.json (+ tokenizer/ when the tokenizer has no hub id: random, or a local folder)."""
        super()._save_pretrained(save_directory)
        self.save_companions(save_directory)

    def save_companions(self, save_directory: Path) -> None:
        """What a checkpoint keeps beside its config and weights, so that no training folder is needed to act:
        stats.json, versions.json, and tokenizer/ when the tokenizer has no hub id (random, or a local folder)."""
        (save_directory / STATS_NAME).write_text(json.dumps(self.normalizer.stats(), indent=2) + "\n")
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
        check_state_dict(self, state, source, expected=self.trained_state())
        self.load_state_dict(dict(state), strict=False)

    @classmethod
    def _from_pretrained(cls, *, model_id: str, device: str | torch.device = "cpu", revision: str | None = None,
                         cache_dir: Any = None, force_download: bool = False, local_files_only: bool = False,
                         token: Any = None, **overrides: Any) -> Any:  # fmt: skip
        """A trained policy from a save_pretrained folder or hub id. `overrides`: runtime fields (conditioning,
        future_steps, flow_steps, execute, ensemble_decay, ensemble) or any other WAMConfig field that leaves the
        trained weights' shapes as they are (e.g. backbone=BackboneConfig(...) pointing at a local copy)."""
        hub = dict(revision=revision, cache_dir=cache_dir, force_download=force_download,
                   local_files_only=local_files_only, token=token)  # fmt: skip
        config = cls.saved_config(model_id, **hub)
        runtime = {k: overrides.pop(k) for k in list(overrides) if k in RUNTIME_FIELDS}
        if overrides:
            config = dataclasses.replace(config, **overrides)
        model = cls(config, load_world=False)
        model.load_trained_state(load_safetensors(resolve_file(model_id, WEIGHTS_NAME, **hub)), model_id)
        if runtime:
            model.configure(**runtime)
        return model.to(device).eval()
