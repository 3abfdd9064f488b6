"""A small generated LeRobot v3 dataset in the envs convention (tests, demos; no simulator, no download): a square
moves across each camera's image; the state holds its position, the action its velocity."""

from pathlib import Path

import numpy as np

from deltawam.data.writer import EpisodeWriter

INSTRUCTIONS = ("move the square right", "move the square down", "move the square to the corner")


def synthetic_episode(length: int, resolution: int, cameras: list[str], seed: int, state_dim: int = 9,
                      action_dim: int = 7) -> list[tuple[dict, np.ndarray, str]]:  # fmt: skip
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.2, 0.5, 2)
    vel = rng.uniform(0.005, 0.02, 2)
    side = max(2, resolution // 6)
    colors = rng.integers(60, 255, (len(cameras), 3))
    steps = []
    for t in range(length):
        p = pos + vel * t
        obs = {}
        for v, cam in enumerate(cameras):
            img = np.full((resolution, resolution, 3), 20 + 10 * v, np.uint8)
            q = p if v == 0 else p[::-1]  # the second view sees it transposed
            y, x = (np.clip(q, 0, 1) * (resolution - side)).astype(int)
            img[y : y + side, x : x + side] = colors[v]
            obs[cam] = img
        state = np.zeros(state_dim, np.float32)
        state[:2] = p
        state[2:] = rng.normal(0, 0.01, state_dim - 2)
        action = np.zeros(action_dim, np.float32)
        action[:2] = vel * 20 + rng.normal(0, 0.01, 2)
        action[-1] = 1.0 if t > length // 2 else -1.0
        obs["state"] = state
        steps.append((obs, action, INSTRUCTIONS[seed % len(INSTRUCTIONS)]))
    return steps


def write_synthetic_dataset(root: str | Path, episodes: int = 3, length: int = 30, resolution: int = 64,
                            cameras: tuple[str, ...] = ("agentview", "eye_in_hand"), fps: int = 20,
                            seed: int = 0, state_dim: int = 9) -> Path:  # fmt: skip
    """`episodes` episodes of `length` frames (lengths vary by up to 20% per episode) at `fps`."""
    settings = {"synthetic": True, "resolution": resolution, "cameras": list(cameras), "seed": seed}
    with EpisodeWriter(root, fps, settings, commit_every=max(1, episodes)) as writer:
        for e in range(episodes):
            n = max(2, int(length * (1 - 0.2 * (e % 3) / 2)))
            steps = synthetic_episode(n, resolution, list(cameras), seed + e, state_dim=state_dim)
            writer.add(f"synthetic {seed + e}", steps, list(cameras))
    return Path(root)


def write_public_libero_layout(root: str | Path, episodes: int = 2, length: int = 30, seed: int = 0) -> Path:
    """A generated dataset in the layout of the public LIBERO sets (lerobot/libero, HuggingFaceVLA/libero): cameras
    `image` and `wrist_image` at 256 x 256, an 8-d state, 7-d actions, 10 fps."""
    return write_synthetic_dataset(root, episodes, length, resolution=256, cameras=("image", "wrist_image"), fps=10,
                                   seed=seed, state_dim=8)  # fmt: skip
