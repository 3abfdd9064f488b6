"""The DINO-to-RGB head computes the official function, loads the released layout by name, and trains."""

import dataclasses
import json

import pytest
import torch
from deltatok.backbone import DinoBackbone
from deltatok.cli import parse
from deltatok.configs import ReconstructConfig, TrainRGBConfig
from deltatok.evaluate import reconstruct
from deltatok.train_rgb import train_rgb
from deltawam_common.cli import UsageError
from PIL import Image
from safetensors.torch import load_file

from deltatok import BackboneConfig, DeltaTok, DeltaTokConfig, RGBHead, RGBHeadConfig, load_rgb_head

TOL = 1e-4


def tiny_official_config(official) -> RGBHeadConfig:
    c = json.loads((official / "rgbhead_tiny_config.json").read_text())
    return RGBHeadConfig(in_size=c["in_size"], hidden_size=c["hidden_size"], depth=c["depth"],
                         num_heads=c["num_heads"], mlp_size=c["mlp_size"], patch_size=c["patch"],
                         image_size=c["img_size"])  # fmt: skip


@pytest.fixture(scope="module")
def golden(official):
    head = RGBHead(tiny_official_config(official)).eval()
    head.load_state_dict(load_file(official / "rgbhead_tiny_weights.safetensors"))
    norm = load_file(official / "deltatok_tiny_backbone.safetensors")
    head.use_backbone_norm(norm["norm.weight"], norm["norm.bias"])
    return head, load_file(official / "rgbhead_tiny_io.safetensors")


@pytest.mark.parametrize("features, rgb", [("features_bdhw", "rgb"), ("features_3x5_bdhw", "rgb_3x5")])
def test_golden_pictures(golden, features, rgb):
    head, io = golden
    with torch.no_grad():
        out = head(io[features])
    assert out.shape == io[rgb].shape
    assert (out - io[rgb]).abs().max() < TOL


def test_released_layout_loads_by_name(official, tmp_path):
    layout = json.loads((official / "official_layout.json").read_text())["rgb-head-imagenet"]
    # expanded zeros: each file tensor has a one-element storage, so the 1.7 GB layout is written and read in an instant
    state = {
        f"model.{k}": torch.zeros((), dtype=getattr(torch, dtype)).expand(shape) for k, (shape, dtype) in layout.items()
    }
    assert len(state) == 456
    path = tmp_path / "pytorch_model.bin"
    torch.save({"state_dict": state}, path)  # nested and prefixed, as wrapped checkpoints are
    head = load_rgb_head(path)
    assert sum(p.numel() for p in head.parameters()) == 416_237_440
    assert set(head.state_dict()) == {k.removeprefix("model.") for k in state}


def test_mismatch_names_the_keys(official, tmp_path):
    head = RGBHead(tiny_official_config(official))
    state = load_file(official / "rgbhead_tiny_weights.safetensors")
    del state["decoder_layers.1.intermediate.dense.weight"]
    state["decoder_pred.bias"] = torch.zeros(5)
    path = tmp_path / "broken.bin"
    torch.save(state, path)
    with pytest.raises(ValueError) as err:
        load_rgb_head(path, head.config)
    for needle in ("decoder_layers.1.intermediate.dense.weight", "decoder_pred.bias", "broken.bin"):
        assert needle in str(err.value)


def test_pictures_need_the_backbone_norm():
    head = RGBHead(RGBHeadConfig.tiny())
    with pytest.raises(RuntimeError, match="use_backbone_norm"):
        head(torch.zeros(1, 64, 4, 4))


def test_saved_head_reloads_ready_for_its_backbone_and_decodes_the_same(tmp_path):
    backbone = DinoBackbone.from_config(BackboneConfig.tiny())
    with torch.no_grad():  # a final norm unlike the default one, so that a head that skipped it would draw otherwise
        backbone.vit.norm.weight.uniform_(0.5, 1.5), backbone.vit.norm.bias.normal_()
    head = RGBHead(RGBHeadConfig.tiny()).eval()
    head.save_pretrained(tmp_path / "head")
    head.use_backbone_norm(backbone.vit.norm.weight, backbone.vit.norm.bias)
    again = load_rgb_head(tmp_path / "head", backbone=backbone)
    assert torch.equal(again.norm_weight, backbone.vit.norm.weight) and again.norm_bias.device == backbone.anchor.device
    features = torch.randn(2, 3, 16, 64)  # (batch, time, patches, width), as DinoBackbone gives them
    pictures = head.decode(features)
    assert pictures.dtype == torch.uint8 and pictures.shape == (2, 3, 3, 64, 64)
    assert torch.equal(pictures, again.decode(features))
    assert head.decode(torch.randn(1, 6, 64), grid_hw=(2, 3)).shape == (1, 3, 32, 48)


def test_a_head_for_another_backbone_width_is_refused(tmp_path):
    RGBHead(RGBHeadConfig.tiny()).save_pretrained(tmp_path / "head")
    wider = DinoBackbone.from_config(dataclasses.replace(BackboneConfig.tiny(), hidden_size=96))
    with pytest.raises(ValueError, match="reads 64-wide features; the backbone gives 96"):
        load_rgb_head(tmp_path / "head", backbone=wider)


def test_train_rgb_lowers_the_loss_and_reports_psnr(video_folder, tmp_path):
    config = TrainRGBConfig.tiny()
    config.data.source, config.out, config.steps, config.log_every = str(video_folder), str(tmp_path / "run"), 60, 10
    final = train_rgb(config)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert records[-1]["loss"] < 0.7 * records[0]["loss"]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["frames"] == config.eval_frames and not results["held_out"] and results["psnr_db"] > 10
    assert (tmp_path / "run" / "frames.png").is_file()
    assert RGBHead.from_pretrained(final).config == config.model


def test_train_rgb_refuses_a_resolution_off_the_heads_grid():
    config = TrainRGBConfig.tiny()
    with pytest.raises(ValueError, match="image-size"):
        TrainRGBConfig(data=config.data.__class__(resolution=96), backbone=config.backbone, model=config.model)


def test_train_rgb_command_maps_options_to_fields(video_folder):
    config, _ = parse(["train-rgb", "--preset", "tiny", "--data.source", str(video_folder), "--eval-frames", "4"])
    assert config.model == RGBHeadConfig.tiny() and config.eval_frames == 4
    with pytest.raises(UsageError, match="image-size"):
        parse(["train-rgb", "--preset", "tiny", "--data.resolution", "96"])


def test_reconstruct_draws_every_map_as_rgb(video_folder, tmp_path):
    head = RGBHead(RGBHeadConfig.tiny())
    head.save_pretrained(tmp_path / "head")
    video = next(video_folder.rglob("*.mp4"))
    pictures = {}
    for name, rgb_head in (("pca", ""), ("rgb", str(tmp_path / "head"))):
        config = ReconstructConfig(video=str(video), backbone=BackboneConfig.tiny(), resolution=64, num_frames=3,
                                   out=str(tmp_path / name), rgb_head=rgb_head)  # fmt: skip
        result = reconstruct(config, DeltaTok(DeltaTokConfig.tiny()))
        pictures[name] = Image.open(tmp_path / name / "reconstruction.png").size
    rows = ("DINO features -> RGB", "one-step decode -> RGB", "recurrent decode -> RGB")
    assert set(result["frames"][0]["psnr_db"]) == set(rows)
    assert pictures["rgb"][1] > pictures["pca"][1] * 1.5  # three more rows of pictures
