"""Pixels to predicted delta tokens across the packages, against the official implementation's outputs:
deltatok's backbone and tokenizer feed deltaworld's predictor exactly as the released checkpoints expect."""

import json
from pathlib import Path

import pytest
import torch
from deltatok.official import deltatok_from_state
from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.modeling_deltaworld import DeltaWorld
from safetensors.torch import load_file
from transformers import DINOv3ViTConfig, DINOv3ViTModel

from deltatok import DeltaTokConfig, DinoBackbone

FIXTURES = (Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "official").resolve()


@pytest.fixture(scope="module")
def official():
    if not (FIXTURES / "official_layout.json").is_file():
        pytest.skip(f"official fixtures absent: {FIXTURES} not found")
    return FIXTURES


def test_pixels_to_predicted_tokens(official):
    config = json.loads((official / "deltatok_tiny_config.json").read_text())
    vit_sizes = {k: v for k, v in config["backbone_config"].items() if k != "transformers_version"}
    vit = DINOv3ViTModel(DINOv3ViTConfig(**vit_sizes))
    vit.load_state_dict(load_file(official / "deltatok_tiny_backbone.safetensors"))
    backbone = DinoBackbone(vit)
    width, heads = vit_sizes["hidden_size"], vit_sizes["num_attention_heads"]
    tok_config = DeltaTokConfig(
        hidden_size=width,
        num_heads=heads,
        num_encoder_layers=2,
        num_decoder_layers=2,
        mlp_hidden=2 * vit_sizes["intermediate_size"] // 3,
        rope_theta=vit_sizes["rope_theta"],
    )
    tokenizer = deltatok_from_state(load_file(official / "deltatok_tiny_tokenizer.safetensors"), tok_config, "tiny")
    p = config["predictor"]
    world = DeltaWorld(
        DeltaWorldConfig(
            token_dim=width,
            hidden_size=p["hidden_size"],
            num_layers=p["num_hidden_layers"],
            num_heads=p["num_heads"],
            mlp_ratio=p["mlp_ratio"],
            rope_rotated=p["rope_axis_sizes"][0],
            rope_unrotated=p["rope_unrotated_size"],
            text_dim=0,
        )
    )
    world.predictor.load_state_dict(load_file(official / "deltatok_tiny_predictor.safetensors"))
    world.eval()
    io = load_file(official / "deltatok_tiny_io.safetensors")

    with torch.no_grad():
        features = backbone(io["frames"].unsqueeze(2))  # (B, T, V=1, 3, H, W) -> (B, T, 1, N, D)
        tokens = tokenizer.tokenize(features, backbone.black(64, 64))  # (B, T, 1, D)
        times = io["timestamps"]
        history = world.history(tokens[:, :3], times[:, :3])
        predicted = world.predict(history, io["queries"], times[:, 1:], torch.arange(1, 4), num_views=1)
    torch.testing.assert_close(tokens, io["delta_tokens"], atol=1e-4, rtol=0)
    torch.testing.assert_close(predicted[:, :, 0], io["predicted_tokens"], atol=1e-4, rtol=0)
