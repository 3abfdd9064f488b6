"""Resumable stages: each stage owns one output folder and is skipped when that folder holds a finished stage.

A stage is finished when its folder holds `stage.json` (written atomically, last) with the stage's settings. A rerun
with the same settings skips it; a folder finished with other settings is refused (it would mix two runs); a folder
without `stage.json` is an interrupted stage, and its command resumes itself (training from its latest checkpoint,
recording and evaluation after their last finished episode).
"""

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from deltawam_common.files import atomic_write

MARKER = "stage.json"


class StageMismatch(ValueError):
    pass


def _plain(value: Any) -> Any:
    """JSON round trip, so that tuples and lists compare equal."""
    return json.loads(json.dumps(value, default=str))


def finished(folder: Path) -> dict | None:
    path = Path(folder) / MARKER
    return json.loads(path.read_text()) if path.is_file() else None


def run_stage(name: str, folder: Path, settings: dict, work: Callable[[], Any], log: Callable[[str], None] = print):
    """Run `work()` unless `folder` holds this stage finished with the same `settings`; returns the stage record
    ({"stage", "settings", "wall_s", "result", "skipped"})."""
    folder = Path(folder)
    settings = _plain(settings)
    done = finished(folder)
    if done is not None:
        if done.get("settings") != settings:
            changed = sorted(k for k in set(done["settings"]) | set(settings)
                             if done["settings"].get(k) != settings.get(k))  # fmt: skip
            raise StageMismatch(
                f"{folder} holds a finished '{name}' stage with other settings ({', '.join(changed)}): "
                f"use another --out, or delete {folder} to redo this stage"
            )
        log(f"[demo] {name}: done before ({done['wall_s']:.0f} s), skipped")
        return {**done, "skipped": True}
    resumed = folder.exists() and any(folder.iterdir())
    log(f"[demo] {name}: {'resuming' if resumed else 'running'} -> {folder}")
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = work()
    record = {"stage": name, "settings": settings, "wall_s": time.perf_counter() - start, "resumed": resumed,
              "result": _plain(result), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
              "finished_unix": time.time()}  # fmt: skip
    atomic_write(folder / MARKER, lambda p: Path(p).write_text(json.dumps(record, indent=2) + "\n"))
    log(f"[demo] {name}: finished in {record['wall_s']:.0f} s")
    return {**record, "skipped": False}
