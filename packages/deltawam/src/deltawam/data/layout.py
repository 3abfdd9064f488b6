"""Where a training sample's frames and actions sit in time, and the one conversion from a LeRobot batch (what
`LeRobotDataset` with `delta_timestamps`, or `lerobot-train`, yields) to the policy batch `DeltaWAM.loss` reads.

Offsets are in control steps relative to the current frame: frames at `-(context-1)*stride .. 0` (the context) and
`stride .. future*stride` (the true future the oracle needs); actions at `-history .. horizon-1` (the executed
history, then the chunk). At 20 Hz, stride 2: frames at -0.3 .. +0.6 s.
"""

from dataclasses import dataclass

import torch

IMAGE_PREFIX = "observation.images."


@dataclass(frozen=True)
class SampleLayout:
    cameras: tuple[str, ...] = ("agentview", "eye_in_hand")
    context: int = 4
    stride: int = 2
    future: int = 6
    horizon: int = 16
    history: int = 8
    fps: float = 20.0

    @classmethod
    def of(cls, config) -> "SampleLayout":
        """The layout of a `WAMConfig` (or anything with its fields): the model's context, stride, trained lookahead
        (`max_future_steps`), horizon, history, cameras and fps."""
        return cls(tuple(config.cameras), config.context, config.stride, config.max_future_steps, config.horizon,
                   config.history, float(config.fps))  # fmt: skip

    @property
    def frame_offsets(self) -> list[int]:
        return [(i - self.context + 1) * self.stride for i in range(self.context + self.future)]

    @property
    def action_offsets(self) -> list[int]:
        return list(range(-self.history, self.horizon))

    @property
    def num_frames(self) -> int:
        return self.context + self.future

    def times(self) -> torch.Tensor:
        """(T,) seconds of the frames relative to now."""
        return torch.tensor(self.frame_offsets, dtype=torch.float32) / self.fps

    def image_keys(self) -> list[str]:
        return [IMAGE_PREFIX + c for c in self.cameras]

    def delta_timestamps(self) -> dict[str, list[float]]:
        """For `LeRobotDataset(..., delta_timestamps=...)`: every camera at the frame offsets, the state now only,
        the actions at the action offsets."""
        frames = [o / self.fps for o in self.frame_offsets]
        out = {key: frames for key in self.image_keys()}
        out["observation.state"] = [0.0]
        out["action"] = [o / self.fps for o in self.action_offsets]
        return out


def to_uint8(images: torch.Tensor) -> torch.Tensor:
    """LeRobot images (float in [0, 1], or already uint8) as uint8."""
    if images.dtype == torch.uint8:
        return images
    return (images.float() * 255).round().clamp(0, 255).to(torch.uint8)


def current_state(state: torch.Tensor, layout: SampleLayout) -> torch.Tensor:
    """(B, S) from (B, S), (B, 1, S) (the state now only) or (B, T, S) (the state at every frame offset)."""
    if state.dim() == 2:
        return state
    if state.dim() == 3 and state.shape[1] == 1:
        return state[:, 0]
    if state.dim() == 3 and state.shape[1] == layout.num_frames:
        return state[:, layout.context - 1]
    raise ValueError(f"observation.state: expected (B, S), (B, 1, S) or (B, {layout.num_frames}, S), "
                     f"got {tuple(state.shape)}")  # fmt: skip


def from_lerobot(batch: dict, layout: SampleLayout, with_frames: bool = True) -> dict:
    """A batched LeRobot dict -> the policy batch (plan "Training sample", with a leading B).

    In: `observation.images.<camera>` (B, T, 3, R, R) float [0, 1] or uint8 with `<key>_is_pad` (B, T);
    `observation.state` (B, S), (B, 1, S) or (B, T, S) (lerobot-train loads every `observation.*` key at the frame
    offsets: the current one is taken); `action` (B, K + H, A) at the action offsets with `action_is_pad`; `task`.
    Out: `frames_tv3hw` uint8 (B, T, V, 3, R, R), `times_t`, `frame_is_pad` (B, T), `state` (B, S), `actions_ha`,
    `action_is_pad`, `history_ka`, `history_is_pad`, `instruction` (list of str)."""
    t, k, h = layout.num_frames, layout.history, layout.horizon
    out: dict = {}
    if with_frames:
        missing = [key for key in layout.image_keys() if key not in batch]
        if missing:
            have = sorted(key for key in batch if key.startswith(IMAGE_PREFIX) and not key.endswith("_is_pad"))
            raise KeyError(f"batch lacks cameras {missing} (has {have}): set the policy's cameras to the dataset's")
        views = [batch[key] for key in layout.image_keys()]
        for key, v in zip(layout.image_keys(), views, strict=True):
            if v.dim() != 5 or v.shape[1] != t or v.shape[2] != 3:
                raise ValueError(f"{key}: expected (B, {t}, 3, R, R) frames at offsets {layout.frame_offsets}, "
                                 f"got {tuple(v.shape)}")  # fmt: skip
        out["frames_tv3hw"] = torch.stack([to_uint8(v) for v in views], dim=2)
        pads = [batch.get(f"{key}_is_pad") for key in layout.image_keys()]
        pads = [p for p in pads if p is not None]
        b = views[0].shape[0]
        out["frame_is_pad"] = (
            torch.stack(pads).any(0) if pads else torch.zeros(b, t, dtype=torch.bool, device=views[0].device)
        )
    out["state"] = current_state(batch["observation.state"], layout).float()
    b = out["state"].shape[0]
    out["times_t"] = layout.times().to(out["state"].device).expand(b, t)
    if "frame_is_pad" not in out:
        out["frame_is_pad"] = torch.zeros(b, t, dtype=torch.bool, device=out["state"].device)
    actions = batch["action"]
    if actions.dim() != 3 or actions.shape[1] != k + h:
        raise ValueError(f"action: expected (B, {k + h}, A) at offsets {layout.action_offsets[0]}.."
                         f"{layout.action_offsets[-1]}, got {tuple(actions.shape)}")  # fmt: skip
    pad = batch.get("action_is_pad")
    if pad is None:
        pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
    out["history_ka"], out["actions_ha"] = actions[:, :k].float(), actions[:, k:].float()
    out["history_is_pad"], out["action_is_pad"] = pad[:, :k].bool(), pad[:, k:].bool()
    task = batch.get("task", [""] * b)
    out["instruction"] = [task] * b if isinstance(task, str) else list(task)
    return out
