"""Episodes into a LeRobot v3 dataset, in commits, so that a killed run loses at most the episodes since its last
commit and a rerun continues from there.

LeRobot's writer keeps Parquet files open between episodes (their footers are written by `finalize()`), so a process
killed mid-recording leaves files that cannot be read back and an `info.json` that counts episodes whose metadata was
never flushed. Here the dataset is written in sessions of at most `commit_every` episodes: each session is a
`LeRobotDataset.create`/`resume` followed by `finalize()`, after which a journal (`.deltawam/journal.json`, written
atomically) records the episodes now safe, the files of the dataset and a copy of the metadata files a session rewrites
(`info.json`, `stats.json`, `tasks.parquet`). The copies go into a new folder first and the journal names it: writing
the journal is the one step that switches from one commit to the next, so a kill at any point of a commit leaves the
old commit or the new one, whole. On opening, anything not in the journal is removed and those files are restored:
the dataset is exactly the last committed one. (`resume` starts new data, video and episode-metadata files, so a
session never modifies the files of an earlier commit except those three.) A journal of no episode (a first session
that failed) pins nothing: the folder starts over.
"""

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from deltawam_common.files import atomic_write
from deltawam_envs.convention import ACTION_NAMES, STATE_NAMES

# The journal and its copies are this writer's, never the dataset's: under .cache/huggingface, which huggingface_hub
# never uploads (LeRobotDataset.push_to_hub uploads everything else but images/).
JOURNAL_DIR = ".cache/huggingface/deltawam"
JOURNAL = "journal.json"
PROVENANCE = "meta/deltawam.json"  # what was recorded and how (settings, fps, counters): uploaded with the data
REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", PROVENANCE)  # rewritten in place
IMAGE_NAMES = ["height", "width", "channels"]


def features_of(observation: dict, action: np.ndarray, cameras: list[str], use_videos: bool = True) -> dict:
    """LeRobot features of one control step in the envs convention: `observation.images.<camera>` (R, R, 3),
    `observation.state` (S,) float32, `action` (A,) float32."""
    missing = [c for c in [*cameras, "state"] if c not in observation]
    if missing:
        raise KeyError(f"observation lacks {missing}; it has {sorted(observation)}")
    out = {}
    for c in cameras:
        image = np.asarray(observation[c])
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"camera {c}: expected uint8 (R, R, 3), got {image.dtype} {image.shape}")
        out[f"observation.images.{c}"] = {"dtype": "video" if use_videos else "image", "shape": tuple(image.shape),
                                          "names": IMAGE_NAMES}  # fmt: skip
    s, a = np.asarray(observation["state"]).shape, np.asarray(action).shape
    out["observation.state"] = {
        "dtype": "float32",
        "shape": s,
        "names": value_names(s[0], STATE_NAMES, "state", "object_state"),
    }
    out["action"] = {"dtype": "float32", "shape": a, "names": value_names(a[0], ACTION_NAMES, "action")}
    return out


def value_names(width: int, known: tuple[str, ...], prefix: str, extra: str | None = None) -> list[str]:
    """The convention's names of a vector's values, then `extra`_0.. for values past them (the built-in task's
    object state); a vector shorter than the convention's is of another layout: `prefix`_0.."""
    if width < len(known):
        return [f"{prefix}_{i}" for i in range(width)]
    return [*known, *(f"{extra or prefix}_{i}" for i in range(width - len(known)))]


def frame_of(observation: dict, action: np.ndarray, instruction: str, cameras: list[str]) -> dict:
    frame = {f"observation.images.{c}": np.ascontiguousarray(observation[c]) for c in cameras}
    frame["observation.state"] = np.asarray(observation["state"], dtype=np.float32)
    frame["action"] = np.asarray(action, dtype=np.float32)
    frame["task"] = instruction
    return frame


def _internal(rel: Path) -> bool:
    return rel.parts[: len(Path(JOURNAL_DIR).parts)] == Path(JOURNAL_DIR).parts


def _jsonable(features: dict) -> dict:
    return json.loads(json.dumps(features, default=list))


@dataclass
class EpisodeWriter:
    """Append episodes (each under a unique `key`) to the dataset at `root`; `done` holds the committed keys.

    `settings` (e.g. the resolution and cameras) are stored in the journal: reopening with other settings or other
    features is refused, since the dataset would mix two kinds of episodes."""

    root: str | Path
    fps: int
    settings: dict
    commit_every: int = 10
    repo_id: str = ""
    robot_type: str | None = None
    use_videos: bool = True
    done: list[str] = field(default_factory=list, init=False)
    notes: dict = field(default_factory=dict, init=False)  # free-form counters committed with the episodes
    _features: dict | None = field(default=None, init=False)
    _dataset: object = field(default=None, init=False)
    _pending: list[str] = field(default_factory=list, init=False)
    _saving: bool = field(default=False, init=False)
    _committed_notes: dict = field(default_factory=dict, init=False)
    _commits: int = field(default=0, init=False)

    def __post_init__(self):
        self.root = Path(self.root)
        self.repo_id = self.repo_id or f"local/{self.root.name}"
        if self.commit_every < 1:
            raise ValueError(f"commit_every must be >= 1, got {self.commit_every}")
        journal = self.root / JOURNAL_DIR / JOURNAL
        if journal.is_file() and not json.loads(journal.read_text())["done"]:
            shutil.rmtree(self.root)  # nothing was committed here: other settings may start it afresh
        if journal.is_file():
            state = json.loads(journal.read_text())
            if state["settings"] != _jsonable(self.settings) or state["fps"] != self.fps:
                raise ValueError(
                    f"{self.root} was recorded with {state['settings']} at {state['fps']} fps, this run asks for "
                    f"{_jsonable(self.settings)} at {self.fps} fps: use another output folder or the same settings"
                )
            self.done, self.notes, self._features = state["done"], state["notes"], state["features"]
            self._committed_notes = json.loads(json.dumps(self.notes))
            self._commits = state.get("commit", 0)
            self._rollback(state)
        elif self.root.exists() and any(self.root.iterdir()):
            raise FileExistsError(
                f"{self.root} exists and is not a dataset this command was writing (no {JOURNAL_DIR}/{JOURNAL}): "
                "choose another output folder"
            )

    # -- the journal ------------------------------------------------------------------------------------------------
    def _files(self) -> dict[str, int]:
        return {
            str(p.relative_to(self.root)): p.stat().st_size
            for p in sorted(self.root.rglob("*"))
            if p.is_file() and not _internal(p.relative_to(self.root))
        }

    def _rollback(self, state: dict) -> None:
        """Remove whatever a killed session left and restore the metadata it rewrote: the last commit, exactly."""
        kept = state["files"]
        for rel in self._files():
            if rel not in kept:
                (self.root / rel).unlink()
        copies = self.root / JOURNAL_DIR / state.get("committed", "committed")
        for rel in REWRITTEN:
            saved = copies / rel
            if saved.is_file():
                shutil.copy2(saved, self.root / rel)
        self._drop_copies_but(copies.name)
        for d in sorted((p for p in self.root.rglob("*") if p.is_dir()), reverse=True):
            if not _internal(d.relative_to(self.root)) and not any(d.iterdir()):
                d.rmdir()
        changed = [r for r, size in kept.items() if (self.root / r).stat().st_size != size]
        missing = [r for r in kept if not (self.root / r).is_file()]
        if missing or changed:
            raise RuntimeError(f"{self.root}: committed files are missing {missing} or were changed {changed}")

    def _commit(self) -> None:
        if self._dataset is not None:
            self._dataset.finalize()
            self._dataset = None
        self.done += self._pending
        self._pending = []
        self._commits += 1
        copies = self.root / JOURNAL_DIR / f"committed-{self._commits:06d}"
        shutil.rmtree(copies, ignore_errors=True)  # left by a commit killed before its journal: never named
        provenance = {"fps": self.fps, "settings": _jsonable(self.settings), "episodes": len(self.done),
                      "notes": self.notes}  # fmt: skip
        (self.root / PROVENANCE).parent.mkdir(parents=True, exist_ok=True)  # none yet when no episode was written
        (self.root / PROVENANCE).write_text(json.dumps(provenance, indent=1) + "\n")
        for rel in REWRITTEN:  # copies into a folder of their own first, the journal that names it last
            if (self.root / rel).is_file():
                (copies / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(self.root / rel, copies / rel)
        state = {"fps": self.fps, "settings": _jsonable(self.settings), "features": self._features,
                 "done": self.done, "notes": self.notes, "files": self._files(), "commit": self._commits,
                 "committed": copies.name}  # fmt: skip
        atomic_write(self.root / JOURNAL_DIR / JOURNAL, lambda p: Path(p).write_text(json.dumps(state, indent=1)))
        self._committed_notes = json.loads(json.dumps(self.notes))
        self._drop_copies_but(copies.name)

    def _drop_copies_but(self, name: str) -> None:
        for old in (self.root / JOURNAL_DIR).glob("committed*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)

    # -- writing ------------------------------------------------------------------------------------------------------
    def _open(self, features: dict):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if self.done:
            return LeRobotDataset.resume(self.repo_id, root=self.root)
        if self.root.exists():  # a first session that never committed: start over
            shutil.rmtree(self.root)
        return LeRobotDataset.create(self.repo_id, fps=self.fps, features=features, root=self.root,
                                     robot_type=self.robot_type, use_videos=self.use_videos)  # fmt: skip

    def add(self, key: str, steps, cameras: list[str]) -> None:
        """One episode, `steps` an iterable of (observation, action, instruction) as `deltawam_envs.Episode` yields."""
        if key in self.done or key in self._pending:
            raise ValueError(f"episode {key} is already in {self.root}")
        steps = list(steps)
        if not steps:
            raise ValueError(f"episode {key} has no steps")
        features = _jsonable(features_of(steps[0][0], steps[0][1], cameras, self.use_videos))
        if self._features is None:
            self._features = features
        elif features != self._features:
            raise ValueError(f"episode {key} has features {features}, the dataset {self._features}")
        if self._dataset is None:
            self._dataset = self._open(features)
        for obs, action, instruction in steps:
            self._dataset.add_frame(frame_of(obs, action, instruction, cameras))
        self._saving = True  # an exception inside save_episode leaves the session unusable: not committed
        self._dataset.save_episode(parallel_encoding=False)
        self._saving = False
        self._pending.append(key)
        if len(self._pending) >= self.commit_every:
            self._commit()

    def close(self) -> None:
        """Commit the episodes saved since the last commit (`finalize()` of the session)."""
        if self._dataset is not None:
            self._dataset.clear_episode_buffer()  # a partly added episode is dropped
            self._commit()
        elif json.loads(json.dumps(self.notes)) != self._committed_notes:  # e.g. failures found after the last commit
            self._commit()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        if not self._saving:  # on an error or Ctrl-C between episodes, what was saved is kept
            self.close()
