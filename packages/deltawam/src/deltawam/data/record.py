"""`deltawam data record`: the built-in task's scripted expert (`deltawam_envs.PickPlaceExpert`) as a LeRobot v3
dataset, or with `--explore` the expert interrupted by random motion (`ExploringExpert`: renders to pretrain a
backbone on, every episode kept). Resumable: a rerun of the same command continues after the last committed episode
(see `writer.py`)."""

import re
from dataclasses import dataclass

from deltawam_envs import expert_episodes, exploring_episodes
from tqdm import tqdm

from deltawam.data.writer import EpisodeWriter

ENVS = ("builtin",)
FPS = 20  # the built-in task's control rate


@dataclass
class RecordConfig:
    env: str = "builtin"
    """which environment's expert to record; `builtin` (the pick-and-place task) is the one with a scripted expert"""
    episodes: int = 100
    """successful episodes the dataset should hold in the end (a rerun with more extends it)"""
    out: str = "runs/data/builtin"
    """dataset folder (LeRobot v3)"""
    resolution: int = 128
    """image side in pixels (a multiple of 16)"""
    cameras: tuple[str, ...] = ("agentview", "eye_in_hand")
    object_state: bool = False
    """also record the true object state in `observation.state` (block pose and target pad, also relative to the
    gripper, after the 9 robot values; `deltawam_envs.EnvConfig.object_state`): privileged, for policies that cannot
    localise the block from images"""
    explore: float = 0.0
    """0: the expert's successful episodes only; p > 0: `ExploringExpert` with a random-motion segment starting with
    probability p per step, every episode kept (pretraining renders, not demonstrations)"""
    noise: float = 0.0
    """DART: the standard deviation of Gaussian noise added to the expert's executed arm actions (units of the action,
    1 = 3 cm per step) while the dataset records the expert's own action, so that imitation learns the way back from
    states off the expert's path; episodes the noisy expert fails are left out"""
    turn: bool = True
    """the expert turns the gripper to the block's yaw; --no-turn keeps it fixed (the opening takes the block at any
    yaw)"""
    seed: int = 0
    """first expert seed; episodes use seeds seed, seed+1, ... (failed ones are left out and counted)"""
    commit_every: int = 10
    """episodes per commit: a killed run loses at most this many"""
    repo_id: str = ""
    """the dataset's repo id in its metadata (default local/<folder name>)"""

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.commit_every < 1:
            raise ValueError(f"--episodes and --commit-every must be >= 1, got {self.episodes}, {self.commit_every}")
        if not 0 <= self.explore <= 1:
            raise ValueError(f"--explore is a probability in [0, 1], got {self.explore}")
        if not 0 <= self.noise < float("inf"):
            raise ValueError(f"--noise is a standard deviation, >= 0; got {self.noise}")

    @classmethod
    def tiny(cls) -> "RecordConfig":
        return cls(episodes=4, resolution=32, out="runs/data/builtin-tiny", commit_every=2)


def _seed_of(source: str) -> int:
    match = re.fullmatch(r"(?:expert|exploring) seed (\d+)", source)
    if match is None:
        raise ValueError(f"unexpected expert episode source {source!r}")
    return int(match.group(1))


def record(config: RecordConfig) -> dict:
    if config.env not in ENVS:
        raise ValueError(f"no scripted expert for env '{config.env}'; choose one of {list(ENVS)}")
    if config.resolution % 16:
        raise ValueError(f"resolution must be a multiple of 16, got {config.resolution}")
    settings = {"env": config.env, "resolution": config.resolution, "cameras": list(config.cameras),
                "first_seed": config.seed, "object_state": config.object_state}  # fmt: skip
    if config.noise or not config.turn:  # only when set, so that datasets recorded before these options resume
        settings.update(noise=config.noise, turn=config.turn)
    if config.explore:
        if config.object_state:
            raise ValueError("--explore records pretraining renders: leave --object-state off")
        settings["explore"] = config.explore
    writer = EpisodeWriter(config.out, FPS, settings, config.commit_every, config.repo_id, robot_type="pick_place")
    seeds = [_seed_of(k) for k in writer.done]
    start = max(seeds) + 1 if seeds else config.seed
    already = len(writer.done)
    failed_before = list(writer.notes.get("failed_seeds", []))
    failed: list[str] = []
    with writer, tqdm(total=config.episodes, initial=min(already, config.episodes), desc="record", unit="ep") as bar:
        todo = max(0, config.episodes - already)
        if config.explore:
            episodes = exploring_episodes(todo, config.resolution, seed=start, random_prob=config.explore)
        else:
            expert = {"object_state": config.object_state, "noise": config.noise, "turn": config.turn}
            episodes = expert_episodes(todo, config.resolution, seed=start, failed=failed, **expert)
        for ep in episodes:
            writer.notes["failed_seeds"] = failed_before + [_seed_of(s) for s in failed]
            writer.add(ep.source, ep, list(config.cameras))
            bar.update()
    summary = {"out": config.out, "episodes": len(writer.done), "new": len(writer.done) - already,
               "failed_seeds": writer.notes.get("failed_seeds", [])}  # fmt: skip
    print(f"{summary['episodes']} expert episodes in {config.out} ({summary['new']} new); "
          f"{len(summary['failed_seeds'])} failed expert seeds left out")  # fmt: skip
    return summary
