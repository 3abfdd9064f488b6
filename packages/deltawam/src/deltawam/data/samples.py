"""`PolicySamples`: stage-2 training samples from a LeRobot v3 dataset, one per frame (every frame can be "now").

Without a cache, frames come from `LeRobotDataset` with `delta_timestamps` (the layout's offsets; out-of-episode
offsets are clamped to the edge frame and flagged, LeRobot's own rule) and go through `from_lerobot`, the conversion
the LeRobot plugin uses too. With a `FrameCache` (cache.py), no video is decoded: the sample carries the cached anchor
features and delta tokens instead of frames, and the state/actions are indexed with the same clamping rule.
"""

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from deltawam.data.layout import SampleLayout, from_lerobot


def open_metadata(dataset: str | Path):
    """LeRobot metadata of a local dataset folder (meta/info.json) or a hub id."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    root = Path(dataset)
    if (root / "meta" / "info.json").is_file():
        return LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    if root.exists() or str(dataset).count("/") != 1:
        raise FileNotFoundError(f"{dataset} is not a LeRobot dataset folder (no meta/info.json) nor a hub id")
    return LeRobotDatasetMetadata(str(dataset))


def check_dataset(meta, layout: SampleLayout) -> None:
    """Fail, saying what to change, unless the dataset has the layout's cameras, a state, actions and its fps."""
    cameras = [k.removeprefix("observation.images.") for k in meta.camera_keys]
    missing = [c for c in layout.cameras if c not in cameras]
    if missing:
        raise ValueError(f"dataset {meta.root} has cameras {cameras}, the policy wants {list(layout.cameras)}: "
                         "set the policy's cameras to the dataset's")  # fmt: skip
    for key in ("observation.state", "action"):
        if key not in meta.features:
            raise ValueError(f"dataset {meta.root} has no {key} feature")
    if abs(float(meta.fps) - layout.fps) > 1e-6:
        raise ValueError(f"dataset {meta.root} runs at {meta.fps} fps, the policy at {layout.fps}: set its fps")


def match_dataset(config, meta):
    """`config` (a `WAMConfig`) fitted to a dataset as users have it: its frame rate (the stride keeping the context
    spacing in seconds, `WAMConfig.at_fps`), its cameras where the config's are not all in it (the dataset's, in its
    order, when there are as many), its state and action widths. What changed is printed."""
    import dataclasses

    changes = {}
    cameras = [k.removeprefix("observation.images.") for k in meta.camera_keys]
    if not set(config.cameras) <= set(cameras) and len(cameras) == len(config.cameras):
        changes["cameras"] = tuple(cameras)
    for field, key in (("state_dim", "observation.state"), ("action_dim", "action")):
        if key in meta.features and tuple(meta.features[key]["shape"]) != (getattr(config, field),):
            changes[field] = int(meta.features[key]["shape"][0])
    if "action_dim" in changes:
        keep = tuple(d for d in config.gripper_dims if -changes["action_dim"] <= d < changes["action_dim"])
        changes["gripper_dims"] = keep
    out = dataclasses.replace(config, **changes)
    if abs(float(meta.fps) - config.fps) > 1e-6:
        out = out.at_fps(float(meta.fps))
        changes |= {"fps": out.fps, "stride": out.stride}
    said = ", ".join(f"{k} {getattr(config, k)} -> {v}" for k, v in changes.items() if k != "gripper_dims")
    if said:
        print(f"model fitted to {meta.root}: {said}")
    return out


def clamped(positions: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions within an episode of `length` frames, clamped to its edges, and the padding flags (LeRobot's rule)."""
    return np.clip(positions, 0, length - 1), (positions < 0) | (positions >= length)


def policy_stats(dataset: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Normalisation statistics from the dataset's `meta.stats` (what `DeltaWAM.set_stats` reads, saved with it)."""
    stats = open_metadata(dataset).stats
    if stats is None or "observation.state" not in stats or "action" not in stats:
        raise ValueError(f"dataset {dataset} has no statistics of observation.state and action in meta/stats.json")
    return {key: {k: np.asarray(v) for k, v in stats[key].items()} for key in ("observation.state", "action")}


class PolicySamples(Dataset):
    """Samples of the plan's "Training sample": frames (or cached features + tokens), times, pads, state, action chunk,
    executed history, instruction.

    `resolution`: frames are centre-cropped and resized to it when the dataset's differ (None keeps them).
    `cache`: a `FrameCache` built for this dataset and model; its samples carry `features_vnd`, `tokens_tvd` and
    `black_token_vd` (g(black, first context frame)) instead of `frames_tv3hw`.
    `episodes`: a subset of episode indices (e.g. a validation split)."""

    def __init__(self, dataset: str | Path, layout: SampleLayout, resolution: int | None = None, cache=None,
                 episodes: list[int] | None = None, video_backend: str | None = None):  # fmt: skip
        self.layout, self.resolution, self.cache = layout, resolution, cache
        self.meta = open_metadata(dataset)
        check_dataset(self.meta, layout)
        self.root = Path(self.meta.root)
        if cache is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            self.dataset = LeRobotDataset(self.meta.repo_id, root=self.root, episodes=episodes,
                                          delta_timestamps=layout.delta_timestamps(), return_uint8=True,
                                          video_backend=video_backend)  # fmt: skip
            self.length = len(self.dataset)
        else:
            cache.check_dataset(self.meta)
            self._load_arrays(episodes)

    def _load_arrays(self, episodes: list[int] | None) -> None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        frames = LeRobotDataset(self.meta.repo_id, root=self.root).hf_dataset
        frames = frames.select_columns(["index", "episode_index", "frame_index", "task_index", "observation.state",
                                        "action"]).with_format("numpy")[:]  # fmt: skip
        self.state = np.stack(frames["observation.state"]).astype(np.float32)
        self.action = np.stack(frames["action"]).astype(np.float32)
        self.episode = np.asarray(frames["episode_index"])
        self.position = np.asarray(frames["frame_index"])
        self.task = np.asarray(frames["task_index"])
        order = np.argsort(np.asarray(frames["index"]), kind="stable")
        for name in ("state", "action", "episode", "position", "task"):
            setattr(self, name, getattr(self, name)[order])
        eps = self.meta.episodes
        rows = zip(eps["episode_index"], eps["dataset_from_index"], eps["dataset_to_index"], strict=True)
        bounds = {int(e): (int(a), int(b)) for e, a, b in rows}
        self.start = {e: a for e, (a, _) in bounds.items()}
        self.ep_len = {e: b - a for e, (a, b) in bounds.items()}
        keep = np.ones(len(self.episode), bool) if episodes is None else np.isin(self.episode, episodes)
        self.rows = np.flatnonzero(keep)
        self.length = len(self.rows)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        if self.cache is None:
            item = self.dataset[index]
            batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
            out = {
                k: (v[0] if isinstance(v, torch.Tensor) else v[0]) for k, v in from_lerobot(batch, self.layout).items()
            }
            r = self.resolution
            if r is not None and tuple(out["frames_tv3hw"].shape[-2:]) != (r, r):
                from deltaworld.data import center_resize

                f = out["frames_tv3hw"]
                out["frames_tv3hw"] = center_resize(f.flatten(0, 1), r).view(*f.shape[:3], r, r)
            return out
        return self._cached(int(self.rows[index]))

    def _cached(self, row: int) -> dict:
        lay = self.layout
        e, p = int(self.episode[row]), int(self.position[row])
        n, start = self.ep_len[e], self.start[e]
        _, frame_pad = clamped(p + np.asarray(lay.frame_offsets), n)
        actions, action_pad = clamped(p + np.asarray(lay.action_offsets), n)
        entry = self.cache.read(e, p, p + np.asarray(lay.frame_offsets), n)
        k = lay.history
        act = torch.from_numpy(self.action[start + actions])
        pad = torch.from_numpy(action_pad)
        return {
            "features_vnd": entry["features_vnd"],
            "tokens_tvd": entry["tokens_tvd"],
            "black_token_vd": entry["black_token_vd"],
            "times_t": lay.times(),
            "frame_is_pad": torch.from_numpy(frame_pad),
            "state": torch.from_numpy(self.state[row]),
            "actions_ha": act[k:],
            "action_is_pad": pad[k:],
            "history_ka": act[:k],
            "history_is_pad": pad[:k],
            "instruction": self.meta.tasks.iloc[int(self.task[row])].name,
        }
