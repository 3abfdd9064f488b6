"""Training samples from a LeRobot dataset, with and without the frozen-output cache."""

import numpy as np
import pytest
import torch
from deltawam.data.cache import FrameCache, build_cache
from deltawam.data.layout import SampleLayout, from_lerobot
from deltawam.data.samples import PolicySamples, policy_stats
from deltawam.data.synthetic import write_synthetic_dataset
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from deltatok import BackboneConfig, DeltaTok, DeltaTokConfig, DinoBackbone

LAYOUT = SampleLayout()  # 4 context frames at stride 2, 6 future, H 16, K 8, 20 Hz
R = 32


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    # episode lengths 30, 27, 24: shorter than the context + future + horizon reach at both ends
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "synthetic", episodes=3, length=30, resolution=R)


@pytest.fixture(scope="module")
def frozen():
    torch.manual_seed(0)
    backbone = DinoBackbone.from_config(BackboneConfig.tiny()).eval()
    return backbone, DeltaTok(DeltaTokConfig.tiny()).eval()


def test_layout_is_the_plans():
    assert LAYOUT.frame_offsets == [-6, -4, -2, 0, 2, 4, 6, 8, 10, 12]
    assert LAYOUT.action_offsets == list(range(-8, 16))
    torch.testing.assert_close(LAYOUT.times()[[0, 3, -1]], torch.tensor([-0.3, 0.0, 0.6]))
    dt = LAYOUT.delta_timestamps()
    assert set(dt) == {"observation.images.agentview", "observation.images.eye_in_hand", "observation.state", "action"}
    assert dt["observation.state"] == [0.0]


def test_samples_at_episode_edges(dataset):
    samples = PolicySamples(dataset, LAYOUT)
    raw = LeRobotDataset("local/synthetic", root=dataset)  # the frames one by one, no delta_timestamps
    assert len(samples) == raw.meta.total_frames == 30 + 27 + 24
    first = samples[0]
    shapes = {k: tuple(v.shape) for k, v in first.items() if isinstance(v, torch.Tensor)}
    assert shapes == {"frames_tv3hw": (10, 2, 3, R, R), "times_t": (10,), "frame_is_pad": (10,), "state": (9,),
                      "actions_ha": (16, 7), "action_is_pad": (16,), "history_ka": (8, 7),
                      "history_is_pad": (8,)}  # fmt: skip
    assert first["frames_tv3hw"].dtype == torch.uint8 and first["instruction"] == "move the square right"
    # at frame 0: the three earlier context frames and the whole history are padding, repeating frame 0
    assert first["frame_is_pad"].tolist() == [True] * 3 + [False] * 7
    assert first["history_is_pad"].all() and not first["action_is_pad"].any()
    for t in range(4):
        torch.testing.assert_close(first["frames_tv3hw"][t], first["frames_tv3hw"][3])
    frame0 = (raw[0]["observation.images.agentview"] * 255).round().to(torch.uint8)
    torch.testing.assert_close(first["frames_tv3hw"][3, 0], frame0)
    torch.testing.assert_close(first["frames_tv3hw"][4, 0], (raw[2]["observation.images.agentview"] * 255).round()
                               .to(torch.uint8))  # fmt: skip
    torch.testing.assert_close(first["actions_ha"], torch.stack([raw[i]["action"] for i in range(16)]))
    torch.testing.assert_close(first["state"], raw[0]["observation.state"])
    # the last frame of episode 0 (length 30): no future frame, actions 1..15 padded, history real
    last = samples[29]
    assert last["frame_is_pad"].tolist() == [False] * 4 + [True] * 6
    assert last["action_is_pad"].tolist() == [False] + [True] * 15 and not last["history_is_pad"].any()
    torch.testing.assert_close(last["history_ka"], torch.stack([raw[i]["action"] for i in range(21, 29)]))
    assert samples[30]["frame_is_pad"][:3].all()  # episode 1 starts over


def test_stats_come_from_the_dataset(dataset):
    stats = policy_stats(dataset)
    actions = np.stack(LeRobotDataset("local/synthetic", root=dataset).hf_dataset.with_format("numpy")[:]["action"])
    np.testing.assert_allclose(stats["action"]["min"], actions.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["max"], actions.max(0), rtol=1e-6)
    assert stats["observation.state"]["mean"].shape == (9,) and stats["observation.state"]["std"].shape == (9,)


@torch.no_grad()
def test_cached_samples_equal_uncached(dataset, frozen, tmp_path):
    backbone, tokenizer = frozen
    cache = build_cache(dataset, tmp_path / "cache", backbone, tokenizer, LAYOUT, R, "tiny", "tiny",
                        features_dtype="float32")  # fmt: skip
    plain, cached = PolicySamples(dataset, LAYOUT), PolicySamples(dataset, LAYOUT, cache=cache)
    assert len(plain) == len(cached)
    black = backbone.black(R, R)
    for i in (0, 1, 5, 17, 29, 30, 56, 57, 80):  # starts, middles, ends of the three episodes
        a, b = plain[i], cached[i]
        assert "frames_tv3hw" not in b and "features_vnd" not in a
        for key in ("times_t", "frame_is_pad", "state", "actions_ha", "action_is_pad", "history_ka",
                    "history_is_pad", "instruction"):  # fmt: skip
            if key == "instruction":
                assert a[key] == b[key]
            else:
                torch.testing.assert_close(a[key], b[key], msg=key)
        # what DeltaWAM computes from the frames: anchor maps, token t = g(frame t-1, frame t), g(black, frame 0)
        feats = backbone(a["frames_tv3hw"])  # (T, V, N, D)
        torch.testing.assert_close(b["features_vnd"], feats[LAYOUT.context - 1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(b["tokens_tvd"][1:], tokenizer.encode(feats[:-1], feats[1:]), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(b["black_token_vd"], tokenizer.encode(black.expand_as(feats[0]), feats[0]),
                                   atol=1e-5, rtol=1e-5)  # fmt: skip
    # token 0 is g(frame - stride, frame) too: the token sample i - stride has at its second slot
    torch.testing.assert_close(cached[17]["tokens_tvd"][0], cached[15]["tokens_tvd"][1])
    # held in memory (the cache fits the budget) or read from the files per sample: the same samples
    held_cache = FrameCache(tmp_path / "cache", memory_bytes=2**30)
    assert cache.held is None and held_cache.held == {}
    held = PolicySamples(dataset, LAYOUT, cache=held_cache)
    for i in range(len(held)):
        for key, value in held[i].items():
            assert value == cached[i][key] if key == "instruction" else torch.equal(value, cached[i][key]), (i, key)
    assert sorted(held_cache.held) == [0, 1, 2]
    # float16 storage (the default) stays within half precision of the same maps
    half = build_cache(dataset, tmp_path / "half", backbone, tokenizer, LAYOUT, R, "tiny", "tiny")
    f16 = PolicySamples(dataset, LAYOUT, cache=half)[17]["features_vnd"]
    torch.testing.assert_close(f16, cached[17]["features_vnd"], atol=2e-2, rtol=2e-3)


def test_cache_refuses_another_model_or_stride_and_resumes(dataset, frozen, tmp_path):
    backbone, tokenizer = frozen
    folder = tmp_path / "cache"
    build_cache(dataset, folder, backbone, tokenizer, LAYOUT, R, "tiny", "tiny")
    other = SampleLayout(stride=3)
    with pytest.raises(ValueError, match="stride"):
        build_cache(dataset, folder, backbone, tokenizer, other, R, "tiny", "tiny")
    torch.manual_seed(1)
    with pytest.raises(ValueError, match="tokenizer"):
        build_cache(dataset, folder, backbone, DeltaTok(DeltaTokConfig.tiny()), LAYOUT, R, "tiny", "tiny")
    with pytest.raises(ValueError, match="resolution"):
        build_cache(dataset, folder, backbone, tokenizer, LAYOUT, 48, "tiny", "tiny")
    # the same tokenizer through another folder (a checkpoint's copy: `--init`) reads it; its weights, not its name
    assert build_cache(dataset, folder, backbone, tokenizer, LAYOUT, R, "tiny", "runs/x/policy/model/tokenizer")
    # an interrupted build (no index, one episode missing) encodes only what is missing
    kept = {p.name: p.stat().st_mtime_ns for p in folder.glob("ep-*.safetensors")}
    (folder / "index.json").unlink()
    (folder / "ep-000001.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="build it first"):
        FrameCache(folder)
    build_cache(dataset, folder, backbone, tokenizer, LAYOUT, R, "tiny", "tiny")
    now = {p.name: p.stat().st_mtime_ns for p in folder.glob("ep-*.safetensors")}
    assert now["ep-000000.safetensors"] == kept["ep-000000.safetensors"]
    assert now["ep-000001.safetensors"] != kept["ep-000001.safetensors"] and len(now) == 3


def test_wrong_cameras_or_fps_are_refused(dataset):
    with pytest.raises(ValueError, match="cameras"):
        PolicySamples(dataset, SampleLayout(cameras=("front", "wrist")))
    with pytest.raises(ValueError, match="fps"):
        PolicySamples(dataset, SampleLayout(fps=10.0))


def test_from_lerobot_reads_every_lerobot_form():
    b, t, r = 2, LAYOUT.num_frames, 16
    frames = torch.randint(0, 256, (b, t, 3, r, r), dtype=torch.uint8)
    state_t = torch.randn(b, t, 9)
    batch = {"observation.images.agentview": frames.float() / 255, "observation.images.eye_in_hand": frames.flip(-1),
             "observation.images.agentview_is_pad": torch.zeros(b, t, dtype=torch.bool),
             "observation.images.eye_in_hand_is_pad": torch.zeros(b, t, dtype=torch.bool),
             "observation.state": state_t, "action": torch.randn(b, 24, 7),
             "action_is_pad": torch.arange(24).expand(b, 24) >= 20, "task": ["a", "b"]}  # fmt: skip
    batch["observation.images.eye_in_hand_is_pad"][1, :2] = True
    out = from_lerobot(batch, LAYOUT)
    torch.testing.assert_close(out["frames_tv3hw"][:, :, 0], frames)  # float [0, 1] back to the same uint8
    torch.testing.assert_close(out["frames_tv3hw"][:, :, 1], frames.flip(-1))
    assert out["frame_is_pad"][1].tolist() == [True, True] + [False] * 8 and not out["frame_is_pad"][0].any()
    torch.testing.assert_close(out["state"], state_t[:, 3])  # the current step of lerobot-train's 10 offsets
    torch.testing.assert_close(out["history_ka"], batch["action"][:, :8])
    assert out["action_is_pad"][0].tolist() == [False] * 12 + [True] * 4 and out["instruction"] == ["a", "b"]
    now = from_lerobot({**batch, "observation.state": state_t[:, 3]}, LAYOUT)  # eval: the state of one step
    torch.testing.assert_close(now["state"], out["state"])
    with pytest.raises(KeyError, match="cameras"):
        from_lerobot({k: v for k, v in batch.items() if "eye_in_hand" not in k}, LAYOUT)
    with pytest.raises(ValueError, match="offsets"):
        from_lerobot({**batch, "action": batch["action"][:, :16]}, LAYOUT)
    with pytest.raises(ValueError, match="frames at offsets"):
        from_lerobot({**batch, "observation.images.agentview": frames[:, :4]}, LAYOUT)
