"""Policies for evaluation: anything with ``reset(instruction)`` and ``act(observation) -> (7,) action or (H, 7)
chunk`` (a chunk is executed open-loop before the next query). ``bind(env)``, if present, is called once per episode
with the environment, in the process that runs it.

A `LanePolicy` answers several environments at once from one model: `evaluate` with workers then keeps the policy in
its own process and the workers send it their observations (a lane per worker), instead of each holding a copy."""

from typing import Protocol

import numpy as np

from .convention import ACTION_DIM, GRIPPER_OPEN
from .expert import PickPlaceExpert

__all__ = ["ExploringExpert", "LanePolicy", "Policy", "RandomPolicy", "ReplayPolicy", "PickPlaceExpert"]


class Policy(Protocol):
    def reset(self, instruction: str) -> None: ...

    def act(self, observation: dict) -> np.ndarray: ...


class LanePolicy(Protocol):
    """One episode per lane, each with its own state; `act_lanes` answers the lanes that ask, in one call."""

    def reset_lane(self, lane: int, instruction: str) -> None: ...

    def act_lanes(self, lanes: list[int], observations: list[dict]) -> list[np.ndarray]: ...


class RandomPolicy:
    """Uniform arm actions in [-1, 1], gripper open or closed at random; a floor for success rates."""

    def __init__(self, seed: int = 0):
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, instruction: str) -> None:
        pass

    def act(self, observation) -> np.ndarray:
        a = self._rng.uniform(-1, 1, ACTION_DIM)
        a[-1] = np.sign(a[-1]) or 1.0
        return a


class ReplayPolicy:
    """Plays back recorded actions (one chunk per query of ``chunk`` steps), then holds still with the gripper open."""

    def __init__(self, actions, chunk: int = 1):
        self.actions = np.asarray(actions, dtype=np.float64).reshape(-1, ACTION_DIM)
        self.chunk = chunk
        self._t = 0

    def reset(self, instruction: str) -> None:
        self._t = 0

    def act(self, observation) -> np.ndarray:
        if self._t >= len(self.actions):
            return np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], dtype=np.float64)
        out = self.actions[self._t : self._t + self.chunk]
        self._t += len(out)
        return out if self.chunk > 1 else out[0]


class ExploringExpert(PickPlaceExpert):
    """The scripted expert, interrupted at random by segments of random motion with the gripper open or closed: the
    varied renders a backbone is pretrained on (poses, grasps and layouts the expert alone never shows). With
    probability `random_prob` per step a segment of 3 to `max_segment` steps of one random action starts."""

    def __init__(self, random_prob: float = 0.05, max_segment: int = 15, seed: int = 0):
        super().__init__()
        if not 0 <= random_prob <= 1:
            raise ValueError(f"random_prob must be in [0, 1], got {random_prob}")
        self.random_prob, self.max_segment = random_prob, max(3, max_segment)
        self._rng = np.random.default_rng(seed)
        self._segment, self._left = np.zeros(ACTION_DIM), 0

    def reset(self, instruction: str) -> None:
        super().reset(instruction)
        self._left = 0

    def act(self, observation) -> np.ndarray:
        expert = super().act(observation)  # keeps the expert's phase machine current
        if self._left == 0 and self._rng.random() < self.random_prob:
            self._segment = self._rng.uniform(-1, 1, ACTION_DIM)
            self._segment[-1] = self._rng.choice([-1.0, 1.0])
            self._left = int(self._rng.integers(3, self.max_segment + 1))
        if self._left > 0:
            self._left -= 1
            return self._segment.copy()
        return expert
