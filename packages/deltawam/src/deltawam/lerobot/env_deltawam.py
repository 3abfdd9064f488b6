"""`DeltaWAMPickPlaceEnv`: the built-in pick-and-place task as a LeRobot env, `--env.type=deltawam_pickplace`.

`lerobot-eval --policy.path=CKPT --env.type=deltawam_pickplace` runs it as it runs LeRobot's own simulators: the env
is `deltawam_envs/PickPlace-LeRobot-v0` (the task under LeRobot's env contract), its two views come out as
`observation.images.agentview` / `.eye_in_hand` and its 9-d state as `observation.state`, the instruction as `task`.
"""

from dataclasses import dataclass

from deltawam_envs.convention import ACTION_DIM, STATE_DIM, VIEWS
from deltawam_envs.perturb import Family, Perturbation
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig


@EnvConfig.register_subclass("deltawam_pickplace")
@dataclass
class DeltaWAMPickPlaceEnv(EnvConfig):
    task: str | None = "pick_place"  # a variant of the built-in task (`deltawam-envs list builtin`)
    fps: int = 20
    episode_length: int = 300
    resolution: int = 256  # both views, square
    perturbation: Family | None = None  # a built-in perturbation family, at `severity`
    severity: float = 0.5

    def __post_init__(self) -> None:
        image = PolicyFeature(type=FeatureType.VISUAL, shape=(self.resolution, self.resolution, 3))
        self.features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
                         "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
                         **{f"pixels/{v}": image for v in VIEWS}}  # fmt: skip
        self.features_map = {"action": "action", "agent_pos": "observation.state",
                             **{f"pixels/{v}": f"observation.images.{v}" for v in VIEWS}}  # fmt: skip

    @property
    def package_name(self) -> str:
        return "deltawam_envs"  # importing it registers the gym ids

    @property
    def gym_id(self) -> str:
        return "deltawam_envs/PickPlace-LeRobot-v0"

    @property
    def gym_kwargs(self) -> dict:
        p = Perturbation(self.perturbation, self.severity) if self.perturbation else None
        return {"task": self.task, "resolution": self.resolution, "max_steps": self.episode_length, "perturbation": p}
