"""The package's environments under LeRobot's env contract, for ``lerobot-eval --env.type=deltawam_pickplace``.

LeRobot's rollout reads observations ``{"pixels": {camera: (H, W, 3) uint8}, "agent_pos": state}``, the instruction
as ``task`` / ``task_description``, the step limit as ``_max_episode_steps``, and ``info["is_success"]`` from reset and
step. This wrapper gives exactly that and nothing else changes: the same physics, views, state and success. It is
pure Gymnasium; the LeRobot ``EnvConfig`` that makes it is the LeRobot plugin's (``deltawam.lerobot``).
"""

import gymnasium as gym

from .convention import VIEWS


class LeRobotContract(gym.Wrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Dict(
            {"pixels": gym.spaces.Dict({v: space[v] for v in VIEWS}), "agent_pos": space["state"]}
        )
        self._max_episode_steps = env.unwrapped.max_steps

    @property
    def task(self) -> str:
        return self.env.unwrapped.instruction  # as this episode's reset set it (the language family rewrites it)

    @property
    def task_description(self) -> str:
        return self.task

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._observation(obs), {**info, "is_success": False}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs), reward, terminated, truncated, {**info, "is_success": info["success"]}

    @staticmethod
    def _observation(obs: dict) -> dict:
        return {"pixels": {v: obs[v] for v in VIEWS}, "agent_pos": obs["state"]}
