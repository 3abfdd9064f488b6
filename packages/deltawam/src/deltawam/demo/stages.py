"""Resumable stages: each stage owns one output folder and is skipped when that folder holds a finished stage.

A stage is finished when its folder holds `stage.json` (written atomically, last) with the stage's settings and the
finish times of the stages it was made from. A rerun with the same settings skips it; a folder finished with other
settings, or made from a stage redone since, is refused (it would mix two runs); a folder without `stage.json` is an
interrupted stage, and its command resumes itself (training from its latest checkpoint, recording and evaluation after
their last finished episode). What an unfinished stage began with is kept beside its folder (`<folder>.started.json`;
the folder is its command's, and a dataset writer removes files it did not write), so that a resume under other
settings, or after a stage it reads was redone, is refused too.
"""

import functools
import json
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from deltawam_common.files import atomic_write

MARKER = "stage.json"


class StageMismatch(ValueError):
    pass


def _plain(value: Any) -> Any:
    """JSON round trip, so that tuples and lists compare equal."""
    return json.loads(json.dumps(value, default=str))


@functools.cache
def code_commit() -> str | None:
    """The git commit this code runs from, with "+" when tracked files differ from it; None where this file is not
    tracked (an installed package, even inside another project's checkout). A resumed run holds stages made by
    several commits: each stage records its own."""
    here = Path(__file__)

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(here.parent), *args], capture_output=True, text=True, timeout=30)

    try:
        answers = [git("ls-files", "--error-unmatch", here.name), git("rev-parse", "--short=12", "HEAD"),
                   git("status", "--porcelain", "--untracked-files=no")]  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    if any(a.returncode for a in answers):
        return None
    return answers[1].stdout.strip() + ("+" if answers[2].stdout.strip() else "")


def finished(folder: Path) -> dict | None:
    path = Path(folder) / MARKER
    return json.loads(path.read_text()) if path.is_file() else None


def finish_times(upstream: Sequence[Path]) -> dict[str, str]:
    """{folder: when its stage finished} of the stages a stage reads; each must be finished."""
    times = {}
    for up in map(Path, upstream):
        done = finished(up)
        if done is None:
            raise RuntimeError(f"{up} is not a finished stage: run it first")
        times[str(up)] = done["finished"]
    return times


def started_marker(folder: Path) -> Path:
    return folder.parent / f"{folder.name}.started.json"


def check_made_alike(folder: Path, name: str, state: str, record: dict, settings: dict, made_from: dict) -> None:
    """A stage folder is skipped or continued only as it was made: with `settings`, from the upstream stages as they
    finished (`made_from`); `record` is its stage.json (`state` "a finished") or what it began with ("an
    interrupted")."""
    if record["settings"] != settings:
        before = record["settings"]
        changed = ", ".join(sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k)))
        raise StageMismatch(
            f"{folder} holds {state} '{name}' stage with other settings ({changed}): use another --out, or delete "
            f"{folder} to redo this stage"
        )
    redone = [up for up, t in made_from.items() if record.get("upstream", {}).get(up) != t]
    if redone:
        how = "as it was before being redone" if "upstream" in record else "by a version that did not record it"
        raise StageMismatch(
            f"{folder} holds {state} '{name}' stage made from {', '.join(redone)} {how}: delete {folder} to "
            f"redo this stage from it, or use another --out"
        )


def run_stage(name: str, folder: Path, settings: dict, work: Callable[[], Any], upstream: Sequence[Path] = (),
              log: Callable[[str], None] = print):  # fmt: skip
    """Run `work()` unless `folder` holds this stage finished with the same `settings` from the same `upstream`
    stages (the folders whose output it reads, as they finished); returns the stage record ({"stage", "settings",
    "upstream", "wall_s", "result", "skipped"})."""
    folder = Path(folder)
    settings, made_from = _plain(settings), finish_times(upstream)
    done = finished(folder)
    if done is not None:
        check_made_alike(folder, name, "a finished", done, settings, made_from)
        log(f"[demo] {name}: done before ({done['wall_s']:.0f} s), skipped")
        return {**done, "skipped": True}
    resumed = folder.exists() and any(folder.iterdir())
    began = started_marker(folder)
    if resumed and began.is_file():  # (an interrupted folder of a version that kept no marker resumes unchecked)
        check_made_alike(folder, name, "an interrupted", json.loads(began.read_text()), settings, made_from)
    log(f"[demo] {name}: {'resuming' if resumed else 'running'} -> {folder}")
    folder.mkdir(parents=True, exist_ok=True)
    intent = {"stage": name, "settings": settings, "upstream": made_from}
    atomic_write(began, lambda p: Path(p).write_text(json.dumps(intent, indent=2) + "\n"))
    start = time.perf_counter()
    result = work()
    record = {"stage": name, "settings": settings, "upstream": made_from, "wall_s": time.perf_counter() - start,
              "resumed": resumed, "result": _plain(result), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
              "finished_unix": time.time(), "commit": code_commit()}  # fmt: skip
    atomic_write(folder / MARKER, lambda p: Path(p).write_text(json.dumps(record, indent=2) + "\n"))
    began.unlink(missing_ok=True)
    log(f"[demo] {name}: finished in {record['wall_s']:.0f} s")
    return {**record, "skipped": False}
