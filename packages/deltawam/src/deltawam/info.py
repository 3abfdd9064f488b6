"""`deltawam info`: the configuration and the parameter counts of a DeltaWAM, total and trainable per stage and part.

The model is built on PyTorch's meta device (shapes only, nothing allocated, nothing downloaded): the backbone from its
architecture fields, the tokenizer and DeltaWorld from their configs, the text encoder from its architecture (T5-base
is known here; a local folder's config.json is read). For `paper` the figures are compared with the paper's claims.
"""

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch
from deltaworld.configuration_deltaworld import T5_BASE
from torch import nn

from deltawam.configs import InfoConfig
from deltawam.configuration_deltawam import TINY_TEXT, WAMConfig
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.parts import tiny_text_folder

PAPER_TOTAL, PAPER_TRAINABLE = 725e6, 120.3e6
# google-t5/t5-base, encoder side (transformers' T5Config fields), so that the count needs no download
T5_BASE_ARCH = {"vocab_size": 32128, "d_model": 768, "d_kv": 64, "d_ff": 3072, "num_layers": 12, "num_heads": 12}


class ShapeOnlyText(nn.Module):
    """A frozen T5 encoder of the named architecture, for counting (never run)."""

    def __init__(self, model: str, dim: int):
        super().__init__()
        from transformers import T5Config, T5EncoderModel

        if model == T5_BASE:
            config = T5Config(**T5_BASE_ARCH)
        else:
            folder = tiny_text_folder(dim) if model == TINY_TEXT else Path(model)
            config = T5Config.from_pretrained(folder)
        self.encoder = T5EncoderModel(config)
        self.dim = int(config.d_model)


def counting_config(config: WAMConfig) -> WAMConfig:
    """The same architecture with every part built from its config (no weights are read)."""
    backbone = dataclasses.replace(config.backbone, random_init=True)
    return dataclasses.replace(config, backbone=backbone, tokenizer="", world="")


def parameter_counts(model: DeltaWAM) -> dict[str, Any]:
    """Total per part, and trainable per stage (stage 1: DeltaWorld; stage 2: the DiT + the history gate)."""
    count = lambda m: sum(p.numel() for p in m.parameters()) if m is not None else 0  # noqa: E731
    parts = {
        "backbone": count(model.backbone),
        "tokenizer": count(model.tokenizer),
        "world": count(model.world),
        "text": count(model.text),
        "dit": count(model.dit),
        "history_gate": model.history_gate.numel(),
    }
    return {
        "parts": parts,
        "total": sum(parts.values()),
        "trainable": {"world": parts["world"], "policy": parts["dit"] + parts["history_gate"]},
        "dit_parts": dict(model.dit.num_parameters_by_part()),
    }


def count(config: WAMConfig) -> dict[str, Any]:
    with torch.device("meta"):  # built here, not moved here: moving would untie T5's tied embeddings
        text = ShapeOnlyText(config.text.model, config.world_config.text_dim) if config.text.model else None
        model = DeltaWAM(counting_config(config), text_encoder=text)
    return parameter_counts(model)


def millions(n: float) -> str:
    return f"{n / 1e6:.3f}M"


def report(config: WAMConfig, counts: dict[str, Any]) -> str:
    parts, dit = counts["parts"], counts["dit_parts"]
    lines = [
        f"cameras {list(config.cameras)} at {config.resolution} px ({config.num_patches} patches per view), "
        f"{config.context} context frames at stride {config.stride} ({config.fps:g} Hz), {config.future_steps} of "
        f"{config.max_future_steps} future steps, conditioning {config.conditioning}",
        f"DiT {config.dit_depth} x {config.dit_width} ({config.dit_heads} heads), H = {config.horizon}, "
        f"A = {config.action_dim}, S = {config.state_dim}, history {config.history}, {config.flow_steps} Euler steps, "
        f"{config.execute} actions executed per query",
        "",
        "| part | parameters | trained in |",
        "|---|---|---|",
    ]
    stage = {
        "backbone": "frozen",
        "tokenizer": "frozen",
        "text": "frozen",
        "world": "stage 1",
        "dit": "stage 2",
        "history_gate": "stage 2",
    }
    for name, n in parts.items():
        lines.append(f"| {name} | {millions(n)} | {stage[name]} |")
    lines += [
        f"| **total** | **{millions(counts['total'])}** | |",
        "",
        f"trainable in stage 1 (DeltaWorld): {millions(counts['trainable']['world'])}",
        f"trainable in stage 2 (Action DiT + history gate): {millions(counts['trainable']['policy'])}",
        "",
        "Action DiT by part: " + ", ".join(f"{k} {millions(v)}" for k, v in dit.items() if k != "total"),
    ]
    return "\n".join(lines)


PAPER_NOTE = """\
Against the paper (0.725B in total, 120.3M trainable in stage 2):
- stage 2 trains {policy} here, {dpolicy:+.1f}M against 120.3M. The difference is the DiT's time modulation: action_dit
  gives every block its own adaLN-Zero Linear (width -> 9 x width: shift/scale/gate of self-attention, cross-attention
  and MLP), {adaln} over the blocks. The official DiT is Wan2.2's block, which adds a learned 6 x width table per block
  to one shared time projection (width -> 6 x width); with that modulation instead, this DiT would have {wan}
  ({dwan:+.1f}M against 120.3M; the rest is in the memory adapters, whose official sizes are not published).
- the total here is {total} ({dtotal:+.1f}M against 725M), counting DINOv3 ViT-B/16, DeltaTok 12 + 12, DeltaWorld with
  its language modulation (the FiLM generator alone is {film}), the T5-base encoder ({text}; only the encoder ever
  runs) and this DiT, each from its published shape. The paper does not break its 0.725B down. One reading fits it:
  the paper's 120.3M DiT plus the whole T5-base checkpoint (encoder + decoder, {t5_full}) gives {reading}
  ({dreading:+.1f}M against 725M)."""


def paper_comparison(counts: dict[str, Any], config: WAMConfig) -> str:
    from transformers import T5Config, T5Model

    policy = counts["trainable"]["policy"]
    adaln = counts["dit_parts"]["blocks.adaLN"]
    w = config.dit_width
    wan = policy - adaln + config.dit_depth * 6 * w + (w * 6 * w + 6 * w)
    with torch.device("meta"):
        t5_full = sum(p.numel() for p in T5Model(T5Config(**T5_BASE_ARCH)).parameters())
    parts = counts["parts"]
    reading = counts["total"] - parts["text"] - parts["dit"] - parts["history_gate"] + t5_full + PAPER_TRAINABLE
    return PAPER_NOTE.format(
        policy=millions(policy),
        dpolicy=(policy - PAPER_TRAINABLE) / 1e6,
        adaln=millions(adaln),
        wan=millions(wan),
        dwan=(wan - PAPER_TRAINABLE) / 1e6,
        total=millions(counts["total"]),
        dtotal=(counts["total"] - PAPER_TOTAL) / 1e6,
        text=millions(parts["text"]),
        film=millions(film_parameters(config)),
        t5_full=millions(t5_full),
        reading=millions(reading),
        dreading=(reading - PAPER_TOTAL) / 1e6,
    )


def film_parameters(config: WAMConfig) -> int:
    from deltaworld.language import LanguageModulation

    c = config.world_config
    if not c.text_dim:
        return 0
    with torch.device("meta"):
        return sum(p.numel() for p in LanguageModulation(c.text_dim, c.hidden_size, c.num_layers).parameters())


def info(config: InfoConfig) -> dict[str, Any]:
    wam = config.model
    if config.checkpoint:
        from deltawam_common.files import resolve_file

        from .checkpoint import wam_config_name

        wam = WAMConfig.load(resolve_file(config.checkpoint, wam_config_name(config.checkpoint)))
    counts = count(wam)
    text = report(wam, counts)
    paper = WAMConfig.paper()
    same = counting_config(wam).dit_config() == counting_config(paper).dit_config()
    if same and wam.world_config == paper.world_config and wam.text.model == T5_BASE:
        text += "\n\n" + paper_comparison(counts, wam)
    print(text)
    result = {"config": wam.to_dict(), "parameters": counts}
    if config.json_out:
        Path(config.json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.json_out).write_text(json.dumps(result, indent=2) + "\n")
    return result
