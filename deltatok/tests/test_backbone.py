import pytest
import torch

from deltatok import BackboneConfig, DinoBackbone


@pytest.fixture(scope="module")
def backbone():
    return DinoBackbone.from_config(BackboneConfig.tiny())


def test_any_leading_layout(backbone):
    images = torch.randint(0, 256, (2, 3, 2, 3, 32, 48), dtype=torch.uint8)  # (B, T, V, 3, H, W)
    features = backbone(images)
    assert features.shape == (2, 3, 2, 2 * 3, 64)  # N = (32/16) * (48/16), D = 64
    assert features.dtype == torch.float32
    one = backbone(images[1, 2, 1])[None]  # a single frame gives the same map as inside the batch
    assert torch.allclose(one[0], features[1, 2, 1], atol=1e-5)


def test_max_batch_splits_without_changing_results(backbone):
    images = torch.randint(0, 256, (5, 3, 32, 32), dtype=torch.uint8)
    whole = backbone(images)
    backbone.max_batch = 2
    try:
        assert torch.allclose(backbone(images), whole, atol=1e-5)
    finally:
        backbone.max_batch = 64


def test_normalisation_is_imagenet():
    backbone = DinoBackbone.from_config(BackboneConfig.tiny())
    seen = {}
    backbone.vit.register_forward_pre_hook(lambda m, args, kwargs: seen.update(kwargs), with_kwargs=True)
    backbone(torch.full((1, 3, 16, 16), 255, dtype=torch.uint8))
    pixels = seen["pixel_values"][0, :, 0, 0]
    expected = (1 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    assert torch.allclose(pixels, expected)


def test_black_features_are_cached_per_resolution(backbone):
    a = backbone.black(32, 32)
    assert backbone.black(32, 32) is a
    assert backbone.black(32, 48).shape == (6, 64)
    assert torch.allclose(a, backbone(torch.zeros(3, 32, 32, dtype=torch.uint8)[None])[0])


def test_frozen_and_deterministic_random_init(backbone):
    assert not any(p.requires_grad for p in backbone.parameters())
    backbone.train()
    assert not backbone.vit.training
    again = DinoBackbone.from_config(BackboneConfig.tiny())
    assert all(
        torch.equal(a, b) for a, b in zip(backbone.state_dict().values(), again.state_dict().values(), strict=True)
    )


def test_bf16_autocast_is_close(backbone):
    images = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    full = backbone(images)
    backbone.bf16 = True
    try:
        half = backbone(images)
    finally:
        backbone.bf16 = False
    assert half.dtype == torch.float32
    cos = torch.nn.functional.cosine_similarity(full, half, dim=-1)
    assert cos.min() > 0.98


def test_bad_input(backbone):
    with pytest.raises(ValueError, match="multiple of the patch size 16"):
        backbone(torch.zeros(1, 3, 30, 32, dtype=torch.uint8))
    with pytest.raises(AssertionError, match="uint8"):
        backbone(torch.zeros(1, 3, 32, 32))


def test_offline_hub_id_explains_gating_and_local_folders():
    with pytest.raises(OSError) as err:
        DinoBackbone.from_config(BackboneConfig(model="facebook/dinov3-vitb16-pretrain-lvd1689m"))
    message = str(err.value)
    assert "gated" in message and "licence" in message and "local folder" in message


def test_a_relative_path_that_reads_as_a_hub_id_says_no_such_folder_here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OSError, match=f"from the hub, and {tmp_path} holds no folder 'runs/backbone'"):
        DinoBackbone.from_config(BackboneConfig(model="runs/backbone"))


def test_a_missing_local_folder_is_named_not_sent_to_the_hub(tmp_path):
    with pytest.raises(FileNotFoundError, match=f"no DINOv3 folder at '{tmp_path}/dino'"):
        DinoBackbone.from_config(BackboneConfig(model=str(tmp_path / "dino")))


def test_local_folder(tmp_path, backbone, monkeypatch):
    backbone.vit.save_pretrained(tmp_path / "dino")
    images = torch.randint(0, 256, (1, 3, 32, 32), dtype=torch.uint8)
    monkeypatch.setenv("HOME", str(tmp_path))
    for model in (str(tmp_path / "dino"), "~/dino"):  # the shell leaves ~ unexpanded after --model=
        loaded = DinoBackbone.from_config(BackboneConfig(model=model))
        assert torch.allclose(loaded(images), backbone(images)), model
