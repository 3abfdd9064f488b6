"""Pairs straight from a LeRobot v3 dataset (our on-disk format for demonstrations)."""

import numpy as np
import pytest
import torch
from deltatok.configs import PairConfig
from deltatok.data import LeRobotPairs, make_pairs
from deltawam_common.synthetic import moving_shapes


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("lerobot") / "demo"
    features = {
        "observation.images.front": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
        "observation.images.wrist": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    }
    dataset = LeRobotDataset.create("local/demo", fps=20, features=features, root=root, use_videos=True)
    for episode in range(2):
        front, wrist = moving_shapes(16, 64, 64, seed=episode), moving_shapes(16, 64, 64, seed=10 + episode)
        for t in range(16):
            dataset.add_frame(
                {
                    "observation.images.front": front[t],
                    "observation.images.wrist": wrist[t],
                    "action": np.zeros(2, np.float32),
                    "task": "move the shapes",
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return root


def test_pairs_stay_inside_one_episode(lerobot_root):
    data = make_pairs(PairConfig(source=str(lerobot_root), resolution=32, camera="observation.images.front"), 20)
    assert isinstance(data, LeRobotPairs)
    assert data.spans == [(0, 16), (16, 32)] and data.fps == 20
    sample = data[3]
    assert sample["frames"].shape == (2, 3, 32, 32) and sample["frames"].dtype == torch.uint8
    assert 1 / 20 <= sample["gap_s"] <= 1 / 3 + 1e-6
    assert not torch.equal(sample["frames"][0], sample["frames"][1])


def test_every_camera_by_default_and_unknown_camera_named(lerobot_root):
    data = make_pairs(PairConfig(source=str(lerobot_root), resolution=32), 4)
    assert data.cameras == ["observation.images.front", "observation.images.wrist"]
    with pytest.raises(ValueError, match="observation.images.top"):
        make_pairs(PairConfig(source=str(lerobot_root), camera="observation.images.top"), 4)
