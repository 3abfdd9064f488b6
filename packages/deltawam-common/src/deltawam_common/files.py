"""Reading the files a user hands a command. A library's own error ("incomplete metadata", "Expecting value: line 1")
does not say which file; these do, and what to do about it."""

from __future__ import annotations

import json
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
