"""The frozen parts around DeltaWorld (backbone, tokenizer, text encoder) and how a trained model names them.

A trained model folder holds, beside `model.safetensors` + `config.json`, a `pipeline.json` naming the backbone,
tokenizer and text encoder it was trained with, so `deltaworld predict --world DIR` needs nothing else.
"""

import json
from dataclasses import asdict
from pathlib import Path

import torch
from deltatok.modeling_deltatok import DeltaTok
from deltatok.official import load_tokenizer
from deltawam_common.files import atomic_write, load_safetensors
from deltawam_common.hub import check_state_dict

from deltatok import BackboneConfig, DinoBackbone
from deltaworld.configuration_deltaworld import DeltaWorldConfig, TextEncoderConfig
from deltaworld.language import TextEncoder
from deltaworld.modeling_deltaworld import DeltaWorld, load_official

PIPELINE = "pipeline.json"


def write_pipeline(folder: Path, backbone: BackboneConfig, tokenizer: str, text: TextEncoderConfig, res: int):
    data = {"backbone": asdict(backbone), "tokenizer": tokenizer, "text": asdict(text), "resolution": res}
    atomic_write(folder / PIPELINE, lambda p: Path(p).write_text(json.dumps(data, indent=2) + "\n"))


def read_pipeline(world: str | None) -> dict:
    path = Path(world) / PIPELINE if world else None
    return json.loads(path.read_text()) if path is not None and path.is_file() else {}


def frozen_tokenizer(name: str, device: torch.device) -> DeltaTok:
    """A save_pretrained folder, else official weights (a .bin, a folder holding one, or a hub id such as
    `Amazon-FAR/deltatok-kinetics`, whose repo holds only pytorch_model.bin)."""
    if not name:
        raise ValueError("no tokenizer: set --tokenizer to a DeltaTok folder or official weights (.bin or hub id)")
    return load_tokenizer(name).to(device).eval().requires_grad_(False)


def frozen_backbone(config: BackboneConfig, device: torch.device) -> DinoBackbone:
    return DinoBackbone.from_config(config).to(device)


def text_encoder(config: TextEncoderConfig, device: torch.device) -> TextEncoder | None:
    """The frozen instruction encoder, or None where `config.model` is empty (no language)."""
    return TextEncoder(config).to(device) if config.model else None


def init_world(init: str | None, config: DeltaWorldConfig) -> DeltaWorld:
    """From scratch (None), from a DeltaWorld folder (save_pretrained), or from official weights (a .bin, a folder
    holding one, or a hub id). Weights of parts the source lacks (language, when starting from a video model) keep
    their zero init; every other key must match."""
    model = DeltaWorld(config)
    if init is None:
        return model
    path = Path(init)
    if path.is_dir() and (path / "model.safetensors").is_file():
        state = load_safetensors(path / "model.safetensors")
        if config.text_dim and not any(k.startswith("language.") for k in state):
            state |= {k: v for k, v in model.state_dict().items() if k.startswith("language.")}
        check_state_dict(model, state, init)
        model.load_state_dict(state)
        return model
    official = load_official(init, config)
    return official.train()
