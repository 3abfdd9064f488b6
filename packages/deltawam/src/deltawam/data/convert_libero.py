"""`deltawam data convert-libero`: LIBERO (robomimic-layout) HDF5 demonstrations into one LeRobot v3 dataset.

Each demo is replayed in simulation from its recorded initial state with `deltawam_envs.HDF5Replay` and re-rendered at
the chosen resolution in the envs convention (upright images, 9-d state): demos whose replay does not reach the
task's success predicates are left out and counted. Resumable: a rerun skips the demos already converted (or already
found to fail) and continues after the last commit (see `writer.py`).
"""

from dataclasses import dataclass, field
from pathlib import Path

import h5py
from deltawam_envs import HDF5Replay
from tqdm import tqdm

from deltawam.data.writer import EpisodeWriter

FPS = 20  # LIBERO's control rate


@dataclass
class ConvertConfig:
    sources: list[str] = field(default_factory=list)
    """HDF5 demo files, or folders searched for *.hdf5 (e.g. a LIBERO suite folder)"""
    out: str = "runs/data/libero"
    """dataset folder (LeRobot v3)"""
    resolution: int = 512
    """image side in pixels the demos are re-rendered at (a multiple of 16)"""
    cameras: tuple[str, ...] = ("agentview", "eye_in_hand")
    commit_every: int = 10
    """episodes per commit: a killed run loses at most this many"""
    repo_id: str = ""
    """the dataset's repo id in its metadata (default local/<folder name>)"""

    @classmethod
    def paper(cls) -> "ConvertConfig":
        return cls()

    @classmethod
    def tiny(cls) -> "ConvertConfig":
        return cls(resolution=32, out="runs/data/libero-tiny", commit_every=2)


def find_demo_files(sources: list[str]) -> list[Path]:
    if not sources:
        raise ValueError("no sources: pass --sources with LIBERO HDF5 files or folders of them")
    files = []
    for source in sources:
        path = Path(source)
        if path.is_dir():
            found = sorted(path.rglob("*.hdf5"))
            if not found:
                raise FileNotFoundError(f"no *.hdf5 file under {path}")
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise FileNotFoundError(f"{path} does not exist")
    names = [f.name for f in files]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"demo files with the same name in different folders: {twice}; convert them separately")
    return files


def demo_names(path: Path) -> list[str]:
    try:
        f = h5py.File(path, "r")
    except OSError as e:  # h5py's "file signature not found" names no file
        raise ValueError(f"{path}: not an HDF5 file ({e}); pass LIBERO's demo .hdf5 files or their folder") from None
    with f:
        if "data" not in f:
            raise ValueError(f"{path} is not a LIBERO/robomimic demo file (no 'data' group)")
        return sorted(f["data"].keys(), key=lambda k: int(k.split("_")[-1]))


def convert(config: ConvertConfig) -> dict:
    if config.resolution % 16:
        raise ValueError(f"resolution must be a multiple of 16, got {config.resolution}")
    files = find_demo_files(config.sources)
    demos = {f: demo_names(f) for f in files}
    settings = {"source": "libero-hdf5", "resolution": config.resolution, "cameras": list(config.cameras)}
    writer = EpisodeWriter(config.out, FPS, settings, config.commit_every, config.repo_id, robot_type="libero_panda")
    failed = dict(writer.notes.get("failed", {}))  # "file:demo" -> reason
    already = len(writer.done)
    total = sum(len(d) for d in demos.values())
    with writer, tqdm(total=total, initial=already + len(failed), desc="convert", unit="demo") as bar:
        for path in files:
            seen = set(writer.done) | set(failed)
            skip = tuple(d for d in demos[path] if f"{path.name}:{d}" in seen)
            if len(skip) == len(demos[path]):
                continue
            replay = HDF5Replay(path, resolution=config.resolution, skip=skip)
            reported = 0
            for ep in replay:
                for name, reason in replay.failed[reported:]:  # failures before this episode
                    failed[f"{path.name}:{name}"] = reason
                    bar.update()
                reported = len(replay.failed)
                writer.notes["failed"] = failed
                writer.add(f"{path.name}:{ep.source.rsplit(':', 1)[1]}", ep, list(config.cameras))
                bar.update()
            for name, reason in replay.failed[reported:]:
                failed[f"{path.name}:{name}"] = reason
                bar.update()
            writer.notes["failed"] = failed
    summary = {"out": config.out, "episodes": len(writer.done), "new": len(writer.done) - already,
               "failed": sorted(failed), "demos": total}  # fmt: skip
    print(f"{summary['episodes']} of {total} demos in {config.out} ({summary['new']} new); "
          f"{len(failed)} failed replays left out")  # fmt: skip
    return summary
