"""Reading the files a user hands a command, and writing files so that a crash never leaves half of one. A library's
own error ("incomplete metadata", "Expecting value: line 1") does not say which file; these do, and what to do about
it."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class BadInput(ValueError):
    """A file or folder given to a command that cannot be used; the message names it."""


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BadInput(f"{path}: a folder, where a JSON file was expected") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadInput(f"{path}: not valid JSON ({e}); was it cut off while being written?") from None


def load_safetensors(path: str | Path, device: str = "cpu") -> dict:
    """The tensors of a `.safetensors` file (needs torch, which every package that stores weights has)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    try:
        return load_file(str(path), device=device)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except SafetensorError as e:
        raise BadInput(f"{path}: not a whole safetensors file ({e}); save or download it again") from None


def follow_umask(path: str | Path) -> None:
    """Give a file, or a folder and everything in it, the modes a plain `open` / `mkdir` would have (0644 / 0755
    under umask 022): what `mkstemp` and `mkdtemp` make is private (0600 / 0700), and it keeps that mode when it is
    renamed into place."""
    mask = os.umask(0)
    os.umask(mask)
    path = Path(path)
    for p in [path, *path.rglob("*")] if path.is_dir() else [path]:
        if not p.is_symlink():
            os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~mask)


def atomic_write(path: str | Path, write: Callable[[str], Any]) -> None:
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


@contextmanager
def replaced_folder(folder: str | Path) -> Iterator[Path]:
    """Yields an empty folder beside `folder`; when the block ends without an error it replaces `folder` whole."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        yield tmp
        follow_umask(tmp)
        old = None
        if folder.exists():
            old = folder.parent / f".{folder.name}.old-{os.getpid()}"
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


WEIGHTS_NAME, CONFIG_NAME = "model.safetensors", "config.json"
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.\-]*/[\w.\-]+$")


def resolve_file(name_or_path: str | Path, filename: str, **hub: Any) -> Path:
    """A file of a local folder, or of a hub repo through `hf_hub_download` (`hub`: its revision, cache_dir, token,
    force_download, local_files_only), with an error that says which and what to do."""
    folder = Path(name_or_path).expanduser()
    text = str(name_or_path)
    if folder.is_dir():
        if not (folder / filename).is_file():
            raise FileNotFoundError(f"{folder} has no {filename}")
        return folder / filename
    if folder.exists() or not _HUB_ID.match(text) or text.startswith((".", "/", "~")):
        raise FileNotFoundError(f"{text!r} is not a checkpoint folder (one with {filename}) nor a hub id")
    from huggingface_hub import hf_hub_download

    try:
        return Path(hf_hub_download(text, filename, **hub))
    except Exception as err:
        raise OSError(
            f"could not get {filename} of '{text}': not a local folder, and the hub is unreachable or the repo does "
            f"not exist ({type(err).__name__}: {err}). Pass a local folder that holds {filename}."
        ) from err
