"""`DeltaWAMPickPlaceRobot`: the built-in pick-and-place task as a LeRobot robot, `--robot.type=deltawam_pickplace`.

What LeRobot's robot-side tools (the async `robot_client` above all) drive when there is no arm: the simulator behind
`Robot`'s contract, stepped once per `send_action`. Its observation is the 9-d state, one float per `STATE_NAMES`
entry (LeRobot gathers them into `observation.state`), and both views as (R, R, 3) images (`observation.images.*`);
its action is one float per `ACTION_NAMES` entry. An episode that ends starts the next one (the next seed).
"""

import logging
from dataclasses import dataclass

import numpy as np
from deltawam_envs.base import EnvConfig
from deltawam_envs.convention import ACTION_NAMES, STATE_NAMES, VIEWS
from deltawam_envs.pickplace import PickPlaceEnv
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

log = logging.getLogger(__name__)


@RobotConfig.register_subclass("deltawam_pickplace")
@dataclass(kw_only=True)
class DeltaWAMPickPlaceRobotConfig(RobotConfig):
    task: str = "pick_place"  # a variant of the built-in task (`deltawam-envs list builtin`)
    resolution: int = 256  # both views, square
    episode_length: int = 300
    seed: int = 0  # of the first episode; each next episode takes the next seed


class DeltaWAMPickPlaceRobot(Robot):
    config_class = DeltaWAMPickPlaceRobotConfig
    name = "deltawam_pickplace"

    def __init__(self, config: DeltaWAMPickPlaceRobotConfig):
        super().__init__(config)
        self.config = config
        self.env: PickPlaceEnv | None = None
        self.seed = config.seed
        self._obs: dict | None = None

    @property
    def observation_features(self) -> dict:
        image = (self.config.resolution, self.config.resolution, 3)
        return {**dict.fromkeys(STATE_NAMES, float), **dict.fromkeys(VIEWS, image)}

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(ACTION_NAMES, float)

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # a simulator has nothing to calibrate

    def connect(self, calibrate: bool = True) -> None:
        env_config = EnvConfig(resolution=self.config.resolution, max_steps=self.config.episode_length)
        self.env = PickPlaceEnv(env_config, self.config.task)
        self._reset()

    def _reset(self) -> None:
        self._obs, _ = self.env.reset(seed=self.seed)
        log.info("episode %d (seed %d): %s", self.seed - self.config.seed, self.seed, self._obs["instruction"])

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        state = np.asarray(self._obs["state"], dtype=np.float32)
        return {**{n: float(v) for n, v in zip(STATE_NAMES, state, strict=True)}, **{v: self._obs[v] for v in VIEWS}}

    def send_action(self, action: dict) -> dict:
        a = np.array([action[n] for n in ACTION_NAMES], dtype=np.float32)
        self._obs, _, terminated, truncated, _ = self.env.step(a)
        if terminated or truncated:
            self.seed += 1
            self._reset()
        return action

    def disconnect(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
