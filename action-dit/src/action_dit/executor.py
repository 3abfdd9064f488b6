"""Executing action chunks: query every ``query_every`` control steps, ensemble the overlapping chunks, post-process.

Temporal ensembling, and which way its weights run
--------------------------------------------------
At control step t every stored chunk that still covers t offers a prediction for t. A chunk predicted at step q has
*age* t - q (control steps since it was predicted; 0 = predicted at this very step). Its weight is

    w(age) = exp(-decay * age),   normalised over the chunks that cover t.

With the default ``decay = 0.1`` (the DeltaWAM paper's "age-decay 0.1") **newer predictions weigh more and older ones
are weighted down**: with 16-step chunks queried every 8 steps two chunks overlap, and the older one, 8 steps older,
gets exp(-0.8) = 0.449 of the newer one's weight. ``decay = 0`` is a uniform mean; a negative decay favours older
predictions (that is ACT's convention, whose positive k = -decay weights the oldest prediction most).
``ensemble=False`` executes the newest chunk alone (open loop).

Post-processing, after ensembling: the arm dimensions (all but ``gripper_dims``) are clipped to [-1, 1] and the gripper
dimensions are thresholded to {-1, +1} (> ``gripper_threshold`` -> +1 = closed, else -1 = open).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass
class ExecutorConfig:
    horizon: int = 16
    query_every: int = 8
    decay: float = 0.1
    """w(age) = exp(-decay * age), age in control steps since the prediction: > 0 favours newer predictions."""
    ensemble: bool = True
    gripper_dims: tuple[int, ...] = (6,)
    gripper_threshold: float = 0.0
    arm_limit: float = 1.0
    """Arm dimensions are clipped to [-arm_limit, arm_limit]."""

    def __post_init__(self) -> None:
        self.gripper_dims = tuple(int(d) for d in self.gripper_dims)
        if self.horizon < 1 or not 1 <= self.query_every <= self.horizon:
            raise ValueError(f"need 1 <= query_every <= horizon, got {self.query_every} and {self.horizon}")
        if not math.isfinite(self.decay):
            raise ValueError(f"decay must be finite, got {self.decay}")
        if self.arm_limit <= 0:
            raise ValueError(f"arm_limit must be > 0, got {self.arm_limit}")


class ChunkExecutor:
    """Turns chunks (H, A) or (B, H, A) into one action per control step. Chunks may be torch tensors (on any device)
    or numpy arrays; actions come back as float32 CPU tensors, or as numpy arrays when the chunks were numpy arrays.

    Use it in the control loop::

        executor = ChunkExecutor(ExecutorConfig())
        for t in range(max_steps):
            action = executor(lambda: policy_chunk(observation))  # queries only when needed
            ...
        executor.reset()  # between episodes

    or step by step with ``needs_query``, ``add_chunk`` and ``step``. A batch of environments shares one schedule; give
    environments with their own episode boundaries an executor each.
    """

    def __init__(self, config: ExecutorConfig | None = None, **overrides):
        if config is not None and overrides:
            raise ValueError("give either a config or keyword overrides, not both")
        self.config = config or ExecutorConfig(**overrides)
        self.reset()

    def reset(self) -> None:
        """Forgets every chunk and the executed history; the next step is step 0 and needs a query."""
        self.t = 0
        self._chunks: list[tuple[int, Tensor]] = []  # (query step, chunk (B, H, A)), oldest first
        self._executed: list[Tensor] = []
        self._batched: bool | None = None
        self._numpy = False
        self.last_raw: Tensor | None = None

    @property
    def needs_query(self) -> bool:
        """True at steps 0, query_every, 2 * query_every, ... and whenever no stored chunk covers the current step."""
        return self.t % self.config.query_every == 0 or not self._covering()

    def _covering(self) -> list[tuple[int, Tensor]]:
        h = self.config.horizon
        return [(q, c) for q, c in self._chunks if q <= self.t < q + h]

    def add_chunk(self, chunk) -> None:
        """Stores a chunk predicted at the current step (its first action is for this step)."""
        c = torch.as_tensor(chunk).detach().float().cpu()
        batched = c.ndim == 3
        if c.ndim not in (2, 3) or c.shape[-2] != self.config.horizon:
            raise ValueError(
                f"a chunk must be (H, A) or (B, H, A) with H = {self.config.horizon}, got {tuple(c.shape)}"
            )
        if not torch.isfinite(c).all():
            raise ValueError("the chunk contains NaN or Inf")
        c = c if batched else c.unsqueeze(0)
        if self._chunks:
            if self._batched != batched or self._chunks[-1][1].shape != c.shape:
                raise ValueError(f"chunk shape {tuple(c.shape)} differs from the earlier chunks'")
            if self._chunks[-1][0] == self.t:
                raise ValueError(f"a chunk was already added at step {self.t}")
        for d in self.config.gripper_dims:
            if not -c.shape[-1] <= d < c.shape[-1]:
                raise ValueError(f"gripper dim {d} is outside the action width {c.shape[-1]}")
        self._batched = batched
        self._numpy = isinstance(chunk, np.ndarray)
        self._chunks.append((self.t, c))

    def weights(self) -> list[tuple[int, float]]:
        """(age, normalised weight) of each chunk that covers the current step, oldest first."""
        ages = [self.t - q for q, _ in self._covering()]
        if not self.config.ensemble:
            return [(a, 1.0 if a == min(ages) else 0.0) for a in ages]
        raw = [math.exp(-self.config.decay * a) for a in ages]
        total = sum(raw)
        return [(a, r / total) for a, r in zip(ages, raw, strict=True)]

    def postprocess(self, action: Tensor) -> Tensor:
        """Clips the arm dimensions to [-arm_limit, arm_limit] and thresholds the gripper dimensions to {-1, +1}."""
        out = action.clamp(-self.config.arm_limit, self.config.arm_limit)
        for d in self.config.gripper_dims:
            out[..., d] = torch.where(action[..., d] > self.config.gripper_threshold, 1.0, -1.0)
        return out

    def step(self) -> Tensor | np.ndarray:
        """The action for the current step, (A,) or (B, A); then advances to the next step."""
        covering = self._covering()
        if not covering:
            raise RuntimeError(f"no chunk covers step {self.t}: add_chunk first (needs_query is True)")
        raw = sum(w * c[:, self.t - q] for (q, c), (_, w) in zip(covering, self.weights(), strict=True))
        self.last_raw = raw if self._batched else raw[0]
        action = self.postprocess(raw.clone())
        self._executed.append(action)
        self.t += 1
        self._chunks = [(q, c) for q, c in self._chunks if self.t < q + self.config.horizon]
        return self._out(action if self._batched else action[0])

    def _out(self, x: Tensor):
        return x.numpy() if self._numpy else x

    def __call__(self, query: Callable[[], Tensor | np.ndarray]) -> Tensor | np.ndarray:
        """Calls ``query()`` for a new chunk when one is due, then returns this step's action."""
        if self.needs_query:
            self.add_chunk(query())
        return self.step()

    def history(self, n: int, action_dim: int | None = None) -> tuple[Tensor, Tensor]:
        """The last ``n`` executed actions, oldest first, left-padded with zeros: ((B,) n, A) and a mask ((B,) n) that
        is True for real actions. ``action_dim`` is needed before the first step."""
        if self._executed:
            past = torch.stack(self._executed[-n:], dim=1)  # (B, k, A)
        else:
            if action_dim is None:
                raise ValueError("no action executed yet: pass action_dim")
            past = torch.zeros(1, 0, action_dim)
        b, k, a = past.shape
        acts = torch.cat([torch.zeros(b, n - k, a), past], dim=1)
        mask = torch.cat([torch.zeros(b, n - k, dtype=torch.bool), torch.ones(b, k, dtype=torch.bool)], dim=1)
        if self._batched:
            return self._out(acts), self._out(mask)
        return self._out(acts[0]), self._out(mask[0])
