"""Hugging Face style checkpoints: a folder with ``config.json`` + ``model.safetensors``, written atomically, read from
a local folder or a Hub repository id. Nothing is ever unpickled."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import torch
from deltawam_common.files import load_safetensors, read_json

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.\-]*/[\w.\-]+$")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes to a temporary file beside ``path`` and renames it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp's file is private (0600): give it the mode a plain open would
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def resolve_checkpoint(name_or_path: str | os.PathLike, revision: str | None = None) -> Path:
    """A local folder as is; otherwise a Hub id ("org/name") downloaded with huggingface_hub."""
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        return path
    text = str(name_or_path)
    if path.exists() or not _HUB_ID.match(text) or text.startswith((".", "/", "~")):
        raise FileNotFoundError(f"{text!r} is not a checkpoint folder (with {CONFIG_NAME} and {WEIGHTS_NAME})")
    from huggingface_hub import snapshot_download

    return Path(snapshot_download(repo_id=text, revision=revision, allow_patterns=[CONFIG_NAME, WEIGHTS_NAME]))


class PretrainedMixin:
    """``save_pretrained`` / ``from_pretrained`` for a module with a ``config`` that has ``to_json``/``from_json``."""

    config_class: type

    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        from safetensors.torch import save

        from . import __version__

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().to("cpu").contiguous() for k, v in self.state_dict().items()}
        blob = save(state, metadata={"format": "pt", "action_dit_version": __version__})
        atomic_write_bytes(directory / WEIGHTS_NAME, blob)
        atomic_write_bytes(directory / CONFIG_NAME, (self.config.to_json() + "\n").encode())
        return directory

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | os.PathLike,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        revision: str | None = None,
    ):
        """Loads a folder written by ``save_pretrained`` (or a Hub id); the model comes back in eval mode."""
        folder = resolve_checkpoint(name_or_path, revision)
        for name in (CONFIG_NAME, WEIGHTS_NAME):
            if not (folder / name).is_file():
                raise FileNotFoundError(f"{folder} has no {name}")
        config = cls.config_class.from_dict(read_json(folder / CONFIG_NAME))
        model = cls(config, initialize=False)
        state = load_safetensors(folder / WEIGHTS_NAME)
        expected = set(model.state_dict())
        missing, unexpected = sorted(expected - set(state)), sorted(set(state) - expected)
        if missing or unexpected:
            more = lambda keys: " ..." if len(keys) > 8 else ""  # noqa: E731
            raise ValueError(
                f"{folder / WEIGHTS_NAME} does not match its config: missing {missing[:8]}{more(missing)},"
                f" unexpected {unexpected[:8]}{more(unexpected)}"
            )
        model.load_state_dict(state, strict=True)
        model.to(device=device, dtype=dtype)
        return model.eval()
