"""Checkpoints as Hugging Face folders (config.json + model.safetensors) on huggingface_hub's `ModelHubMixin`: one
`save_pretrained` / `from_pretrained` / `push_to_hub` for every model of the house. A folder is written aside and
swapped in whole, so a crash leaves the old checkpoint or the new one, never a mix of both. Nothing is unpickled."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Self

from huggingface_hub import ModelHubMixin

from deltawam_common.files import CONFIG_NAME, WEIGHTS_NAME, load_safetensors, read_json, replaced_folder, resolve_file


def check_state_dict(model: Any, state: Mapping[str, Any], source: str, expected: Mapping[str, Any] | None = None):
    """Fail naming every missing, unexpected or mis-shaped key of `state` against `expected` (the model's whole
    state_dict unless given)."""
    own = model.state_dict() if expected is None else expected
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f"{k}: {tuple(state[k].shape)} vs {tuple(v.shape)}" for k, v in own.items()
              if k in state and state[k].shape != v.shape]  # fmt: skip
    if missing or unexpected or shapes:
        lines = [f"{source} does not match {type(model).__name__}:"]
        for label, items in (("missing", missing), ("unexpected", unexpected), ("shape (file vs model)", shapes)):
            if items:
                more = " ..." if len(items) > 12 else ""
                lines.append(f"  {label} ({len(items)}): " + ", ".join(items[:12]) + more)
        raise ValueError("\n".join(lines))


class PretrainedMixin(ModelHubMixin):
    """For an nn.Module built from one `config_class` dataclass (with `to_dict` / `from_dict`). Subclasses that save
    more than their weights and config extend `_save_pretrained` / `_from_pretrained`, as ModelHubMixin intends."""

    config_class: ClassVar[type]

    def save_pretrained(self, save_directory: str | Path, *, repo_id: str | None = None, push_to_hub: bool = False,
                        **push_kwargs: Any) -> Path:  # fmt: skip
        """Writes the folder aside and swaps it in; `push_to_hub` then uploads it (ModelHubMixin.push_to_hub)."""
        folder = Path(save_directory)
        push_kwargs.pop("config", None)  # ModelHubMixin.push_to_hub passes its own; ours is self.config
        push_kwargs.pop("model_card_kwargs", None)
        with replaced_folder(folder) as tmp:
            self._save_pretrained(tmp)
        if push_to_hub:
            self.push_to_hub(repo_id or folder.name, **push_kwargs)
        return folder

    def _save_pretrained(self, save_directory: Path) -> None:
        from safetensors.torch import save_file

        state = {k: v.detach().contiguous().cpu() for k, v in self.state_to_save().items()}
        save_file(state, str(save_directory / WEIGHTS_NAME), metadata={"format": "pt"})
        (save_directory / CONFIG_NAME).write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")

    def state_to_save(self) -> Mapping[str, Any]:
        return self.state_dict()

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | Path, *, force_download: bool = False,
                        token: str | bool | None = None, cache_dir: str | Path | None = None,
                        local_files_only: bool = False, revision: str | None = None,
                        **model_kwargs: Any) -> Self:  # fmt: skip
        """A model from a save_pretrained folder or hub id, in eval mode. The config is read by the class's own
        `from_dict`, which refuses unknown fields and builds nested configs (ModelHubMixin's reading would drop the
        first and leave the second as dicts)."""
        return cls._from_pretrained(model_id=str(pretrained_model_name_or_path), revision=revision,
                                    cache_dir=cache_dir, force_download=force_download,
                                    local_files_only=local_files_only, token=token, **model_kwargs)  # fmt: skip

    @classmethod
    def _from_pretrained(cls, *, model_id: str, map_location: str = "cpu", **hub: Any) -> Self:
        config = cls.config_class.from_dict(read_json(resolve_file(model_id, CONFIG_NAME, **hub)))
        model = cls.for_loading(config)
        state = load_safetensors(resolve_file(model_id, WEIGHTS_NAME, **hub), device=str(map_location))
        check_state_dict(model, state, model_id)
        model.load_state_dict(state)
        return model.eval()

    @classmethod
    def for_loading(cls, config: Any) -> Self:
        """The model whose weights are about to be loaded (a subclass may skip initialising them)."""
        return cls(config)
