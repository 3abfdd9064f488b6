"""Where each part of a DeltaWAM comes from: the text encoder of a config, the random tokenizer, a checkpoint's own
tokenizer copy, the sources a trained DeltaWorld folder names, and the versions a checkpoint records."""

import contextlib
import dataclasses
import os
import platform
import shutil
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import torch
from deltawam_common.files import CONFIG_NAME, WEIGHTS_NAME, follow_umask, resolve_file
from deltaworld.configuration_deltaworld import DeltaWorldConfig, TextEncoderConfig
from deltaworld.language import TextEncoder, build_tiny_text_encoder, tiny_text_encoder_digest
from deltaworld.pipeline import read_pipeline

from deltatok import BackboneConfig, DeltaTok, DeltaTokConfig
from deltawam.configuration_deltawam import TINY_TEXT, WAMConfig

TOKENIZER_DIR = "tokenizer"  # a checkpoint's own copy of a tokenizer that has no hub id (random or a local folder)
VERSIONED = ("deltawam", "deltatok", "deltaworld", "action-dit", "torch", "transformers", "lerobot")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED:
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


def tiny_text_folder(dim: int, seed: int = 0) -> Path:
    """The tiny random T5 (deltaworld's generator), built once under $DELTAWAM_CACHE (default ~/.cache/deltawam);
    the folder names the generator's digest, so that a changed recipe is never read from an old build."""
    root = Path(os.environ.get("DELTAWAM_CACHE", Path.home() / ".cache" / "deltawam"))
    folder = root / f"tiny-t5-d{dim}-s{seed}-{tiny_text_encoder_digest()}"
    if not (folder / "config.json").is_file():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=".tiny-t5."))
        with torch.random.fork_rng(devices=[]):
            build_tiny_text_encoder(tmp, d_model=dim, seed=seed)
        follow_umask(tmp)
        try:
            os.replace(tmp, folder)
        except OSError:  # another process built it first
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def build_text_encoder(config: TextEncoderConfig, dim: int) -> TextEncoder | None:
    if not config.model:
        return None
    if config.model == TINY_TEXT:
        config = dataclasses.replace(config, model=str(tiny_text_folder(dim)))
    return TextEncoder(config)


def random_tokenizer(config: WAMConfig) -> DeltaTok:
    """The tokenizer of `tokenizer = ""`: `tokenizer_config` with weights drawn from `init_seed` (always the same)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.init_seed)
        return DeltaTok(config.tokenizer_config)


def bundled_tokenizer(name_or_path: str | Path, **hub: Any) -> str | None:
    """The checkpoint's own tokenizer folder, where save_pretrained kept one (a folder, or a hub repo's subfolder at
    the checkpoint's revision: both of its files are fetched, so that it loads as a folder)."""
    try:
        for name in (CONFIG_NAME, WEIGHTS_NAME):
            folder = resolve_file(name_or_path, f"{TOKENIZER_DIR}/{name}", **hub).parent
    except OSError:
        return None
    return str(folder)


def config_from_world(config: WAMConfig, world: str) -> WAMConfig:
    """`config` with the DeltaWorld of a trained folder (deltaworld `train finetune` or `deltawam train world`
    output): its weights as the start, its architecture, and the backbone, tokenizer, text encoder and resolution its
    pipeline.json names."""
    path = Path(world)
    if not (path / CONFIG_NAME).is_file():
        raise FileNotFoundError(f"{world} is not a trained DeltaWorld folder (no {CONFIG_NAME})")
    changes: dict[str, Any] = {"world": str(path), "world_config": DeltaWorldConfig.load(path / CONFIG_NAME)}
    pipeline = read_pipeline(str(path))
    if "backbone" in pipeline:
        changes["backbone"] = BackboneConfig.from_dict(pipeline["backbone"])
    if pipeline.get("tokenizer"):
        changes["tokenizer"] = pipeline["tokenizer"]
        tok_config = Path(pipeline["tokenizer"]) / CONFIG_NAME
        if tok_config.is_file():
            changes["tokenizer_config"] = DeltaTokConfig.load(tok_config)
    if "text" in pipeline:
        text = TextEncoderConfig.from_dict(pipeline["text"])
        if text.model and Path(text.model) == tiny_text_folder(changes["world_config"].text_dim):
            text = dataclasses.replace(text, model=TINY_TEXT)  # rebuilt anywhere, never a machine's path
        changes["text"] = text
    if "resolution" in pipeline:
        changes["resolution"] = int(pipeline["resolution"])
    return dataclasses.replace(config, **changes)
