"""``python -m deltawam_envs.bench``: what the environments cost on this machine.

Reset and step time of the built-in task and of one LIBERO task at each resolution, split into physics and rendering
(two views), and evaluation throughput of the built-in expert with 1 and 2 workers. Prints a table and writes
``bench.json`` (figures + config + versions) to ``--out-dir``.
"""

import argparse
import json
import platform
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from .base import NOOP, EnvConfig
from .pickplace import PickPlaceEnv
from .versions import versions


@dataclass
class BenchConfig:
    resolutions: list[int] = field(default_factory=lambda: [128, 256, 512])
    steps: int = 200  # timed steps per built-in measurement
    libero_steps: int = 10
    libero_task: str = "libero_spatial:0"
    skip_libero: bool = False
    eval_episodes: int = 16
    out_dir: str = "runs/bench"


def _timed(fn, n: int) -> float:
    """Median milliseconds of ``fn`` over ``n`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def bench_env(make, res: int, steps: int, reset_kwargs: dict) -> dict:
    t = time.perf_counter()
    env = make(EnvConfig(resolution=res))
    create = time.perf_counter() - t
    t = time.perf_counter()
    env.reset(**reset_kwargs)
    reset = time.perf_counter() - t
    action = NOOP.copy()
    step_ms = _timed(lambda: env.step(action), steps)
    render_ms = _timed(env.rerender, steps)
    if isinstance(env, PickPlaceEnv):
        physics_ms = _timed(lambda: env._physics_step(action), steps)
    else:  # robosuite renders inside its step: physics (with controller) is the rest of the step
        physics_ms = max(step_ms - render_ms, 0.0)
    env.close()
    return {"create_s": create, "reset_s": reset, "step_ms": step_ms, "render_2views_ms": render_ms,
            "physics_ms": physics_ms}  # fmt: skip


def bench_eval(workers: int, episodes: int) -> float:
    from .evaluate import evaluate
    from .policies import PickPlaceExpert

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        evaluate(PickPlaceExpert(), "builtin", trials=episodes, seeds=(0,), workers=workers, resolution=128,
                 videos_per_task=0, out_dir=d)  # fmt: skip
        return 60 * episodes / (time.perf_counter() - t)


def run(cfg: BenchConfig) -> dict:
    from .registry import make_env, resolve_tasks

    rows = {}
    for res in tqdm(cfg.resolutions, desc="built-in"):
        rows[f"builtin@{res}"] = bench_env(PickPlaceEnv, res, cfg.steps, {"seed": 0})
    if not cfg.skip_libero:
        ref = resolve_tasks(cfg.libero_task)[0]
        for res in tqdm(cfg.resolutions, desc="libero"):
            rows[f"{ref.key}@{res}"] = bench_env(
                lambda c, r=ref: make_env(r, c), res, cfg.libero_steps, {"seed": 7, "options": {"init_state": 0}}
            )
    throughput = {f"{w} worker{'s' if w > 1 else ''}": bench_eval(w, cfg.eval_episodes) for w in (1, 2)}
    return {"envs": rows, "eval_episodes_per_min": throughput}


def format_tables(result: dict) -> str:
    lines = [
        "| env @ px | create s | reset s | step ms | physics ms | render 2 views ms |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in result["envs"].items():
        lines.append(
            f"| {name} | {r['create_s']:.2f} | {r['reset_s']:.2f} | {r['step_ms']:.2f} | {r['physics_ms']:.2f} "
            f"| {r['render_2views_ms']:.2f} |"
        )
    lines += ["", "| built-in expert evaluation @128 px | episodes / min |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in result["eval_episodes_per_min"].items()]
    return "\n".join(lines)


def main(argv=None) -> None:
    from .cli import add_dataclass_options, config_from_args

    parser = argparse.ArgumentParser(prog="python -m deltawam_envs.bench", description=__doc__.split("\n")[0])
    add_dataclass_options(parser, BenchConfig)
    cfg = config_from_args(parser.parse_args(argv), BenchConfig, BenchConfig())
    result = run(cfg)
    result |= {
        "config": asdict(cfg),
        "versions": versions(),
        "machine": f"{platform.processor() or platform.machine()}",
    }
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(result, indent=2, default=float))
    print(format_tables(result))


if __name__ == "__main__":
    main()
