"""Chunks that arrive late, placed where they belong in time, ensembled by action_dit's `ChunkExecutor`.

The inference thread predicts a chunk from the observation of control step `q`; it reaches the control thread some
steps later (the query's latency). Its action i is meant for step q + i, so it is added to the executor *at step q*:
at step t the executor ensembles every chunk with q <= t < q + H, weighted exp(-decay * (t - q)), where the age t - q
counts from the observation the chunk was predicted from (newer observations weigh more). No action of a chunk is
shifted, padded or invented; a step that no received chunk covers is a late chunk, and the caller holds the arm.
"""

from __future__ import annotations

import numpy as np
from action_dit import ChunkExecutor, ExecutorConfig


class LateChunk(RuntimeError):
    """No received chunk covers the current control step."""


class ChunkTimeline:
    """`add(chunk, step, now)` as chunks arrive (query steps increasing), then `action(step)` once per control step,
    from the step at which the first chunk arrived on, every step."""

    def __init__(self, config: ExecutorConfig):
        self.executor = ChunkExecutor(config)
        self.config = config
        self.origin: int | None = None  # the control step of executor step 0: when the first chunk arrived
        self.last_query_step: int | None = None

    @property
    def started(self) -> bool:
        return self.origin is not None

    def add(self, chunk: np.ndarray, step: int, now: int) -> bool:
        """A normalised chunk (H, A) predicted from the observation of control step `step`, arriving at control
        step `now`. Returns False (and keeps nothing) when it covers no step from `now` on."""
        if self.last_query_step is not None and step <= self.last_query_step:
            raise ValueError(f"chunk of step {step} arrived after the chunk of step {self.last_query_step}")
        if step + self.config.horizon <= now:
            return False
        if self.origin is None:
            self.origin = now
        ex = self.executor
        current = ex.t
        ex.t = step - self.origin  # ChunkExecutor stores a chunk at its current step: put it at its query step
        try:
            ex.add_chunk(np.asarray(chunk, dtype=np.float32))
        finally:
            ex.t = current
        self.last_query_step = step
        return True

    def action(self, step: int) -> tuple[np.ndarray, list[tuple[int, float]]]:
        """The ensembled, post-processed (normalised) action for control `step` and the (age, weight) of each chunk
        in it, oldest first; raises LateChunk when no chunk covers the step."""
        if self.origin is None:
            raise LateChunk(f"no chunk has arrived by step {step}")
        ex = self.executor
        if step - self.origin != ex.t:
            raise ValueError(f"control step {step} is not the executor's next step {ex.t + self.origin}")
        weights = ex.weights()
        if not weights:
            raise LateChunk(
                f"no chunk covers step {step}: the newest was predicted from step {self.last_query_step} and covers "
                f"{self.config.horizon} steps"
            )
        return np.asarray(ex.step(), dtype=np.float32), weights
