"""`save_pretrained` / `from_pretrained` in the Hugging Face layout (model.safetensors + config.json), atomic writes."""

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Self

import torch
from deltawam_common.files import load_safetensors
from safetensors.torch import save_file

WEIGHTS_NAME, CONFIG_NAME = "model.safetensors", "config.json"


def follow_umask(path: str | Path) -> None:
    """Give a file, or a folder and everything in it, the modes a plain `open` / `mkdir` would have (0644 / 0755
    under umask 022): what `mkstemp` and `mkdtemp` make is private (0600 / 0700), and it keeps that mode when it is
    renamed into place."""
    mask = os.umask(0)
    os.umask(mask)
    path = Path(path)
    paths = [path, *path.rglob("*")] if path.is_dir() else [path]
    for p in paths:
        if not p.is_symlink():
            os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~mask)


def atomic_write(path: str | Path, write: Any) -> None:
    """Call `write(tmp_path)` and move the result into place, so `path` is never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        follow_umask(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def resolve_file(name_or_path: str | Path, filename: str) -> Path:
    """A file of a local folder, or of a hub repo (from the local cache when offline, with a clear error otherwise)."""
    folder = Path(name_or_path)
    if folder.is_dir():
        path = folder / filename
        if not path.is_file():
            raise FileNotFoundError(f"{folder} has no {filename}")
        return path
    from huggingface_hub import hf_hub_download

    try:
        return Path(hf_hub_download(str(name_or_path), filename))
    except Exception as err:
        raise OSError(
            f"could not get {filename} of '{name_or_path}': not a local folder, and the hub is unreachable or the "
            f"repo does not exist ({type(err).__name__}: {err}). Pass a local folder that holds {filename}."
        ) from err


def check_state_dict(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """Fail naming every missing, unexpected or mis-shaped key."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in own.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unexpected or shapes:
        lines = [f"{source} does not match {type(model).__name__}:"]
        for label, items in (("missing", missing), ("unexpected", unexpected), ("shape (file vs model)", shapes)):
            if items:
                lines.append(
                    f"  {label} ({len(items)}): " + ", ".join(items[:12]) + (" ..." if len(items) > 12 else "")
                )
        raise ValueError("\n".join(lines))


class PretrainedMixin:
    """For an nn.Module whose __init__ takes one `config_class` dataclass (a JsonConfig)."""

    config_class: Any

    def save_pretrained(self, folder: str | Path) -> None:
        folder = Path(folder)
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}  # type: ignore[attr-defined]
        atomic_write(folder / WEIGHTS_NAME, lambda tmp: save_file(state, tmp, metadata={"format": "pt"}))
        config = json.dumps(self.config.to_dict(), indent=2) + "\n"  # type: ignore[attr-defined]
        atomic_write(folder / CONFIG_NAME, lambda tmp: Path(tmp).write_text(config))

    @classmethod
    def from_pretrained(cls, name_or_path: str | Path, map_location: str | torch.device = "cpu") -> Self:
        config = cls.config_class.load(resolve_file(name_or_path, CONFIG_NAME))
        model = cls(config)  # type: ignore[call-arg]
        state = load_safetensors(resolve_file(name_or_path, WEIGHTS_NAME), device=str(map_location))
        check_state_dict(model, state, str(name_or_path))  # type: ignore[arg-type]
        model.load_state_dict(state)  # type: ignore[attr-defined]
        return model
