"""Parity with the official DeltaWorld: the released layout loads strictly; the golden case is reproduced."""

import json

import pytest
import torch
from deltaworld.configuration_deltaworld import DeltaWorldConfig
from deltaworld.modeling_deltaworld import DeltaWorld, load_official
from safetensors.torch import load_file


def golden_config(official_dir) -> DeltaWorldConfig:
    p = json.loads((official_dir / "deltatok_tiny_config.json").read_text())["predictor"]
    hidden, heads = p["hidden_size"], p["num_heads"]
    return DeltaWorldConfig(
        token_dim=hidden,
        hidden_size=hidden,
        num_layers=p["num_hidden_layers"],
        num_heads=heads,
        mlp_ratio=p["mlp_ratio"],
        rope_rotated=p["rope_axis_sizes"][0],
        rope_unrotated=p["rope_unrotated_size"],
        text_dim=0,
    )


def test_full_size_layout_matches_kinetics_checkpoint(official_dir):
    layout = json.loads((official_dir / "official_layout.json").read_text())["deltaworld-kinetics"]
    with torch.device("meta"):
        model = DeltaWorld(DeltaWorldConfig.kinetics())
    own = {f"predictor.{k}": list(v.shape) for k, v in model.predictor.state_dict().items()}
    assert own == {k: shape for k, (shape, _) in layout.items()}
    assert sum(torch.Size(s).numel() for s, _ in layout.values()) == 85_665_024


def test_golden_case_predicted_tokens(official_dir, tmp_path):
    io = load_file(official_dir / "deltatok_tiny_io.safetensors")
    state = load_file(official_dir / "deltatok_tiny_predictor.safetensors")
    # Released files are pickled dicts, possibly nested, with a `predictor.` prefix: load through that path.
    path = tmp_path / "pytorch_model.bin"
    torch.save({"state_dict": {f"predictor.{k}": v for k, v in state.items()}}, path)
    model = load_official(path, golden_config(official_dir))

    tokens = io["delta_tokens"][:, :3]  # (B, 3, V=1, D): keys of frames 0..2
    times = io["timestamps"]
    history = model.history(tokens, times[:, :3])
    with torch.no_grad():
        out = model.predict(history, io["queries"], times[:, 1:], torch.arange(1, 4), num_views=1)
    torch.testing.assert_close(out[:, :, 0], io["predicted_tokens"], atol=1e-4, rtol=0)

    # The teacher-forced forward is the same computation.
    with torch.no_grad():
        forward = model(io["delta_tokens"], times, io["queries"])
    torch.testing.assert_close(forward[:, :, 0], io["predicted_tokens"], atol=1e-4, rtol=0)


def test_mismatched_checkpoint_names_the_keys(official_dir, tmp_path):
    state = load_file(official_dir / "deltatok_tiny_predictor.safetensors")
    state = {f"predictor.{k}": v for k, v in state.items() if not k.startswith("blocks.1.")}
    path = tmp_path / "pytorch_model.bin"
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"missing \(16\).*blocks\.1\.attention"):
        load_official(path, golden_config(official_dir))
    with pytest.raises(ValueError, match="shape"):
        load_official(
            path.parent, DeltaWorldConfig(token_dim=128, hidden_size=128, num_layers=1, num_heads=2, mlp_ratio=2)
        )
    torch.save({"encoder_blocks.0.norm1.weight": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="not a DeltaWorld predictor checkpoint"):
        load_official(path)
