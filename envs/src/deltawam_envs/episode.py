"""One evaluation episode: reset, query the policy, execute actions or chunks, record success (and frames)."""

import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .base import EnvConfig
from .registry import TaskRef, make_env
from .video import write_mp4


@dataclass(frozen=True)
class EpisodeSpec:
    suite: str
    task: str
    seed: int
    trial: int
    video_path: str | None = None

    @property
    def key(self) -> str:
        return f"{self.suite}:{self.task}|seed={self.seed}|trial={self.trial}"

    @property
    def ref(self) -> TaskRef:
        return TaskRef(self.suite, self.task)


def reset_args(spec: EpisodeSpec) -> dict:
    """LIBERO: the protocol seed goes to LIBERO and the trial picks the stored initial state (openpi's protocol);
    the built-in task draws its whole layout from a seed derived from both."""
    if spec.suite == "builtin":
        seed = int(np.random.SeedSequence([spec.seed, spec.trial]).generate_state(1)[0])
        return {"seed": seed, "options": {}}
    return {"seed": spec.seed, "options": {"init_state": spec.trial}}


@dataclass
class EpisodeRunner:
    """Holds one environment at a time (re-made when the task changes or after an error)."""

    env_config: EnvConfig
    fps: int = 20
    _env: object = field(default=None, repr=False)
    _env_key: str | None = None

    def env(self, ref: TaskRef):
        if self._env_key != ref.key:
            self.close()
            self._env, self._env_key = make_env(ref, self.env_config), ref.key
        return self._env

    def run(self, policy, spec: EpisodeSpec) -> dict:
        start = time.monotonic()
        record = {"key": spec.key, **asdict(spec)}
        try:
            env = self.env(spec.ref)
            obs, _ = env.reset(**reset_args(spec))
            if hasattr(policy, "bind"):
                policy.bind(env)
            policy.reset(obs["instruction"])
            frames = [env.render()] if spec.video_path else None
            success, steps, done = False, 0, False
            while not done:
                actions = np.asarray(policy.act(obs), dtype=np.float64)
                for a in actions if actions.ndim == 2 else actions[None]:
                    obs, _, terminated, truncated, info = env.step(a)
                    steps += 1
                    if frames is not None:
                        frames.append(env.render())
                    success, done = bool(info["success"]), terminated or truncated
                    if done:
                        break
            if frames is not None:
                write_mp4(spec.video_path, frames, self.fps)
            record |= {"status": "ok", "success": success, "outcome": env.outcome(), "steps": steps,
                       "instruction": obs["instruction"]}  # fmt: skip
        except Exception as e:
            self.close()  # the environment may be in any state now
            record |= {"status": "error", "success": False, "error": f"{type(e).__name__}: {e}"}
            record["traceback"] = traceback.format_exc(limit=8)
        record["wall_s"] = round(time.monotonic() - start, 3)
        if record.get("video_path") and not (record["status"] == "ok" and Path(record["video_path"]).is_file()):
            record["video_path"] = None
        return record

    def close(self):
        if self._env is not None:
            self._env.close()
        self._env, self._env_key = None, None
