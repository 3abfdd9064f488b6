"""`deltawam eval`: a DeltaWAM checkpoint, closed loop in simulation, through `deltawam_envs`' evaluation runner.

    deltawam eval --env libero --suite libero_spatial --checkpoint CKPT --trials 50 --seeds 0 1 2 --workers 2
    deltawam eval --env libero --suite all --pro task --checkpoint CKPT          # LIBERO-Pro task perturbation
    deltawam eval --env libero --plus camera --checkpoint CKPT                   # LIBERO-Plus, 1 trial per task
    deltawam eval --env builtin --checkpoint CKPT --conditioning current_dino --future-steps 2   # test-time ablation
    deltawam eval --env builtin --checkpoint CKPT --execute 2                    # a query every 2 steps

The protocol, the worker pool, per-episode time limits, the episode log, the summary table / JSON and the videos are
`deltawam_envs.run_evaluation`'s (see envs/README.md); this module only chooses the tasks, turns the checkpoint into a
policy and keeps a run folder from mixing checkpoints or ablation settings. Running the same command again resumes:
finished episodes are skipped.

The policy is `deltawam.online.OnlinePolicy` over `DeltaWAM.from_pretrained(checkpoint, conditioning=...,
future_steps=...)`. Workers are spawned processes, so what travels to them is `CheckpointPolicy`, which holds the
checkpoint's name and loads the model in the worker at its first episode (no weights or CUDA tensors are pickled).
Sampling noise is seeded per episode from the episode's own first observation and `seed`, so a result does not depend
on which worker ran it, or on a resume.
"""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tyro
from deltawam_common.files import WEIGHTS_NAME, atomic_write, resolve_file
from deltawam_envs.perturb import Family

from deltawam.choices import Conditioning, Precision
from deltawam.configuration_deltawam import RUNTIME_FIELDS, WAMConfig

HEADLINE_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")  # LIBERO average = their mean
SIM_FPS = 20.0  # LIBERO and the built-in task step at 20 Hz

ProPerturbation = Literal["task", "object", "position", "paraphrase", "environment"]
PlusCategory = Literal["camera", "robot", "language", "light", "background", "noise", "layout"]


@dataclass
class EvalConfig:
    checkpoint: str = ""  # a `save_pretrained` folder (train policy writes <out>/model) or a hub id
    env: Literal["libero", "builtin"] = "libero"
    suite: tuple[str, ...] = ("libero_spatial",)  # LIBERO suites (libero_spatial/object/goal/10/90); "all": the four
    task: tuple[str, ...] = ()  # task ids or names within each suite; empty: every task
    pro: ProPerturbation | None = None  # LIBERO-Pro perturbation of the suites (the paper reports "task")
    plus: PlusCategory | None = None  # LIBERO-Plus category (all suites of that category; needs LIBERO-Plus)
    camera_map: dict[str, str] = field(default_factory=dict)  # checkpoint camera -> view, beyond public LIBERO's names
    perturbation: Family | None = None  # a built-in family of deltawam_envs (LIBERO-Plus's seven dimensions, offline)
    severity: float = 0.5  # of `perturbation`, in [0, 1]
    object_state: bool = False  # builtin: the true object state appended to the state (`data record --object-state`)
    conditioning: Conditioning | None = None  # ablation: what the Action DiT sees; None: the checkpoint's
    future_steps: int | None = None  # ablation: predicted future steps per view, 0..6; None: the checkpoint's
    execute: int | None = None  # actions executed per query (the query period), 1..horizon; None: the checkpoint's
    futures: int | None = None  # chunks sampled per query their mean acts; None: the checkpoint's
    flow_steps: int | None = None  # Euler steps per chunk; None: the checkpoint's
    ensemble: bool | None = None  # temporal ensembling of the chunks; None: the checkpoint's
    ensemble_decay: float | None = None  # its weight exp(-decay * age); None: the checkpoint's
    trials: int | None = None  # per task and seed; None: the protocol's (50; LIBERO-Plus 1)
    seeds: tuple[int, ...] = (7,)
    workers: int = 1  # spawned simulator processes, served by the one model here; 0: all in this process
    threads: int = 0  # torch threads of the model; 0: torch's default (one per core)
    max_steps: int | None = None  # None: each suite's standard limit
    device: str = "auto"  # where the model runs: auto (cuda if available), cpu, cuda, cuda:1
    precision: Precision = "fp32"  # bf16: autocast; bf16-weights: bf16-resident weights too (CUDA)
    compile: bool = False  # torch.compile every transformer block (each worker's first query pays for it)
    graph: bool = False  # the whole query compiled as one graph instead; on CUDA replayed as a CUDA graph
    seed: int = 0  # mixed into every episode's sampling seed
    videos_per_task: int = 1
    timeout_s: float = 900.0  # per episode, including a fresh worker's start-up and model load
    retry_errors: bool = False
    shard: str = (
        ""  # "K/N": the K-th of N deterministic shares of the episodes, for N machines; `eval merge` joins them
    )
    out_dir: str = ""  # empty: runs/eval/<env>-<tasks>-<conditioning>-f<future_steps>[-shard-K-of-N]

    def __post_init__(self) -> None:
        # A zero limit used to fall back to the suite's; zero trials or negative workers ran and meant nothing.
        for name in ("trials", "max_steps", "execute", "futures", "flow_steps"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1 (or left out), got {value}")
        for name in ("workers", "threads", "videos_per_task"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if not (self.timeout_s > 0 and 0 <= self.severity <= 1):
            raise ValueError(f"--timeout-s must be > 0 and --severity in [0, 1], got {self.timeout_s}, {self.severity}")
        if self.compile and self.graph:
            raise ValueError("--compile (every block) and --graph (the whole query) are two ways to compile: pick one")
        if self.shard:
            from deltawam_envs.evaluate import parse_shard

            parse_shard(self.shard)

    @classmethod
    def paper(cls) -> EvalConfig:
        """The standard protocol: 50 trials per task, seed 7, the checkpoint's resolution (512 for the paper's)."""
        return cls()

    @classmethod
    def tiny(cls) -> EvalConfig:
        """A smoke run: the built-in task, 2 trials, 30 steps, in this process."""
        return cls(env="builtin", trials=2, max_steps=30, workers=0, device="cpu")


def task_names(cfg: EvalConfig) -> list[str]:
    """The `deltawam_envs` task names the config asks for."""
    from deltawam_envs.libero_suites import PRO_BASES, PRO_PERTURBATIONS

    if cfg.env == "builtin":
        if cfg.pro or cfg.plus:
            raise ValueError("--pro and --plus perturb LIBERO suites; use --perturbation with --env builtin")
        return [f"builtin:{t}" for t in cfg.task] or ["builtin"]
    if cfg.plus is not None:
        if cfg.pro is not None:
            raise ValueError("LIBERO-Pro and LIBERO-Plus cannot be combined")
        return [f"libero_plus:{cfg.plus}"]
    suites = list(HEADLINE_SUITES) if "all" in cfg.suite else list(cfg.suite)
    if not suites:
        raise ValueError("no suite given: --suite libero_spatial (or libero_object, libero_goal, libero_10, all)")
    if cfg.pro is not None:
        bad = [s for s in suites if s not in PRO_BASES]
        if bad:
            raise ValueError(f"LIBERO-Pro perturbs {', '.join(PRO_BASES)} only, not {', '.join(bad)}")
        suites = [f"{s}_{PRO_PERTURBATIONS[cfg.pro]}" for s in suites]
    return [f"{s}:{t}" for s in suites for t in cfg.task] or suites


def view_map(cameras: tuple[str, ...], given: dict[str, str]) -> dict[str, str]:
    """Checkpoint camera -> simulator view: the simulator's own names, then `given`, then public LIBERO's names."""
    from deltawam_envs.convention import PUBLIC_VIEW_NAMES, VIEWS

    out, unknown = {}, []
    for cam in cameras:
        view = cam if cam in VIEWS else given.get(cam, PUBLIC_VIEW_NAMES.get(cam))
        if view not in VIEWS:
            unknown.append(cam)
        out[cam] = view
    if unknown:
        raise ValueError(f"the checkpoint's cameras {unknown} are none of the simulator's views {VIEWS}: map them, "
                         f"e.g. --camera-map {unknown[0]} agentview")  # fmt: skip
    return out


def check_widths(model_config: dict, object_state: bool) -> int:
    """The checkpoint's state width, refused unless the simulator's state holds it: the full state, or LIBERO's own
    first eight values (public LIBERO data); the action width must be the simulator's."""
    from deltawam_envs.convention import ACTION_DIM, LIBERO_STATE_DIM
    from deltawam_envs.pickplace import PickPlaceEnv

    full = PickPlaceEnv.state_width(object_state)  # any task's without the object state (refused for LIBERO)
    state_dim = int(model_config.get("state_dim", full))
    if state_dim not in (full, LIBERO_STATE_DIM):
        hint = " (it was trained with the object state: add --object-state)"
        hint = hint if state_dim == PickPlaceEnv.state_width(True) and not object_state else ""
        raise ValueError(f"the checkpoint's state_dim is {state_dim}, the simulator's is {full} (or LIBERO's "
                         f"{LIBERO_STATE_DIM}){hint}")  # fmt: skip
    if model_config.get("action_dim", ACTION_DIM) != ACTION_DIM:
        raise ValueError(f"the checkpoint's action_dim is {model_config['action_dim']}, the simulator's {ACTION_DIM}")
    return state_dim


def checkpoint_identity(checkpoint: str) -> dict:
    """What identifies the weights a run used: the resolved config and the SHA-256 of model.safetensors."""
    from .checkpoint import wam_config_name

    config_path = resolve_file(checkpoint, wam_config_name(checkpoint))
    digest = hashlib.sha256()
    with resolve_file(checkpoint, WEIGHTS_NAME).open("rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return {"checkpoint": checkpoint, "config": json.loads(config_path.read_text()), "sha256": digest.hexdigest()}


def load_online_policy(checkpoint: str, device: str = "auto", seed: int = 0, decode_future: bool = False,
                       precision: str = "fp32", compile: bool = False, graph: bool = False,
                       **runtime):  # fmt: skip
    """`OnlinePolicy(DeltaWAM.from_pretrained(checkpoint, **runtime))` on `device`, in `precision`, its blocks compiled
    with `compile`, its whole query with `graph`; `runtime`: the test-time settings given (`RUNTIME_FIELDS`), None:
    the checkpoint's."""
    import torch

    from .modeling_deltawam import DeltaWAM
    from .online import OnlinePolicy

    overrides = {k: v for k, v in runtime.items() if v is not None}
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    model = DeltaWAM.from_pretrained(checkpoint, device=device, **overrides)
    return OnlinePolicy(model, seed=seed, decode_future=decode_future, precision=precision, compile=compile,
                        graph=graph)  # fmt: skip


@dataclass
class _Lane:
    policy: Any  # an OnlinePolicy over the one model
    instruction: str = ""
    seeded: bool = True  # False from a reset until the episode's first observation fixes its noise


class CheckpointPolicy:
    """The envs' policy protocols over a checkpoint, loaded lazily in the process that runs the episodes; pickles as
    its settings only. `reset` / `act` run one episode; `reset_lane` / `act_lanes` run one per lane, each lane its
    own `OnlinePolicy` over the one model, the lanes that ask answered in one batched call (`select_actions`), so
    `deltawam eval --workers N` holds one model whatever N. `act` is lane 0."""

    def __init__(self, checkpoint: str, device: str = "auto", seed: int = 0, threads: int = 0, precision: str = "fp32",
                 compile: bool = False, graph: bool = False, views: dict[str, str] | None = None,
                 state_dim: int | None = None, **runtime):  # fmt: skip
        self.checkpoint, self.runtime = checkpoint, runtime
        self.views, self.state_dim = views, state_dim  # checkpoint camera -> simulator view; state[:state_dim]
        self.device, self.seed, self.threads = device, seed, threads
        self.precision, self.compile, self.graph = precision, compile, graph
        self._lanes: dict[int, _Lane] = {}

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_lanes": {}}

    @property
    def policy(self):
        """Lane 0's `OnlinePolicy` (the first load sets the threads and compiles the model's blocks)."""
        if 0 not in self._lanes:
            if self.threads:  # set where the episodes run: spawned workers start with torch's default
                import torch

                torch.set_num_threads(self.threads)
            policy = load_online_policy(self.checkpoint, self.device, precision=self.precision,
                                        compile=self.compile, graph=self.graph, **self.runtime)  # fmt: skip
            self._lanes[0] = _Lane(policy)
        return self._lanes[0].policy

    def reset_lane(self, lane: int, instruction: str) -> None:
        if lane not in self._lanes:
            from .online import OnlinePolicy

            self._lanes[lane] = _Lane(OnlinePolicy(self.policy.model, precision=self.precision, graph=self.graph))
        state = self._lanes[lane]
        state.policy.reset(instruction)
        state.instruction, state.seeded = instruction, False

    def act_lanes(self, lanes: list[int], observations: list[dict]) -> list[np.ndarray]:
        from .online import select_actions

        chosen = [self._lanes[lane] for lane in lanes]
        for lane, observation in zip(chosen, observations, strict=True):
            if not lane.seeded:  # the episode's first observation fixes its noise, whichever worker or lane runs it
                state = np.asarray(observation["state"], dtype=np.float32).tobytes()
                lane.policy.reset(lane.instruction, seed=zlib.crc32(state + lane.instruction.encode(), self.seed))
                lane.seeded = True
        return select_actions([lane.policy for lane in chosen], [self.adapt(o) for o in observations])

    def reset(self, instruction: str) -> None:
        self.reset_lane(0, instruction)

    def act(self, observation: dict) -> np.ndarray:
        return self.act_lanes([0], [observation])[0]

    def adapt(self, observation: dict) -> dict:
        """The simulator's observation under the checkpoint's camera names and state width."""
        if self.views is None and self.state_dim is None:
            return observation
        out = dict(observation)
        for cam, view in (self.views or {}).items():
            out[cam] = observation[view]
        if self.state_dim is not None:
            out["state"] = np.asarray(observation["state"])[: self.state_dim]
        return out


def _default_out_dir(cfg: EvalConfig, tasks: list[str], model_config: dict) -> str:
    conditioning = cfg.conditioning or model_config.get("conditioning", "default")
    future = cfg.future_steps if cfg.future_steps is not None else model_config.get("future_steps", "d")
    name = "+".join(t.replace(":", "_") for t in tasks)[:80]
    extra = f"-{cfg.perturbation}{cfg.severity:g}" if cfg.perturbation else ""
    futures = cfg.futures or model_config.get("futures", 1)
    sampled = f"-k{futures}" if futures != 1 else ""  # one future per query keeps the names of earlier runs
    shard = "-shard-{}-of-{}".format(*cfg.shard.split("/")) if cfg.shard else ""
    return str(Path("runs/eval") / f"{cfg.env}-{name}{extra}-{conditioning}-f{future}{sampled}{shard}")


def acting_with(given: dict, model_config: dict) -> dict:
    """The runtime settings (`RUNTIME_FIELDS`) a run acts with: those `given` (not None), else the checkpoint's
    (else WAMConfig's default, for checkpoints saved before the field existed)."""
    defaults = {f.name: f.default for f in fields(WAMConfig) if f.name in RUNTIME_FIELDS}
    return {k: given[k] if given.get(k) is not None else model_config.get(k, defaults[k]) for k in RUNTIME_FIELDS}


def _check_same_policy(path: Path, run: dict) -> None:
    """A run folder holds episodes of one policy: resuming with other weights or ablation settings would mix them."""
    if not path.is_file():
        return
    before = json.loads(path.read_text())
    before.setdefault("precision", "fp32")  # folders from before --precision ran in fp32
    # and before a runtime field was recorded, the checkpoint's (or its default)
    before |= acting_with(before, before.get("model_config", {}))
    changed = [k for k in ("sha256", *RUNTIME_FIELDS, "seed", "precision") if before.get(k) != run.get(k)]
    if changed:
        diff = ", ".join(f"{k}: {before.get(k)} -> {run.get(k)}" for k in changed)
        raise ValueError(f"{path.parent} holds episodes of another policy ({diff}); use another --out-dir")


@dataclass
class MergeConfig:
    """`deltawam eval merge --out DIR SHARD_DIR...`: one evaluation folder from its shards' (`--shard 1/N` .. `N/N`)."""

    folders: Annotated[tuple[str, ...], tyro.conf.Positional]
    out: str = "runs/eval/merged"


def merge(cfg: MergeConfig) -> dict:
    from deltawam_envs import merge as merge_shards

    identities = {json.loads((Path(f) / "deltawam_eval.json").read_text())["sha256"]
                  for f in cfg.folders if (Path(f) / "deltawam_eval.json").is_file()}  # fmt: skip
    if len(identities) > 1:
        raise ValueError(f"the shards in {', '.join(cfg.folders)} evaluated different checkpoints")
    summary = merge_shards(list(cfg.folders), cfg.out)
    first = Path(cfg.folders[0]) / "deltawam_eval.json"
    if first.is_file():
        run = json.loads(first.read_text())
        run["config"] = {**run["config"], "shard": "", "out_dir": cfg.out}
        (Path(cfg.out) / "deltawam_eval.json").write_text(
            json.dumps(run | {"merged_from": list(cfg.folders)}, indent=2)
        )
    return summary


def evaluate(cfg: EvalConfig) -> dict:
    """Run (or resume) the evaluation; returns `deltawam_envs`' summary (tasks, suites, versions)."""
    from deltawam_envs import EvalConfig as EnvsEvalConfig
    from deltawam_envs import run_evaluation

    from . import __version__

    if not cfg.checkpoint:
        raise ValueError("--checkpoint is required: a save_pretrained folder (train policy writes <out>/model)")
    if cfg.future_steps is not None and not 0 <= cfg.future_steps <= 6:
        raise ValueError(f"--future-steps must be in 0..6, got {cfg.future_steps}")
    identity = checkpoint_identity(cfg.checkpoint)
    model_config = identity["config"]
    views = view_map(tuple(model_config.get("cameras", ())), cfg.camera_map)
    if cfg.object_state and cfg.env != "builtin":
        raise ValueError("--object-state is the built-in task's (LIBERO gives no object state here)")
    state_dim = check_widths(model_config, cfg.object_state)
    fps = float(model_config.get("fps", SIM_FPS))
    if not math.isclose(fps, SIM_FPS):  # public LIBERO data: 20 Hz control steps, labelled 10 fps
        print(f"the checkpoint's frames were labelled {fps:g} fps; the simulator steps at {SIM_FPS:g} Hz, one frame "
              "per step, as lerobot-eval runs it")  # fmt: skip
    trained = model_config.get("conditioning")
    if cfg.conditioning == "decoded_future_dino" and trained != "decoded_future_dino":
        raise ValueError(f"--conditioning decoded_future_dino needs a policy trained with it (this one: {trained})")
    if cfg.execute is not None and cfg.execute > model_config.get("horizon", 16):
        raise ValueError(f"--execute {cfg.execute} > the checkpoint's horizon {model_config['horizon']}")
    if cfg.future_steps is not None and cfg.future_steps > model_config.get("max_future_steps", 6):
        raise ValueError(f"--future-steps {cfg.future_steps} > the trained {model_config['max_future_steps']}")
    tasks = task_names(cfg)
    resolution = int(model_config["resolution"])  # frames at the resolution the policy was trained at
    trials = cfg.trials if cfg.trials is not None else (1 if cfg.plus else 50)
    out_dir = Path(cfg.out_dir or _default_out_dir(cfg, tasks, model_config))
    out_dir.mkdir(parents=True, exist_ok=True)
    runtime = {k: getattr(cfg, k) for k in RUNTIME_FIELDS}
    run = {
        "sha256": identity["sha256"],
        **acting_with(runtime, model_config),
        "seed": cfg.seed,
        "precision": cfg.precision,
        "checkpoint": cfg.checkpoint,
        "tasks": tasks,
        "config": asdict(cfg),
        "model_config": model_config,
        "deltawam": __version__,
    }
    _check_same_policy(out_dir / "deltawam_eval.json", run)
    atomic_write(out_dir / "deltawam_eval.json", lambda p: Path(p).write_text(json.dumps(run, indent=2)))
    envs_cfg = EnvsEvalConfig(
        tasks=tasks,
        trials=trials,
        seeds=list(cfg.seeds),
        workers=cfg.workers,
        resolution=resolution,
        max_steps=cfg.max_steps,
        perturbation=cfg.perturbation,
        severity=cfg.severity,
        object_state=cfg.object_state,
        timeout_s=cfg.timeout_s,
        videos_per_task=cfg.videos_per_task,
        retry_errors=cfg.retry_errors,
        shard=cfg.shard,
        out_dir=str(out_dir),
    )
    policy = CheckpointPolicy(cfg.checkpoint, cfg.device, cfg.seed, cfg.threads, cfg.precision, cfg.compile,
                              cfg.graph, views=views, state_dim=state_dim, **runtime)  # fmt: skip
    if cfg.workers <= 0:
        policy.policy  # noqa: B018 (load here: a broken checkpoint fails now, not as one error per episode)
    summary = run_evaluation(policy, envs_cfg)
    print(f"results: {out_dir}/summary.md, summary.json, episodes.jsonl, videos/")
    return summary
