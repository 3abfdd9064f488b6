"""`deltawam demo`: the main job on the built-in task, as a chain of the project's own commands.

    [backbone (deltawam pretrain-backbone), with --pretrain-backbone; else the shipped one]  ->  its probe against
    random init (deltawam probe)  ->  record (deltawam data record)  ->  DeltaTok (deltatok train)
    ->  DeltaWorld (deltawam train world), beside them a DINO-to-RGB head (deltatok train-rgb)
    ->  policy, and the current-DINO-only policy (deltawam train policy)  ->  closed loop (deltawam eval; the expert
    through deltawam_envs.evaluate)  ->  prediction quality against copy-last, in features and as pictures
    (deltaworld eval)  ->  report

Each stage writes its own folder under `out` and is skipped once finished (`stages.run_stage`); an interrupted stage
resumes through its command's own resume (checkpoints, dataset journal, episode log). `--ablations` adds the paper's
analysis (section 4): the decoded-future-DINO policy and the main policy at the future steps of `sweep`.
"""

import contextlib
import dataclasses
import hashlib
import json
import multiprocessing
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import torch
from deltawam_common.files import read_json

from deltawam.configuration_deltawam import ACTING_FIELDS
from deltawam.demo.config import DemoConfig, demo_rgb_head
from deltawam.demo.stages import finish_times, finished, run_stage

CYCLE_SEED_STEP = 1000  # training seeds of cycle c > 1 start here, clear of the replicas' seed + r
VARIANTS = {"deltawam": "delta_tokens", "current-dino": "current_dino", "decoded-future-dino": "decoded_future_dino"}


class Paths:
    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.data = self.out / "data" / "train"
        self.heldout = self.out / "data" / "heldout"
        self.tokenizer = self.out / "tokenizer"
        self.world = self.out / "world"
        self.prediction = self.out / "prediction"
        self.report = self.out / "report"
        self.backbone = self.out / "backbone"
        self.rgb_head = self.out / "rgb-head"

    def probe(self, name: str) -> Path:
        return self.out / "probe" / name

    def policy(self, variant: str, replica: int = 0, cycle: int = 1) -> Path:
        """A policy's folder; its training cycle c > 1 (a warm restart) in `<folder>/cycle-c`."""
        name = "policy" if variant == "deltawam" else f"policy-{variant}"
        folder = self.out / (name if replica == 0 else f"{name}-seed{replica}")
        return folder if cycle == 1 else folder / f"cycle-{cycle}"

    def evaluation(self, name: str) -> Path:
        return self.out / "eval" / name


def checkpoint_of(folder: Path) -> Path | None:
    latest = folder / "checkpoints" / "latest"
    return latest if latest.exists() else None


def loop_fields(cfg: DemoConfig, steps: int, folder: Path, max_warmup: int = 50) -> dict:
    """The training-loop fields every demo stage sets alike: a short warm-up, logs and three checkpoints per run,
    fp32 in-process loading, and resume from the stage's own latest checkpoint."""
    return dict(warmup_steps=min(max_warmup, max(1, steps // 10)), bf16=False, num_workers=0,
                log_every=max(1, min(10, steps // 4)), save_every=max(1, steps // 3),
                resume=checkpoint_of(folder) is not None, device=cfg.device, seed=cfg.seed)  # fmt: skip


# -- stages ------------------------------------------------------------------------------------------------------
def cache_of(paths: Paths, name: str, upstream: list[Path]) -> str:
    """A cache folder of frozen work named after when the stages it is made from finished: a redone stage gets a
    fresh cache, not a refusal to read the old one."""
    key = hashlib.sha256(json.dumps(finish_times(upstream), sort_keys=True).encode()).hexdigest()[:10]
    return str(paths.out / "cache" / f"{name}-{key}")


def backbone_made(cfg: DemoConfig, paths: Paths) -> list[Path]:
    """The backbone stage, as an upstream of the stages that read its weights, when this run pretrains it."""
    return [paths.backbone] if cfg.pretrain_backbone else []


def backbone_stage(cfg: DemoConfig, paths: Paths) -> Path:
    """`deltawam pretrain-backbone` into the demo's folder; returns the DINOv3 folder it writes."""
    from deltawam.backbone import pretrain_backbone

    bc = cfg.backbone_stage
    resume = checkpoint_of(paths.backbone) is not None
    bc = dataclasses.replace(bc, pretrain=dataclasses.replace(bc.pretrain, out=str(paths.backbone), resume=resume))
    settings = dataclasses.asdict(bc)
    settings["pretrain"].pop("resume")
    run_stage("backbone", paths.backbone, settings, lambda: str(pretrain_backbone(bc)))
    return paths.backbone / "model"


def probe_stage(cfg: DemoConfig, paths: Paths, name: str, backbone) -> dict:
    from deltawam.probe import probe

    pc = dataclasses.replace(cfg.probe_stage, backbone=backbone, resolution=cfg.model.resolution,
                             out=str(paths.probe(name)), device=cfg.device)  # fmt: skip
    upstream = backbone_made(cfg, paths) if name == "backbone" else []  # random init reads the architecture only
    return run_stage(f"probe {name}", paths.probe(name), dataclasses.asdict(pc), lambda: probe(pc), upstream)


def record_stage(cfg: DemoConfig, paths: Paths, heldout: bool) -> dict:
    from deltawam.data.record import RecordConfig, record

    folder = paths.heldout if heldout else paths.data
    n, seed = (cfg.heldout_episodes, cfg.heldout_seed) if heldout else (cfg.episodes, cfg.seed)
    noise = 0.0 if heldout else cfg.noise  # the prediction metrics are measured on the expert's own motion
    rc = RecordConfig(episodes=n, out=str(folder), resolution=cfg.model.resolution, cameras=cfg.model.cameras,
                      object_state=cfg.object_state, noise=noise, turn=cfg.turn, seed=seed,
                      commit_every=max(1, min(25, n)))  # fmt: skip
    settings = {"episodes": n, "seed": seed, "resolution": rc.resolution, "cameras": list(rc.cameras),
                "object_state": rc.object_state, "noise": noise, "turn": rc.turn}  # fmt: skip
    return run_stage("record held-out" if heldout else "record", folder, settings, lambda: record(rc))


def tokenizer_stage(cfg: DemoConfig, paths: Paths) -> Path:
    from deltatok.configs import PairConfig, TrainConfig
    from deltatok.train import train as train_tokenizer

    m = cfg.model
    pairs = PairConfig(source=str(paths.data), resolution=m.resolution, gap_max_s=cfg.tokenizer_max_gap_s,
                       crop_scale=(0.8, 1.0), flip=False, seed=cfg.seed)  # fmt: skip
    tc = TrainConfig(
        data=pairs,
        backbone=m.backbone,
        model=m.tokenizer_config,
        out=str(paths.tokenizer),
        steps=cfg.tokenizer_steps,
        batch_size=cfg.tokenizer_batch,
        lr=cfg.tokenizer_lr,
        grad_clip=1.0,
        black_pair_prob=0.0,  # nothing decodes from black here, and black pairs teach the token appearance, not change
        **loop_fields(cfg, cfg.tokenizer_steps, paths.tokenizer),
    )
    settings = {"steps": tc.steps, "batch": tc.batch_size, "lr": tc.lr, "backbone": dataclasses.asdict(m.backbone),
                "tokenizer": m.tokenizer_config.to_dict(), "max_gap_s": tc.data.gap_max_s,
                "black_pairs": tc.black_pair_prob, "data": str(paths.data)}  # fmt: skip
    run_stage("tokenizer", paths.tokenizer, settings, lambda: str(train_tokenizer(tc)),
              [paths.data, *backbone_made(cfg, paths)])  # fmt: skip
    return paths.tokenizer / "model"


def tokenizer_eval_stage(cfg: DemoConfig, paths: Paths, tokenizer: Path) -> dict:
    """`deltatok eval` on pairs of the held-out episodes: DeltaTok against copy-previous and another pair's token."""
    from deltatok.configs import EvalConfig, PairConfig
    from deltatok.evaluate import evaluate

    m = cfg.model
    ec = EvalConfig(tokenizer=str(tokenizer), backbone=m.backbone, num_pairs=cfg.tokenizer_eval_pairs,
                    data=PairConfig(source=str(paths.heldout), resolution=m.resolution, crop_scale=(1.0, 1.0),
                                    flip=False, seed=12345),
                    out=str(paths.out / "tokenizer-eval"), device=cfg.device)  # fmt: skip
    settings = {"tokenizer": str(tokenizer), "pairs": ec.num_pairs}
    return run_stage("tokenizer eval", paths.out / "tokenizer-eval", settings, lambda: evaluate(ec),
                     [paths.tokenizer, paths.heldout])  # fmt: skip


def rgb_head_stage(cfg: DemoConfig, paths: Paths) -> Path | None:
    """`deltatok train-rgb` on the recorded frames through the policies' backbone, its PSNR on held-out episodes."""
    from deltatok.configs import PairConfig, TrainRGBConfig
    from deltatok.train_rgb import train_rgb

    if not cfg.rgb_head_steps:
        return None
    m = cfg.model
    tc = TrainRGBConfig(
        data=PairConfig(
            source=str(paths.data), resolution=m.resolution, crop_scale=(0.8, 1.0), flip=False, seed=cfg.seed
        ),  # fmt: skip
        backbone=m.backbone,
        model=demo_rgb_head(m),
        out=str(paths.rgb_head),
        steps=cfg.rgb_head_steps,
        batch_size=cfg.rgb_head_batch,
        lr=1e-3,
        eval_source=str(paths.heldout),
        eval_frames=cfg.rgb_head_eval_frames,
        **loop_fields(cfg, cfg.rgb_head_steps, paths.rgb_head),
    )
    settings = {"steps": tc.steps, "batch": tc.batch_size, "lr": tc.lr, "head": tc.model.to_dict(),
                "backbone": dataclasses.asdict(m.backbone), "data": str(paths.data)}  # fmt: skip

    def work() -> dict:
        train_rgb(tc)
        return read_json(paths.rgb_head / "results.json")

    run_stage("rgb head", paths.rgb_head, settings, work, [paths.data, paths.heldout, *backbone_made(cfg, paths)])
    return paths.rgb_head / "model"


def trained_fields(model) -> dict:
    """The model's settings in a training stage's: not how the policy acts (`ACTING_FIELDS`), which its evaluations
    set, so that a change of those reruns the evaluations and retrains nothing."""
    return {k: v for k, v in model.to_dict().items() if k not in ACTING_FIELDS}


def world_stage(cfg: DemoConfig, paths: Paths, model) -> Path:
    from deltawam.configs import WorldStageConfig
    from deltawam.train.world import train as train_world

    wc = WorldStageConfig(
        sources=[str(paths.data)],
        model=model,
        out=str(paths.world),
        steps=cfg.world_steps,
        batch_size=cfg.world_batch,
        grad_accum=1,
        lr=cfg.world_lr,
        weight_decay=0.01,
        num_candidates=cfg.world_candidates,
        candidate_chunk=cfg.world_candidates,
        fixed_stride=model.stride,  # the policy's clip spacing: context and future 0.1 s apart
        augment=False,
        cache=cache_of(paths, "world-tokens", [paths.data, paths.tokenizer]),
        **loop_fields(cfg, cfg.world_steps, paths.world),
    )
    settings = {"steps": wc.steps, "batch": wc.batch_size, "lr": wc.lr, "candidates": wc.num_candidates,
                "model": trained_fields(model), "data": str(paths.data)}  # fmt: skip
    run_stage("world", paths.world, settings, lambda: str(train_world(wc)), [paths.data, paths.tokenizer])
    return paths.world / "model"


def eval_name(variant: str, replica: int = 0) -> str:
    return variant if replica == 0 else f"{variant}-seed{replica}"


def policy_stage(cfg: DemoConfig, paths: Paths, model, world: Path, variant: str, replica: int = 0) -> Path:
    """One policy, in `policy_cycles` cycles: the first in the policy's folder, cycle c > 1 in `<folder>/cycle-c`
    from the weights of the cycle before. Replica r > 0 is the same recipe from training seed `seed + r` (`--seeds`).
    Returns the last cycle's model."""
    init = ""
    for cycle in range(1, cfg.policy_cycles + 1):
        init = policy_cycle(cfg, paths, model, world, variant, replica, cycle, init)
    return Path(init)


def policy_cycle(cfg: DemoConfig, paths: Paths, model, world: Path, variant: str, replica: int, cycle: int,
                 init: str) -> str:  # fmt: skip
    from deltawam.configs import PolicyStageConfig
    from deltawam.train.policy import train as train_policy

    folder = paths.policy(variant, replica, cycle)
    # a restart draws fresh batches and world noise: on the cycle before's seed it would replay them exactly
    cfg = dataclasses.replace(cfg, seed=cfg.seed + replica + CYCLE_SEED_STEP * (cycle - 1))
    model = dataclasses.replace(model, conditioning=VARIANTS[variant])
    pc = PolicyStageConfig(
        sources=[str(paths.data)],
        init=init,
        model=model,
        world=str(world),
        out=str(folder),
        steps=cfg.policy_steps,
        batch_size=cfg.policy_batch,
        grad_accum=1,
        lr=cfg.policy_lr,
        cooldown_steps=round(cfg.policy_cooldown * cfg.policy_steps),
        num_rollouts=cfg.policy_rollouts,
        p_oracle=cfg.policy_p_oracle,
        cache=cache_of(paths, "policy-frames", [paths.data, paths.tokenizer, *backbone_made(cfg, paths)]),
        **loop_fields(cfg, cfg.policy_steps, folder, max_warmup=200),
    )
    settings = {"steps": pc.steps, "batch": pc.batch_size, "lr": pc.lr, "cooldown": pc.cooldown_steps,
                "rollouts": pc.num_rollouts, "model": trained_fields(model), "world": str(world),
                "data": str(paths.data)}  # fmt: skip
    upstream = [paths.data, *backbone_made(cfg, paths)]
    if model.uses_future:  # the branch choice and the world's weights only reach a policy that sees the forecast
        settings["p_oracle"] = pc.p_oracle
        upstream.append(world.parent)
    name = eval_name(variant, replica)
    if init:  # a restart (the first cycle's settings are those of a one-cycle run: its folder stays valid)
        settings["init"], settings["seed"], name = init, pc.seed, f"{name}, {folder.name}"
        upstream.append(Path(init).parent)
    run_stage(f"policy ({name})", folder, settings, lambda: str(train_policy(pc)), upstream)
    return str(folder / "model")


def spare_worker(cfg: DemoConfig):
    """A pool of one spawned process of `threads` threads when `workers` >= 2, for a stage that runs beside this
    process's; else a context of None (the stage runs here)."""
    if cfg.workers < 2:
        return contextlib.nullcontext()
    return ProcessPoolExecutor(1, multiprocessing.get_context("spawn"), torch.set_num_threads, (max(1, cfg.threads),))


def train_policies(cfg: DemoConfig, paths: Paths, model, world: Path, jobs: list[tuple[str, int]]) -> dict:
    """Every (variant, replica) policy stage; with `workers`, the unfinished ones side by side in spawned processes
    of `threads` threads each (finished ones are checked and skipped here)."""
    todo = [job for job in jobs if finished(paths.policy(*job, cfg.policy_cycles)) is None]
    if cfg.workers >= 2 and len(todo) >= 2:
        processes, spawn = min(cfg.workers, len(todo)), multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(processes, spawn, torch.set_num_threads, (max(1, cfg.threads),)) as pool:
            for future in [pool.submit(policy_stage, cfg, paths, model, world, *job) for job in todo]:
                future.result()
    return {job: policy_stage(cfg, paths, model, world, *job) for job in jobs}


def eval_settings(cfg: DemoConfig, trials: int | None = None) -> dict:
    return {"trials": trials or cfg.trials, "seed": cfg.eval_seed, "max_steps": cfg.max_steps, "videos": cfg.videos,
            "resolution": cfg.model.resolution, "object_state": cfg.object_state}  # fmt: skip


def expert_eval_stage(cfg: DemoConfig, paths: Paths) -> dict:
    from deltawam_envs import PickPlaceExpert
    from deltawam_envs.evaluate import evaluate as envs_evaluate

    folder = paths.evaluation("expert")

    def work():
        envs_evaluate(PickPlaceExpert(turn=cfg.turn), "builtin", trials=cfg.trials, seeds=(cfg.eval_seed,),
                                workers=cfg.workers, resolution=cfg.model.resolution, max_steps=cfg.max_steps,
                                object_state=cfg.object_state, videos_per_task=cfg.videos,
                                out_dir=str(folder))  # fmt: skip
        return summary_success(folder)

    # the expert that recorded the demonstrations (`turn`): its success says the task, as recorded, is solvable
    return run_stage("eval expert", folder, eval_settings(cfg) | {"turn": cfg.turn}, work)


def policy_eval_stage(cfg: DemoConfig, paths: Paths, name: str, checkpoint: Path, future_steps: int | None,
                      trials: int | None = None, perturbation: str | None = None) -> dict:  # fmt: skip
    from deltawam.evaluate import EvalConfig, evaluate

    folder = paths.evaluation(name)
    acting = {k: getattr(cfg.model, k) for k in ACTING_FIELDS}  # the demo's, whatever the checkpoint was saved with
    ec = EvalConfig(checkpoint=str(checkpoint), env="builtin", future_steps=future_steps, trials=trials or cfg.trials,
                    seeds=(cfg.eval_seed,), workers=cfg.workers, max_steps=cfg.max_steps, device=cfg.device,
                    threads=cfg.threads, seed=cfg.seed, object_state=cfg.object_state, videos_per_task=cfg.videos,
                    perturbation=perturbation, severity=cfg.severity, out_dir=str(folder), **acting)  # fmt: skip

    def work():
        evaluate(ec)
        return summary_success(folder)

    settings = eval_settings(cfg, trials) | acting | {"checkpoint": str(checkpoint), "future_steps": future_steps}
    if perturbation:
        settings |= {"perturbation": perturbation, "severity": cfg.severity}
    return run_stage(f"eval {name}", folder, settings, work, [checkpoint.parent])


def prediction_stage(cfg: DemoConfig, paths: Paths, world: Path, rgb_head: Path | None) -> dict:
    """DeltaWorld's forecasts on the held-out episodes against copy-last, per horizon (deltaworld eval), in DINO
    features and, with the RGB head, as pictures."""
    from deltaworld.configs import ClipConfig, EvalConfig
    from deltaworld.evaluate import evaluate

    m = cfg.model
    ec = EvalConfig(
        data=ClipConfig(
            sources=[str(paths.heldout)],
            cameras=list(m.cameras),
            num_frames=m.context + m.max_future_steps,
            resolution=m.resolution,
            fixed_stride=m.stride,
            augment=False,
            flip=False,
            seed=1,
        ),  # fmt: skip
        world=str(world),
        context=m.context,
        horizon=m.max_future_steps,
        samples=8,
        num_clips=cfg.prediction_clips,
        batch_size=8,
        out=str(paths.prediction),
        rgb_head=str(rgb_head or ""),
        device=cfg.device,
    )
    settings = {"world": str(world), "clips": ec.num_clips, "samples": ec.samples, "rgb_head": ec.rgb_head}
    upstream = [world.parent, paths.heldout] + ([rgb_head.parent] if rgb_head else [])
    return run_stage("prediction", paths.prediction, settings, lambda: evaluate(ec), upstream)


def summary_success(folder: Path) -> dict:
    """Successes, episodes and how they ended, of an evaluation folder, from its episode log (a retried episode's
    last attempt counts; errors count as failures)."""
    from deltawam_envs.results import count_outcomes, latest_by_key, read_records

    rows = list(latest_by_key(read_records(folder / "episodes.jsonl")).values())
    if not rows:
        raise RuntimeError(f"{folder}/episodes.jsonl holds no episode")
    successes = sum(bool(r["success"]) for r in rows)
    steps = [r["steps"] for r in rows if r["status"] == "ok"]
    return {"successes": successes, "episodes": len(rows), "errors": sum(r["status"] != "ok" for r in rows),
            "success_rate": successes / len(rows), "mean_steps": sum(steps) / len(steps) if steps else None,
            "outcomes": count_outcomes(rows)}  # fmt: skip


# -- the whole job -----------------------------------------------------------------------------------------------
def machine() -> dict:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    cpu = platform.processor() or platform.machine()
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        names = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "load_average": load,
        "cuda_available": torch.cuda.is_available(),
    }


def demo(cfg: DemoConfig) -> Path:
    """Runs (or resumes) every stage and writes the report; returns the report folder."""
    threads = torch.get_num_threads()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    try:
        return run_demo(cfg)
    finally:
        torch.set_num_threads(threads)


def run_demo(cfg: DemoConfig) -> Path:
    from deltatok.backbone import require_folder

    from deltawam.demo.report import write_report

    if not cfg.model.backbone.random_init:
        require_folder(cfg.model.backbone.model)  # before any stage, not when the first one loads it
    paths = Paths(cfg.out)
    paths.out.mkdir(parents=True, exist_ok=True)
    (paths.out / "demo_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2, default=str) + "\n")
    start, started_unix = time.perf_counter(), time.time()
    at_start = machine()
    cpu0 = os.times()

    if cfg.pretrain_backbone:
        from deltatok import BackboneConfig

        backbone = BackboneConfig.of_folder(backbone_stage(cfg, paths))
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, backbone=backbone))
    probes = {}
    if cfg.probe:
        from deltawam.probe import random_twin

        probes = {"random init": probe_stage(cfg, paths, "random-init", random_twin(cfg.model.backbone))["result"]}
        if not cfg.model.backbone.random_init:
            probes["policies' backbone"] = probe_stage(cfg, paths, "backbone", cfg.model.backbone)["result"]

    record_stage(cfg, paths, heldout=False)
    record_stage(cfg, paths, heldout=True)
    # The RGB head needs only the frames and the backbone: with a second worker it trains beside DeltaTok and
    # DeltaWorld, which each keep one core busy (run v5: 496 s of a 102-min run, on an otherwise idle core). A head
    # already trained (or none) is left to the call below: a spawned process costs seconds of imports.
    beside = cfg.rgb_head_steps > 0 and finished(paths.rgb_head) is None
    with spare_worker(cfg) if beside else contextlib.nullcontext() as pool:
        rgb_head = pool.submit(rgb_head_stage, cfg, paths) if pool else None
        tokenizer = tokenizer_stage(cfg, paths)
        tokenizer_eval = tokenizer_eval_stage(cfg, paths, tokenizer)["result"]
        model = dataclasses.replace(cfg.model, tokenizer=str(tokenizer))
        world = world_stage(cfg, paths, model)
    rgb_head = rgb_head.result() if rgb_head else rgb_head_stage(cfg, paths)
    variants = ["deltawam", "current-dino"] + (["decoded-future-dino"] if cfg.ablations and cfg.decoded_future else [])
    jobs = [(v, r) for r in range(cfg.seeds) for v in variants]
    checkpoints = train_policies(cfg, paths, model, world, jobs)
    policies = {v: checkpoints[v, 0] for v in variants}

    results = {"expert": expert_eval_stage(cfg, paths)}
    for v, r in jobs:
        results[eval_name(v, r)] = policy_eval_stage(cfg, paths, eval_name(v, r), checkpoints[v, r], None)
    robustness = {}
    for family in cfg.robustness:  # DeltaWAM and current DINO only, on the same perturbed episodes
        for v in ("deltawam", "current-dino"):
            name = f"{v}-{family}"
            robustness[name] = policy_eval_stage(cfg, paths, name, policies[v], None, cfg.robustness_trials, family)
    sweep = {}
    if cfg.ablations:
        trained = model.future_steps  # the DiT's memory holds the first future_steps of the rollout
        for steps in cfg.sweep:
            name = "deltawam" if steps == trained else f"deltawam-f{steps}"
            sweep[steps] = (
                results[name]
                if name in results
                else policy_eval_stage(cfg, paths, name, policies["deltawam"], steps, cfg.sweep_trials)
            )
        results["sweep_trained_steps"] = trained
    prediction = prediction_stage(cfg, paths, world, rgb_head)

    cpu = [a - b for a, b in zip(os.times()[:4], cpu0[:4], strict=True)]
    run = {"wall_s": time.perf_counter() - start, "cpu_s": sum(cpu), "started_unix": started_unix,
           "machine_start": at_start, "machine_end": machine()}  # fmt: skip
    report = write_report(cfg, paths, results, sweep, prediction, run, probes, tokenizer_eval,
                          {k: v["result"] for k, v in robustness.items()})  # fmt: skip
    print(f"[demo] report: {report / 'index.md'}")
    return report
