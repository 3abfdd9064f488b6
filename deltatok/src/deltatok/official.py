"""Loading the released checkpoints of the official implementation (`Amazon-FAR/deltatok-kinetics`,
`Amazon-FAR/rgb-head-imagenet`).

They are pickled `pytorch_model.bin` dicts, optionally nested under "state_dict", read with
`torch.load(weights_only=True)` (never unpickled). Their names already match this project's modules, except that some
files call the QK-norm weights `q_norm_prerope` / `k_norm_prerope`.
"""

from pathlib import Path

import torch
from deltawam_common.files import resolve_file
from deltawam_common.hub import check_state_dict

from deltatok.backbone import DinoBackbone
from deltatok.configuration_deltatok import DeltaTokConfig, RGBHeadConfig
from deltatok.modeling_deltatok import DeltaTok
from deltatok.modeling_rgb_head import RGBHead

OFFICIAL_FILE = "pytorch_model.bin"
ALIASES = {".attention.q_norm_prerope.": ".attention.q_norm.", ".attention.k_norm_prerope.": ".attention.k_norm."}


def read_official(name_or_path: str | Path, prefix: str = "") -> dict[str, torch.Tensor]:
    """The tensors of an official checkpoint (a .bin file, a folder holding one, or a hub id), `prefix` stripped."""
    path = Path(name_or_path)
    if not path.is_file():
        path = resolve_file(name_or_path, OFFICIAL_FILE)
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{path} holds a {type(state).__name__}, not a state dict")
    return {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}


def canonical_names(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for key, value in state.items():
        for old, new in ALIASES.items():
            key = key.replace(old, new)
        out[key] = value
    return out


def load_official(name_or_path: str | Path, config: DeltaTokConfig | None = None) -> DeltaTok:
    """A DeltaTok with the official weights (the released one is the `paper` size); fails naming mismatched keys."""
    return deltatok_from_state(read_official(name_or_path), config or DeltaTokConfig.paper(), str(name_or_path))


def deltatok_from_state(state: dict[str, torch.Tensor], config: DeltaTokConfig, source: str) -> DeltaTok:
    model = DeltaTok(config)
    state = canonical_names(state)
    check_state_dict(model, state, source)
    model.load_state_dict(state)
    return model.eval()


def load_tokenizer(name_or_path: str | Path, official_config: DeltaTokConfig | None = None) -> DeltaTok:
    """Any DeltaTok: a save_pretrained folder or hub id (model.safetensors + config.json), or official weights (a
    `pytorch_model.bin`, a folder holding one, or a hub id such as `Amazon-FAR/deltatok-kinetics`), which carry no
    config and are read at `official_config` (default: the paper size)."""
    if not str(name_or_path):
        raise ValueError("no tokenizer given: pass a DeltaTok folder, an official .bin, or a hub id")
    path = Path(name_or_path)
    if (path / "model.safetensors").is_file():
        return DeltaTok.from_pretrained(path).eval()
    if path.exists():
        return load_official(path, official_config)
    try:  # a hub id: this project's layout first, then the official one (which has no config.json)
        return DeltaTok.from_pretrained(name_or_path).eval()
    except OSError:
        return load_official(name_or_path, official_config)


def strip_leading_prefix(state: dict[str, torch.Tensor], anchor: str) -> dict[str, torch.Tensor]:
    """Drop the prefix a wrapper put before every name (`model.`, `head.`, ...), found from the key ending in
    `anchor`; a state without such a key is returned as it is, for `check_state_dict` to report."""
    prefix = next((k.removesuffix(anchor) for k in state if k.endswith(anchor)), "")
    return {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}


def load_rgb_head(name_or_path: str | Path, official_config: RGBHeadConfig | None = None,
                  backbone: DinoBackbone | None = None) -> RGBHead:  # fmt: skip
    """Any RGB head: a save_pretrained folder or hub id, or official weights (a `pytorch_model.bin`, a folder holding
    one, or a hub id such as `Amazon-FAR/rgb-head-imagenet`), read at `official_config` (default: the released size).
    With `backbone`, it comes ready to draw that backbone's features (`RGBHead.reads_from`: the width checked, its
    device, its final norm, which no file holds)."""
    head = _read_rgb_head(name_or_path, official_config)
    return head if backbone is None else head.reads_from(backbone)


def _read_rgb_head(name_or_path: str | Path, official_config: RGBHeadConfig | None) -> RGBHead:
    if not str(name_or_path):
        raise ValueError("no RGB head given: pass a head folder, an official .bin, or a hub id")
    path = Path(name_or_path)
    if (path / "model.safetensors").is_file():
        return RGBHead.from_pretrained(path).eval()
    if not path.exists():
        try:  # a hub id: this project's layout first, then the official one (which has no config.json)
            return RGBHead.from_pretrained(name_or_path).eval()
        except OSError:
            pass
    model = RGBHead(official_config or RGBHeadConfig.official())
    state = strip_leading_prefix(read_official(name_or_path), "decoder_embed.weight")
    check_state_dict(model, state, str(name_or_path))
    model.load_state_dict(state)
    return model.eval()
