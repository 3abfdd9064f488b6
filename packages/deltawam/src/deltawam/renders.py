"""Renders of the built-in task with their labels, for pretraining a backbone on the task's domain and probing one.

The episodes are driven by `ExploringExpert` (the expert, interrupted by random moves with the gripper open or
closed), so the renders cover layouts, poses and grasps the demonstrations alone never show; each kept frame comes
with MuJoCo's segmentation of every view (`deltawam_envs.pickplace.SEGMENTS`) and the simulator's object positions.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

VIEWS = ("agentview", "eye_in_hand")


@dataclass
class Renders:
    frames: np.ndarray  # (T, V, R, R, 3) uint8
    segments: np.ndarray  # (T, V, R, R) uint8, indices into SEGMENTS
    blocks: np.ndarray  # (T, 3) block position (m)
    pads: np.ndarray  # (T, 3, 2) red, green, blue pad centres (m)
    table_point: Callable  # PickPlaceEnv.table_point of the (fixed) cameras

    def __len__(self) -> int:
        return len(self.frames)


def render(resolution: int, episodes: int, seed: int, every: int = 2, random_prob: float = 0.05,
           views: tuple[str, ...] = VIEWS) -> Renders:  # fmt: skip
    """Every `every`-th control step of `episodes` exploring episodes (seeds seed, seed+1, ...)."""
    from deltawam_envs import EnvConfig, ExploringExpert, PickPlaceEnv

    env = PickPlaceEnv(EnvConfig(resolution=resolution))
    frames, segments, blocks, pads = [], [], [], []
    try:
        for s in tqdm(range(seed, seed + episodes), desc=f"render (seeds {seed}+)", unit="ep"):
            policy = ExploringExpert(random_prob, seed=s)
            obs, _ = env.reset(seed=s)
            policy.bind(env)
            policy.reset(obs["instruction"])
            for step in range(env.max_steps):
                if step % every == 0:
                    frames.append(np.stack([obs[v] for v in views]))
                    segments.append(np.stack([env.segment(v) for v in views]))
                    blocks.append(env.block_pos())
                    pads.append(env.layout.pads.copy())
                obs, _, terminated, truncated, _ = env.step(policy.act(obs))
                if terminated or truncated:
                    break
        return Renders(np.stack(frames), np.stack(segments), np.stack(blocks), np.stack(pads), env.table_point)
    finally:
        env.close()


class RenderFrames(Dataset):
    """Sample i: every view of render i mod T, `{"frames": (V, 3, R, R) uint8, "labels": (V, R, R) uint8}`, the form
    `deltatok.pretrain.pretrain` takes (its sampler asks for steps x batch indices)."""

    def __init__(self, renders: Renders, length: int):
        self.frames = torch.from_numpy(renders.frames).permute(0, 1, 4, 2, 3)
        self.labels = torch.from_numpy(renders.segments)
        self.length = length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        i = index % len(self.frames)
        return {"frames": self.frames[i], "labels": self.labels[i]}
