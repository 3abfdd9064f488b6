import dataclasses
import json

import pytest
import torch
from deltatok.backbone import vit_config
from deltatok.configs import PretrainConfig
from deltatok.pretrain import MaskedImageModel, cell_shares, pretrain
from torch.utils.data import Dataset
from transformers import DINOv3ViTModel

from deltatok import BackboneConfig, DinoBackbone


def test_cell_shares_give_each_sub_cell_its_class_shares_in_patch_order():
    labels = torch.zeros(1, 8, 16, dtype=torch.uint8)  # a 1 x 2 grid of 8 px patches
    labels[0, 0:4, 12:16] = 2  # class 2 fills the top-right sub-cell of the second patch
    labels[0, 0, 0] = 1  # one pixel of class 1 in the first patch's top-left sub-cell (16 pixels)
    shares = cell_shares(labels, classes=2, patch=8, cells=2)
    assert shares.shape == (1, 2, 2 * 2 * 2)
    first, second = shares[0].reshape(2, 2, 2, 2)  # patch -> (class, row, col)
    assert first[0, 0, 0] == 1 / 16 and first.sum() == 1 / 16
    assert second[1, 0, 1] == 1 and second.sum() == 1
    with pytest.raises(ValueError, match="divide"):
        cell_shares(labels, 2, patch=8, cells=3)


def test_pretraining_lowers_the_loss_and_writes_a_folder_that_loads_as_dinov3(video_folder, tmp_path):
    config = dataclasses.replace(PretrainConfig.tiny(), steps=60, log_every=10, save_every=30, out=str(tmp_path / "p"))
    config.data.source = str(video_folder)
    folder = pretrain(config)
    assert {"config.json", "model.safetensors", "pretrain.json"} <= {p.name for p in folder.iterdir()}
    losses = [json.loads(line)["loss"] for line in (tmp_path / "p" / "metrics.jsonl").read_text().splitlines()]
    assert losses[-1] < 0.8 * losses[0]
    assert json.loads((folder / "pretrain.json").read_text())["mask_ratio"] == config.mask_ratio

    loaded = DinoBackbone.from_config(BackboneConfig(model=str(folder), random_init=False))  # the released path
    trained = DINOv3ViTModel.from_pretrained(folder)
    untrained = DinoBackbone.from_config(config.backbone)
    images = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    assert loaded.hidden_size == config.backbone.hidden_size
    assert not torch.allclose(loaded(images), untrained(images), atol=1e-3)  # the weights were trained
    assert torch.equal(loaded.vit.embeddings.patch_embeddings.weight, trained.embeddings.patch_embeddings.weight)


class Labelled(Dataset):
    """Frames whose label is the bright square they show: the dense head can learn it."""

    def __len__(self):
        return 10_000

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(i)
        y, x = torch.randint(0, 24, (2,), generator=g).tolist()
        frames = torch.full((1, 3, 32, 32), 40, dtype=torch.uint8)
        frames[:, :, y : y + 8, x : x + 8] = 230
        labels = torch.zeros(1, 32, 32, dtype=torch.uint8)
        labels[:, y : y + 8, x : x + 8] = 1
        return {"frames": frames, "labels": labels}


def test_the_dense_objective_needs_labels_and_learns_from_them(tmp_path):
    config = dataclasses.replace(PretrainConfig.tiny(), steps=80, batch_size=8, log_every=20, dense_classes=1,
                                 dense_weight=10.0, out=str(tmp_path / "d"), lr=3e-3)  # fmt: skip
    model = MaskedImageModel(DINOv3ViTModel(vit_config(config.backbone)), config)
    with pytest.raises(ValueError, match="labels"):
        model(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    pretrain(config, Labelled())
    losses = [json.loads(line)["loss"] for line in (tmp_path / "d" / "metrics.jsonl").read_text().splitlines()]
    assert losses[-1] < 0.7 * losses[0]


def test_settings_that_leave_no_loss_are_refused():
    with pytest.raises(ValueError, match="mask_ratio"):
        PretrainConfig(mask_ratio=1.0)
    with pytest.raises(ValueError, match="visible_weight"):
        PretrainConfig(mask_ratio=0.0, visible_weight=0.0)
