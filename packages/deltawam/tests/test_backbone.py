"""`deltawam pretrain-backbone` and `deltawam probe`: the built-in task's backbone, through the real loading path."""

import dataclasses
import json

import numpy as np
import torch
from deltatok.pretrain import cell_shares
from deltawam.backbone import pretrain_backbone
from deltawam.configs import BackboneStageConfig, ProbeConfig
from deltawam.probe import centroids, probe, random_twin, to_maps
from deltawam.renders import RenderFrames, render

from deltatok import BackboneConfig


def test_renders_come_with_aligned_labels_and_feed_pretraining():
    r = render(32, episodes=1, seed=3, every=50, random_prob=1.0)  # random motion: no early success
    assert r.frames.shape[1:] == (2, 32, 32, 3) and r.segments.shape == r.frames.shape[:-1]
    assert len(r) == len(r.blocks) == len(r.pads) == 3  # steps 0, 50, 100 of a 150-step episode
    sample = RenderFrames(r, length=10)[4]  # any index maps onto a render
    assert sample["frames"].shape == (2, 3, 32, 32) and sample["frames"].dtype == torch.uint8
    assert torch.equal(sample["labels"], torch.from_numpy(r.segments[1]))


def test_centroids_of_a_map_are_in_image_pixels():
    maps = torch.zeros(1, 5, 8, 8)
    maps[0, 0, 2, 6] = 1.0  # one sub-cell of an 8 x 8 map of a 32 px image: pixels 24..28 across, 8..12 down
    uv, mass = centroids(maps, resolution=32)
    assert np.allclose(uv[0, 0], [26.0, 10.0]) and mass[0, 0] == 1.0
    labels = torch.zeros(1, 32, 32, dtype=torch.uint8)
    labels[0, 8:12, 24:28] = 1  # the block on exactly that sub-cell (4 px cells of 16 px patches)
    maps = to_maps(cell_shares(labels, 5, patch=16, cells=4), (2, 2), cells=4)  # the layout round trip
    assert maps.shape == (1, 5, 8, 8) and maps[0, 0, 2, 6] == 1.0 and maps.sum() == 1.0


def test_a_tiny_pretraining_beats_random_init_on_the_probe(tmp_path):
    stage = BackboneStageConfig.tiny()
    recipe = dataclasses.replace(stage.pretrain, data=dataclasses.replace(stage.pretrain.data, resolution=48),
                                 steps=150, batch_size=8, lr=3e-3, out=str(tmp_path / "backbone"))  # fmt: skip
    folder = pretrain_backbone(dataclasses.replace(stage, pretrain=recipe, episodes=3, every=4))
    assert json.loads((folder / "config.json").read_text())["model_type"] == "dinov3_vit"

    pretrained = BackboneConfig.of_folder(folder)
    twin = random_twin(pretrained)
    assert twin.random_init and (twin.hidden_size, twin.num_layers) == (64, 4)
    cfg = ProbeConfig(resolution=48, fit_episodes=3, test_episodes=2, every=5)
    ours = probe(dataclasses.replace(cfg, backbone=pretrained, out=str(tmp_path / "probe")))
    base = probe(dataclasses.replace(cfg, backbone=twin, out=str(tmp_path / "probe-random")))
    assert ours["map_mae"] < 0.9 * base["map_mae"]
    assert (tmp_path / "probe" / "probe.png").stat().st_size > 0
    saved = json.loads((tmp_path / "probe" / "results.json").read_text())
    assert saved["block_error_cm"] == ours["block_error_cm"] and saved["test_frames"] > 0
