"""Generated data and random tiny models for tests and offline demos (nothing is downloaded)."""

from pathlib import Path

import numpy as np
import torch
from deltawam_common.synthetic import moving_shapes

from deltatok import BackboneConfig, DeltaTok, DeltaTokConfig

TASKS = ("push the shapes to the left", "move the shapes up")


def make_tiny_backbone(folder: str | Path, seed: int = 0) -> BackboneConfig:
    """A random tiny DINOv3 saved as a folder, so every process and command loads the very same weights."""
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

    c = BackboneConfig.tiny()
    torch.manual_seed(seed)
    vit = DINOv3ViTModel(
        DINOv3ViTConfig(
            hidden_size=c.hidden_size, num_hidden_layers=c.num_layers, num_attention_heads=c.num_heads,
            intermediate_size=c.intermediate_size, num_register_tokens=c.num_register_tokens, patch_size=c.patch_size,
        )
    )  # fmt: skip
    vit.save_pretrained(folder)
    return BackboneConfig(model=str(folder), hidden_size=c.hidden_size, num_layers=c.num_layers,
                          num_heads=c.num_heads, intermediate_size=c.intermediate_size)  # fmt: skip


def make_tiny_tokenizer(folder: str | Path, seed: int = 0) -> Path:
    """A random DeltaTok of `DeltaTokConfig.tiny()` in the save_pretrained layout."""
    torch.manual_seed(seed)
    DeltaTok(DeltaTokConfig.tiny()).save_pretrained(folder)
    return Path(folder)


def make_lerobot_dataset(
    root: str | Path, num_episodes: int = 4, length: int = 40, size: int = 64, fps: int = 20, seed: int = 0
) -> Path:
    """A LeRobot v3 dataset of moving shapes seen by two cameras (`front`, and `wrist` = a flipped, zoomed view),
    one of `TASKS` per episode: multi-view robot-style data with instructions."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    image = {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    features = {"observation.images.front": image, "observation.images.wrist": image,
                "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
                "action": {"dtype": "float32", "shape": (2,), "names": ["dx", "dy"]}}  # fmt: skip
    root = Path(root)
    dataset = LeRobotDataset.create(f"local/{root.name}", fps=fps, features=features, root=root, use_videos=True)
    for e in range(num_episodes):
        frames = moving_shapes(length, 2 * size, 2 * size, seed=seed + e)
        for t in range(length):
            front = frames[t, ::2, ::2]
            wrist = np.ascontiguousarray(frames[t, size // 2 : size // 2 + size, size // 2 : size // 2 + size, ::-1])
            dataset.add_frame({"observation.images.front": np.ascontiguousarray(front),
                               "observation.images.wrist": wrist,
                               "observation.state": np.zeros(2, np.float32), "action": np.zeros(2, np.float32),
                               "task": TASKS[e % len(TASKS)]})  # fmt: skip
        dataset.save_episode()
    dataset.finalize()
    return root
