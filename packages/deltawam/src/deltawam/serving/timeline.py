"""`StepTimeline`: an `OnlinePolicy` fed by a remote client that reports control steps, not one frame per step.

LeRobot's async robot client sends an observation only while its action queue runs low, stamped with the step of
the last action it executed (`TimedObservation.timestep`), and the server keeps only some of them for inference. The
policy's buffers count strides in control steps, so the timeline places every frame that arrives at its step:

- Frames: `arrive(step, observation)` keeps each step's first frame (an idle robot sends the same step again; that
  first one is the frame the server predicts from, as LeRobot never predicts a step twice). `predict(step)` feeds the
  kept frames up to `step` in step order, and a step that sent none holds the frame before it (`OnlinePolicy.hold`):
  the context frame at `step - k * stride` is the newest frame at or before that step, the image a camera read then
  would still have shown. Holding was chosen over keeping frames keyed by step and picking the ones at the strides
  because the ring buffers then stay what they are on a robot that observes every step (one backbone pass per frame,
  the history never recomputed); the two pick the same frames. Frames too old to reach the context are dropped.
- Executed actions: the stock client reports none (it only runs its robot), so the timeline infers them. It mirrors the
  client's action queue: each chunk sent is merged as the client merges it (`_aggregate_action_queues`: actions at
  or before the last executed step are dropped, overlapping steps combined by the client's aggregate function), and
  an observation at step t > 0 says that the actions up to t were executed (the client stamps max(last executed,
  0), so a 0 says nothing). The history of a query at step t holds the executed actions before t (training's
  history offsets -K..-1), in the policy's units (normalised by the server's preprocessor; the client's blend of two
  chunks is affine, its weights summing to one, so it commutes with the normalisation). The mirror assumes the client
  merged a chunk before executing any step the server had not yet heard of: only a step executed between the chunk's
  leaving and its arrival (a round trip, usually well under a control step) can be recorded as the blend the client
  would have executed one step later.

Steps are LeRobot's: the chunk for step t is labelled t, t+1, ... as LeRobot labels every policy's chunk.
"""

import threading
from collections import deque
from collections.abc import Callable

import numpy as np
import torch

from deltawam.online import OnlinePolicy

Aggregate = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class StepTimeline:
    """One client's timeline. `arrive` may run in any thread (it only files the frame); `predict` and `sent` run in
    the one thread that answers the client's requests for actions."""

    def __init__(self, policy: OnlinePolicy, aggregate: Aggregate):
        self.policy = policy
        self.aggregate = aggregate
        self._lock = threading.Lock()
        self._pending: dict[int, dict] = {}  # step -> observation, arrived, not yet in the buffers
        self._executed = -1  # the newest step an observation reported: the actions up to it were executed
        self._queue: dict[int, torch.Tensor] = {}  # step -> action (A,): the client's queue, as it merges chunks
        self.first: int | None = None  # the step of the episode's first frame (the policy's step 0)
        self.history: deque[tuple[int, torch.Tensor]] = deque(maxlen=policy.model.config.history)  # (step, action)
        self.last: dict = {}  # the latest prediction: its step, its context frames' steps, its history's steps

    @property
    def newest(self) -> int | None:
        """The step of the newest frame in the policy's buffers."""
        return None if self.first is None else self.first + self.policy.steps - 1

    def arrive(self, step: int, observation: dict) -> None:
        """An observation (envs convention) the client stamped with `step`."""
        with self._lock:
            if step > 0:  # the client stamps max(last executed, 0): a 0 is also "nothing executed yet"
                self._executed = max(self._executed, step)
            newest = self.newest
            if step not in self._pending and (newest is None or step > newest):
                self._pending[step] = observation

    def predict(self, step: int) -> np.ndarray:
        """The chunk (H, A) in the policy's units for the client's observation at `step`, its first action for
        `step`."""
        with self._lock:
            due = sorted(s for s in self._pending if s <= step)
            frames = [(s, self._pending.pop(s)) for s in due]
        start = step - self.policy.span + 1  # the oldest step the buffers hold after this frame
        frames = [f for i, f in enumerate(frames) if i + 1 == len(frames) or frames[i + 1][0] > start]
        frames = [(s, o) for s, o in frames if self.newest is None or s > self.newest]  # filed while the last fed
        for s, observation in frames:
            if self.first is None:
                self.first = s
                self.policy.reset(observation["instruction"])
            else:
                self.policy.hold(s - self.newest - 1)
            self.policy.observe(observation)
        if self.newest is None:
            raise RuntimeError(f"no observation arrived at or before step {step}")
        self.policy.hold(max(0, step - self.newest))
        self._record(step)
        chunk = self.policy.predict_chunk()
        self.last = {"step": step, "context_steps": [self.first + s for s in self.policy.last_query["context_steps"]],
                     "history_steps": [s for s, _ in self.history]}  # fmt: skip
        return chunk

    def _record(self, step: int) -> None:
        """The executed actions before `step` into the policy's history, from the mirrored queue."""
        with self._lock:
            done = sorted(s for s in self._queue if s < step)
            actions = [(s, self._queue.pop(s)) for s in done]
        for s, action in actions:
            self.policy.record_executed(action.numpy())
            self.history.append((s, action))

    def sent(self, step: int, actions: torch.Tensor) -> None:
        """The chunk (n, A) sent for `step` (its action i for step + i), merged into the mirrored queue as the client
        merges it."""
        with self._lock:
            executed = self._executed
            kept = {s: a for s, a in self._queue.items() if s <= executed}  # executed, not yet in the history
            for i, action in enumerate(actions.float().cpu()):
                s = step + i
                if s > executed:
                    kept[s] = self.aggregate(self._queue[s], action) if s in self._queue else action
            self._queue = kept
