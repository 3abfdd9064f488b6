"""``evaluate(policy, tasks, trials, seeds, workers)``: parallel, resumable, with a time limit per episode.

Episodes run in worker processes (spawned, so each owns its GL context); a worker that crashes, or an episode that runs
past ``timeout_s``, is recorded as an error for that episode, the worker is replaced and the run goes on. A policy
that serves lanes (``LanePolicy``: one model, one lane per worker) stays in this process: the workers step their
simulators and send each observation here, and the observations of all the workers that wait are answered in one
call (so N workers hold no model, and a GPU sees batches of N). Every finished
episode is appended to ``<out_dir>/episodes.jsonl`` at once; running the same command again skips the episodes already
there (and, with ``retry_errors``, re-runs the failed ones). ``config.json`` (the resolved config and the package
versions), ``summary.json``, ``summary.md`` and ``videos/`` (the first ``videos_per_task`` trials of the first seed of
every task) are written beside it.

``shard="K/N"`` runs the K-th of N deterministic shares of the planned episodes (every N-th, from the K-th), so N
machines can share one protocol; ``merge(folders, out_dir)`` joins the shards' folders into one, as if one run had
done them all.
"""

import contextlib
import json
import multiprocessing as mp
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import wait
from pathlib import Path

from deltawam_common.files import atomic_write
from tqdm import tqdm

from .base import EnvConfig
from .episode import EpisodeRunner, EpisodeSpec
from .perturb import Family, Perturbation
from .policies import LanePolicy
from .registry import resolve_tasks
from .results import append_record, format_table, latest_by_key, read_records, summarize
from .versions import versions


@dataclass
class EvalConfig:
    tasks: list[str] = field(default_factory=lambda: ["builtin"])
    trials: int = 50
    seeds: list[int] = field(default_factory=lambda: [7])
    workers: int = 1  # 0: run in this process (no time limit enforced)
    resolution: int = 256
    max_steps: int | None = None  # None: each suite's standard limit
    settle_steps: int = 10
    perturbation: Family | None = None  # a built-in family (LIBERO-Plus's seven dimensions, offline; perturb.py)
    severity: float = 0.5  # of `perturbation`, in [0, 1] (0: the clean scene)
    object_state: bool = False  # the built-in task's true object state appended to "state" (EnvConfig.object_state)
    timeout_s: float = 900.0  # per episode, including a fresh worker's start-up and environment creation
    videos_per_task: int = 1
    fps: int = 20
    retry_errors: bool = False
    shard: str = ""  # "K/N": the K-th of N deterministic shares of the episodes (1 <= K <= N); empty: all of them
    out_dir: str = "runs/eval"

    def check(self) -> None:
        """Refuse counts that would run and mean nothing (a zero limit used to fall back to the suite's)."""
        positive = {"trials": self.trials, "resolution": self.resolution, "fps": self.fps, "timeout_s": self.timeout_s}
        if self.max_steps is not None:
            positive["max_steps"] = self.max_steps
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        for name in ("workers", "settle_steps", "videos_per_task"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.resolution % 16:
            raise ValueError(f"resolution must be a multiple of 16 (the backbone's patch), got {self.resolution}")
        if not self.seeds or not self.tasks:
            raise ValueError(f"nothing to evaluate: tasks {self.tasks}, seeds {self.seeds}")
        parse_shard(self.shard)

    def env_config(self) -> EnvConfig:
        p = Perturbation(self.perturbation, self.severity) if self.perturbation else None
        return EnvConfig(self.resolution, self.max_steps, self.settle_steps, p, self.object_state)


def evaluate(policy, tasks="builtin", trials: int = 50, seeds=(7,), workers: int = 1, **overrides) -> dict:
    """Evaluate ``policy`` on a suite name, a ``suite:task`` string or a list of them; returns the summary."""
    cfg = EvalConfig(tasks=[tasks] if isinstance(tasks, str) else list(tasks), trials=trials, seeds=list(seeds))
    cfg.workers = workers
    for k, v in overrides.items():
        if not hasattr(cfg, k):
            raise TypeError(f"unknown evaluation option {k!r}; valid: {', '.join(asdict(cfg))}")
        setattr(cfg, k, v)
    return run_evaluation(policy, cfg)


def parse_shard(shard: str) -> tuple[int, int]:
    """ "K/N" -> (K, N); empty -> (1, 1)."""
    if not shard:
        return 1, 1
    try:
        k, n = (int(x) for x in shard.split("/"))
    except ValueError:
        k = n = 0
    if not 1 <= k <= n:
        raise ValueError(f"shard must be K/N with 1 <= K <= N (e.g. 2/4), got {shard!r}")
    return k, n


def plan(cfg: EvalConfig) -> list[EpisodeSpec]:
    """The episodes of this run, in a fixed order (task, seed, trial); a shard takes every N-th from its K-th."""
    k, n = parse_shard(cfg.shard)
    return full_plan(cfg)[k - 1 :: n]


def full_plan(cfg: EvalConfig) -> list[EpisodeSpec]:
    out, video_dir = [], Path(cfg.out_dir) / "videos"
    for ref in _resolve_available(cfg.tasks):
        for si, seed in enumerate(cfg.seeds):
            for trial in range(cfg.trials):
                video = None
                if si == 0 and trial < cfg.videos_per_task:
                    video = str(video_dir / f"{ref.suite}_{ref.task}_seed{seed}_trial{trial}.mp4")
                out.append(EpisodeSpec(ref.suite, ref.task, seed, trial, video))
    return out


def _resolve_available(specs):
    from .libero_plus import LiberoPlusUnavailable

    refs = []
    for s in specs:
        try:
            refs += resolve_tasks(s)
        except LiberoPlusUnavailable as e:
            print(f"[deltawam-envs] skipping {s}: {e}")
    return refs


def run_evaluation(policy, cfg: EvalConfig) -> dict:
    cfg.check()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "episodes.jsonl"
    _check_resumable(out / "config.json", cfg)
    resolved = json.dumps({"config": asdict(cfg), "versions": versions()}, indent=2)
    atomic_write(out / "config.json", lambda p: Path(p).write_text(resolved))  # a resume reads it first
    done = latest_by_key(read_records(log))
    finished = {k for k, r in done.items() if r["status"] == "ok" or not cfg.retry_errors}
    specs = plan(cfg)
    todo = [s for s in specs if s.key not in finished]
    bar = tqdm(total=len(todo), desc="episodes", unit="ep", dynamic_ncols=True)
    n_ok = 0

    def record(r: dict) -> None:
        nonlocal n_ok
        append_record(log, r)
        n_ok += r["success"]
        bar.update(1)
        bar.set_postfix(success=f"{n_ok}/{bar.n}")

    if cfg.workers <= 0:
        runner = EpisodeRunner(cfg.env_config(), cfg.fps)
        for spec in todo:
            record(runner.run(policy, spec))
        runner.close()
    elif serves_lanes(policy):
        _run_pool(None, cfg, todo, record, lanes=policy)
    else:
        _run_pool(policy, cfg, todo, record)
    bar.close()
    planned = {s.key for s in specs}  # the folder may also hold episodes of tasks this run did not ask for
    summary = summarize([r for r in read_records(log) if r["key"] in planned])
    summary["versions"] = versions()
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = format_table(summary)
    (out / "summary.md").write_text(table + "\n")
    print(table)
    return summary


# Settings that change what an episode's result means: a resumed run must not mix them.
_EPISODE_FIELDS = ("resolution", "max_steps", "settle_steps", "perturbation", "severity", "object_state", "shard")


def _check_resumable(path: Path, cfg: EvalConfig) -> None:
    if not path.is_file():
        return
    before = {**asdict(EvalConfig()), **json.loads(path.read_text())["config"]}  # fields added since: their defaults
    changed = [f for f in _EPISODE_FIELDS if before.get(f) != getattr(cfg, f)]
    if changed:
        diff = ", ".join(f"{f}: {before.get(f)} -> {getattr(cfg, f)}" for f in changed)
        raise ValueError(f"{path.parent} holds episodes run with other settings ({diff}); use another out_dir")


def serves_lanes(policy) -> bool:
    return callable(getattr(policy, "reset_lane", None)) and callable(getattr(policy, "act_lanes", None))


class _Remote:
    """A worker's view of a `LanePolicy` held by the main process: each call is a message on the worker's pipe."""

    def __init__(self, conn):
        self.conn = conn

    def reset(self, instruction: str) -> None:
        self.conn.send(("reset", instruction))

    def act(self, observation: dict):
        self.conn.send(("act", observation))
        answer = self.conn.recv()
        if isinstance(answer, BaseException):  # the batch it was in failed: this episode is an error
            raise answer
        return answer


def _worker(conn, policy, env_config: EnvConfig, fps: int) -> None:
    runner = EpisodeRunner(env_config, fps)
    policy = _Remote(conn) if policy is None else policy
    while True:
        spec = conn.recv()
        if spec is None:
            break
        conn.send(("done", runner.run(policy, spec)))
    runner.close()


class _Slot:
    def __init__(self, ctx, policy, cfg: EvalConfig):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, policy, cfg.env_config(), cfg.fps), daemon=True)
        self.proc.start()
        child.close()
        self.spec, self.started = None, 0.0
        self.asking: dict | None = None  # serving lanes: the observation this worker waits on an action for
        self.asked_at = 0.0

    def send(self, spec: EpisodeSpec) -> None:
        self.spec, self.started, self.asking = spec, time.monotonic(), None
        self.conn.send(spec)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.join(5)
        self.conn.close()


def _error(spec: EpisodeSpec, message: str, started: float) -> dict:
    return {
        "key": spec.key,
        **asdict(spec),
        "video_path": None,
        "status": "error",
        "success": False,
        "error": message,
        "wall_s": round(time.monotonic() - started, 3),
    }


PATIENCE_S = 0.05  # serving lanes: how long an observation waits for the other workers' before it is answered alone


def _answer(lanes: LanePolicy, slots: list[_Slot]) -> None:
    """One `act_lanes` call for the workers that wait on an action, once all busy workers do (a batch of all), or
    once the first of them has waited `PATIENCE_S` (a worker writing a video or making an env holds no one up)."""
    asking = [i for i, s in enumerate(slots) if s.asking is not None]
    if not asking:
        return
    everyone = all(s.asking is not None for s in slots if s.spec is not None)
    if not everyone and time.monotonic() - min(slots[i].asked_at for i in asking) < PATIENCE_S:
        return
    try:
        answers = lanes.act_lanes(asking, [slots[i].asking for i in asking])
    except Exception as e:
        answers = [RuntimeError(f"the batch of lanes {asking} failed: {type(e).__name__}: {e}")] * len(asking)
    for i, answer in zip(asking, answers, strict=True):
        slots[i].asking = None
        slots[i].conn.send(answer)


def _run_pool(policy, cfg: EvalConfig, todo: list[EpisodeSpec], record, lanes: LanePolicy | None = None) -> None:
    """Workers with a copy of `policy` each, or (given `lanes`) workers that ask `lanes` here for every action."""
    ctx = mp.get_context("spawn")
    queue = deque(todo)
    slots = [_Slot(ctx, policy, cfg) for _ in range(min(cfg.workers, len(todo)))]
    try:
        while queue or any(s.spec for s in slots):
            for s in slots:
                if s.spec is None and queue:
                    s.send(queue.popleft())
            busy = [s for s in slots if s.spec is not None]
            waiting = any(s.asking is not None for s in busy)
            ready = wait([s.conn for s in busy], timeout=PATIENCE_S / 5 if waiting else 0.5)
            for i, s in enumerate(slots):
                if s.spec is None:
                    continue
                failure = None
                try:
                    while s.spec is not None and s.conn in ready and s.conn.poll():
                        kind, payload = s.conn.recv()
                        if kind == "reset":
                            lanes.reset_lane(i, payload)
                        elif kind == "act":
                            s.asking, s.asked_at = payload, time.monotonic()
                        else:  # done
                            record(payload)
                            s.spec = None
                except (EOFError, OSError):
                    failure = "worker died"
                if s.spec is None:
                    continue
                if failure is None and not s.proc.is_alive():
                    failure = "worker died"
                if failure is None and time.monotonic() - s.started > cfg.timeout_s:
                    failure = f"timeout: episode ran past {cfg.timeout_s:.0f} s"
                if failure:
                    if failure == "worker died":
                        s.proc.join(5)  # reap it, so that its exit code is known
                    code = s.proc.exitcode
                    s.kill()
                    record(_error(s.spec, failure + (f" (exit code {code})" if code else ""), s.started))
                    slots[i] = _Slot(ctx, policy, cfg)
            if lanes is not None:
                _answer(lanes, slots)
    finally:
        for s in slots:
            if s.proc.is_alive():
                with contextlib.suppress(OSError):
                    s.conn.send(None)
                s.proc.join(10)
                if s.proc.is_alive():
                    s.kill()


# Settings the shards of one protocol must share to be merged.
_PROTOCOL_FIELDS = ("tasks", "trials", "seeds", "resolution", "max_steps", "settle_steps", "perturbation", "severity",
                    "object_state", "fps")  # fmt: skip


def merge(folders: list[str], out_dir: str) -> dict:
    """One evaluation folder from the folders of its shards (1/N .. N/N of the same protocol, each run to the end):
    their episodes, videos and the summary, which is then that of the unsharded run."""
    import shutil

    configs = []
    for folder in folders:
        path = Path(folder) / "config.json"
        if not path.is_file():
            raise FileNotFoundError(f"{folder} is not an evaluation folder (no config.json)")
        configs.append(json.loads(path.read_text())["config"])
    base = configs[0]
    for folder, c in zip(folders[1:], configs[1:], strict=True):
        differ = [f for f in _PROTOCOL_FIELDS if c.get(f) != base.get(f)]
        if differ:
            raise ValueError(f"{folder} ran another protocol than {folders[0]} ({', '.join(differ)} differ)")
    shards = sorted(parse_shard(c.get("shard", "")) for c in configs)
    n = shards[0][1]
    if shards != [(k, n) for k in range(1, n + 1)]:
        got = ", ".join(c.get("shard") or "(unsharded)" for c in configs)
        raise ValueError(f"merge needs every shard 1/N .. N/N of one run exactly once; got {got}")
    known = {f for f in asdict(EvalConfig())}
    cfg = EvalConfig(**{**{k: v for k, v in base.items() if k in known}, "shard": "", "out_dir": out_dir})
    expected = {s.key for s in full_plan(cfg)}
    records = {}
    for folder in folders:
        records |= latest_by_key(read_records(Path(folder) / "episodes.jsonl"))
    missing = sorted(expected - set(records))
    if missing:
        raise ValueError(f"{len(missing)} of {len(expected)} episodes are in no shard (e.g. {missing[0]}): "
                         "finish the shards first (rerun the same command to resume)")  # fmt: skip
    out = Path(out_dir)
    if (out / "episodes.jsonl").exists():
        raise FileExistsError(f"{out} already holds an evaluation: merge into a new folder")
    (out / "videos").mkdir(parents=True, exist_ok=True)
    for folder in folders:
        for video in sorted((Path(folder) / "videos").glob("*.mp4")):
            shutil.copyfile(video, out / "videos" / video.name)
    kept = [records[key] for key in sorted(expected)]
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
    (out / "config.json").write_text(json.dumps({"config": asdict(cfg), "merged_from": list(folders),
                                                 "versions": versions()}, indent=2))  # fmt: skip
    summary = summarize(kept) | {"versions": versions()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = format_table(summary)
    (out / "summary.md").write_text(table + "\n")
    print(table)
    return summary
