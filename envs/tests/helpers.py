"""Policies that misbehave on purpose; importable by the spawned evaluation workers."""

import os
import time

from deltawam_envs.expert import PickPlaceExpert


class FaultyExpert(PickPlaceExpert):
    """The expert, except that it hangs or kills its process in the episode whose block starts at ``trigger`` (xy)."""

    def __init__(self, trigger, mode: str):
        super().__init__()
        self.trigger, self.mode, self.faulty = tuple(trigger), mode, False

    def reset(self, instruction):
        super().reset(instruction)
        self.faulty = bool(abs(self.env.block_pos()[:2] - self.trigger).max() < 1e-6)

    def act(self, observation):
        if self.faulty:
            if self.mode == "hang":
                time.sleep(3600)
            os._exit(3)
        return super().act(observation)
