"""Clips from videos and LeRobot datasets, the token cache, and bad input."""

import dataclasses
from types import SimpleNamespace

import pytest
import torch
from deltaworld.cache import CachedClipDataset, TokenCache, build_cache, fingerprint
from deltaworld.configs import ClipConfig, PretrainConfig
from deltaworld.data import ClipDataset, draw_clip, index_sources
from deltaworld.pipeline import frozen_tokenizer
from deltaworld.synthetic import TASKS
from deltaworld.train import batch_tokens, make_dataset

from deltatok import DinoBackbone


def frozen(assets):
    torch.manual_seed(0)
    return DinoBackbone.from_config(assets["backbone"]).eval(), frozen_tokenizer(
        assets["tokenizer"], torch.device("cpu")
    )


@pytest.mark.parametrize("kind", ["videos", "lerobot"])
def test_cached_batches_equal_on_the_fly_batches(assets, tmp_path, kind):
    config = ClipConfig(sources=[assets[kind]], num_frames=4, resolution=32, gap_s=(1 / 20, 1 / 8), augment=False)
    backbone, tokenizer = frozen(assets)
    cache = build_cache(config, tmp_path / "cache", backbone, tokenizer, "tok", "bb")
    cached = CachedClipDataset(config, TokenCache(tmp_path / "cache"), 6)
    live = ClipDataset(config, 6)
    items = [cached[i] for i in range(6)]
    frames = [live[i] for i in range(6)]
    batch = {"frames": torch.stack([f["frames"] for f in frames])}
    with torch.no_grad():
        tokens = batch_tokens(batch, backbone, tokenizer, torch.device("cpu"))
    torch.testing.assert_close(torch.stack([i["tokens"] for i in items]), tokens, atol=1e-5, rtol=1e-5)
    for a, b in zip(items, frames, strict=True):
        assert torch.equal(a["times"], b["times"]) and a["instruction"] == b["instruction"]
    gaps = torch.stack([i["times"] for i in items]).diff(dim=1)
    assert len(gaps.unique()) > 1  # random gaps were exercised, i.e. several cached strides
    if kind == "lerobot":
        assert tokens.shape[2] == 2 and {i["instruction"] for i in items} <= set(TASKS)
    # The cache refuses a run it was not built for.
    expected = fingerprint(config, cache.fingerprint["views"], "tok", "bb")
    cache.check(config, expected)
    with pytest.raises(ValueError, match="rebuild it"):
        cache.check(dataclasses.replace(config, resolution=64), expected | {"resolution": 64})
    with pytest.raises(ValueError, match="strides"):
        cache.check(dataclasses.replace(config, gap_s=(1 / 20, 1 / 2)), expected)


def test_the_cache_knows_the_tokenizer_by_its_weights_not_its_folder(assets, tmp_path):
    """A tokenizer retrained into the same folder never reads the old tokens; the same one from elsewhere does."""
    data = ClipConfig(sources=[assets["videos"]], num_frames=4, resolution=32, augment=False)
    c = dataclasses.replace(PretrainConfig.tiny(), data=data, backbone=assets["backbone"],
                            tokenizer=assets["tokenizer"], cache=str(tmp_path / "cache"))  # fmt: skip
    backbone, tokenizer = frozen(assets)
    main = SimpleNamespace(is_main=True, world_size=1)
    make_dataset(c, backbone, tokenizer, main, 2)
    make_dataset(dataclasses.replace(c, tokenizer=str(tmp_path / "a-copy")), backbone, tokenizer, main, 2)
    with torch.no_grad():
        next(tokenizer.parameters()).add_(0.1)  # retrained, same folder
    with pytest.raises(ValueError, match="does not match this run .*tokenizer"):
        make_dataset(c, backbone, tokenizer, main, 2)


def test_suite_balanced_sampling_across_sources(assets):
    # 2 videos in one source, 3 episodes in the other: sources are drawn equally often, not by sequence count.
    config = ClipConfig(sources=[assets["videos"], assets["lerobot"]], cameras=["front"], num_frames=3, augment=False)
    _, sequences, _ = index_sources(config)
    counts = torch.bincount(torch.tensor([draw_clip(config, sequences, i)[0].source for i in range(400)]))
    assert 0.4 < counts[0] / 400 < 0.6


def test_unknown_camera_and_short_sequences_fail_with_what_to_change(assets):
    with pytest.raises(ValueError, match=r"camera 'top' is not in .*\['front', 'wrist'\]"):
        index_sources(ClipConfig(sources=[assets["lerobot"]], cameras=["top"]))
    with pytest.raises(ValueError, match="lower --data.num_frames"):
        index_sources(ClipConfig(sources=[assets["lerobot"]], num_frames=30))
    with pytest.raises(ValueError, match="different numbers of views"):
        index_sources(ClipConfig(sources=[assets["videos"], assets["lerobot"]]))


def test_unreadable_videos_are_skipped_and_counted(assets, tmp_path):
    import shutil

    shutil.copytree(assets["videos"], tmp_path / "v")
    (tmp_path / "v" / "broken.mp4").write_bytes(b"not a video at all")
    data = ClipDataset(ClipConfig(sources=[str(tmp_path / "v")], num_frames=3, resolution=32), 2)
    assert len(data.sequences) == 2 and len(data.skipped) == 1
    assert data[0]["frames"].shape == (3, 1, 3, 32, 32)
