"""The released checkpoints load and compute the same function (fixtures from the official implementation)."""

import json

import pytest
import torch
from deltatok.official import deltatok_from_state
from safetensors.torch import load_file
from transformers import DINOv3ViTConfig, DINOv3ViTModel

from deltatok import DeltaTok, DeltaTokConfig, DinoBackbone, load_official

TOL = 1e-4


def layout_state(official, name: str) -> dict[str, torch.Tensor]:
    layout = json.loads((official / "official_layout.json").read_text())[name]
    return {k: torch.zeros(shape, dtype=getattr(torch, dtype)) for k, (shape, dtype) in layout.items()}


def tiny_config(official) -> DeltaTokConfig:
    sizes = json.loads((official / "deltatok_tiny_config.json").read_text())["backbone_config"]
    return DeltaTokConfig(
        hidden_size=sizes["hidden_size"],
        num_heads=sizes["num_attention_heads"],
        num_encoder_layers=2,
        num_decoder_layers=2,
        mlp_hidden=2 * sizes["intermediate_size"] // 3,
        rope_theta=sizes["rope_theta"],
    )


@pytest.fixture(scope="module")
def golden(official):
    sizes = json.loads((official / "deltatok_tiny_config.json").read_text())["backbone_config"]
    sizes.pop("transformers_version")
    vit = DINOv3ViTModel(DINOv3ViTConfig(**sizes))
    vit.load_state_dict(load_file(official / "deltatok_tiny_backbone.safetensors"))
    state = load_file(official / "deltatok_tiny_tokenizer.safetensors")
    tokenizer = deltatok_from_state(state, tiny_config(official), "tiny golden tokenizer")
    return DinoBackbone(vit), tokenizer, load_file(official / "deltatok_tiny_io.safetensors")


def test_full_size_layout_loads_strictly(official, tmp_path):
    state = layout_state(official, "deltatok-kinetics")
    assert len(state) == 556
    path = tmp_path / "pytorch_model.bin"
    torch.save({"state_dict": state}, path)  # the released files may nest the weights like this
    model = load_official(path)
    assert sum(p.numel() for p in model.parameters()) == 170_380_320
    assert model.state_dict().keys() == state.keys()


def test_prerope_alias_is_accepted(official):
    state = {
        k.replace(".q_norm.", ".q_norm_prerope.").replace(".k_norm.", ".k_norm_prerope."): v
        for k, v in layout_state(official, "deltatok-kinetics").items()
    }
    assert any("q_norm_prerope" in k for k in state)
    deltatok_from_state(state, DeltaTokConfig.paper(), "aliased")


def test_mismatch_names_the_keys(official):
    state = layout_state(official, "deltatok-kinetics")
    del state["encoder_blocks.3.mlp.up_proj.weight"]
    state["decoder_blocks.0.norm1.weight"] = torch.zeros(7)
    state["extra.weight"] = torch.zeros(1)
    with pytest.raises(ValueError) as err:
        deltatok_from_state(state, DeltaTokConfig.paper(), "broken.bin")
    message = str(err.value)
    for key in ("encoder_blocks.3.mlp.up_proj.weight", "decoder_blocks.0.norm1.weight", "extra.weight", "broken.bin"):
        assert key in message


def test_golden_features(golden):
    backbone, _, io = golden
    assert (backbone(io["frames"]) - io["features"]).abs().max() < TOL
    assert (backbone.black(64, 64) - io["black_features"][0]).abs().max() < TOL


def test_golden_delta_tokens(golden):
    _, tokenizer, io = golden
    with torch.no_grad():
        tokens = tokenizer.tokenize(io["features"].unsqueeze(2), io["black_features"].unsqueeze(1))  # V = 1
    assert tokens.shape == io["delta_tokens"].shape
    assert (tokens - io["delta_tokens"]).abs().max() < TOL


def test_golden_decoded_frame(golden):
    _, tokenizer, io = golden
    with torch.no_grad():
        decoded = tokenizer.decode(io["delta_tokens"][:, 1, 0], io["features"][:, 0])
    assert (decoded - io["decoded_frame1"]).abs().max() < TOL


def test_golden_end_to_end_from_pixels(golden):
    """Pixels -> features -> tokens, the whole path a user runs."""
    backbone, tokenizer, io = golden
    with torch.no_grad():
        tokens = tokenizer.tokenize(backbone(io["frames"]), backbone.black(64, 64))
    assert (tokens - io["delta_tokens"][:, :, 0]).abs().max() < TOL


def test_save_pretrained_keeps_the_function(golden, tmp_path):
    _, tokenizer, io = golden
    tokenizer.save_pretrained(tmp_path / "tok")
    again = DeltaTok.from_pretrained(tmp_path / "tok").eval()
    prev, cur = io["features"][:, 0], io["features"][:, 1]
    with torch.no_grad():
        assert torch.equal(again.encode(prev, cur), tokenizer.encode(prev, cur))


def test_load_tokenizer_takes_every_source(official, tmp_path, monkeypatch):
    """A save_pretrained folder, an official .bin, and a hub id whose repo holds only pytorch_model.bin."""
    import huggingface_hub

    from deltatok import load_tokenizer

    state = load_file(official / "deltatok_tiny_tokenizer.safetensors")
    config = tiny_config(official)
    repo = tmp_path / "hub" / "Amazon-FAR" / "deltatok-tiny"
    repo.mkdir(parents=True)
    torch.save(state, repo / "pytorch_model.bin")

    def fake_download(repo_id, filename, **kwargs):  # the hub, as a folder: only what the repo holds exists
        path = tmp_path / "hub" / repo_id / filename
        if not path.is_file():
            raise huggingface_hub.errors.EntryNotFoundError(f"{repo_id} has no {filename}")
        return str(path)

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", fake_download)
    from_hub = load_tokenizer("Amazon-FAR/deltatok-tiny", config)
    from_bin = load_tokenizer(repo / "pytorch_model.bin", config)
    from_hub.save_pretrained(tmp_path / "ours")
    ours = load_tokenizer(tmp_path / "ours")
    prev, cur = torch.randn(2, 1, 16, 128).unbind(0)
    with torch.no_grad():
        token = from_hub.encode(prev, cur)
        assert torch.equal(token, from_bin.encode(prev, cur)) and torch.equal(token, ours.encode(prev, cur))
    with pytest.raises(OSError, match="pytorch_model.bin"):
        load_tokenizer("Amazon-FAR/not-there", config)
