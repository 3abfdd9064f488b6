"""``deltawam-envs bench``: what the environments cost on this machine.

Reset and step time of the built-in task and of one LIBERO task at each resolution, split into physics and rendering
(two views), and evaluation throughput of the built-in expert with 1 and 2 workers. Prints a table and writes
``bench.json`` (figures + config + versions) to ``--out-dir``.
"""

import json
import os
import platform
import statistics
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from .base import NOOP, EnvConfig
from .configs import BenchConfig
from .pickplace import PickPlaceEnv
from .versions import versions


def _timed(fn, n: int) -> tuple[float, float]:
    """(median, minimum) milliseconds of ``fn`` over ``n`` calls after one warm-up call; on a shared machine the
    minimum is what a call costs with the CPU to itself."""
    fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times), 1000 * min(times)


def bench_env(make, res: int, steps: int, reset_kwargs: dict) -> dict:
    t = time.perf_counter()
    env = make(EnvConfig(resolution=res))
    create = time.perf_counter() - t
    t = time.perf_counter()
    env.reset(**reset_kwargs)
    reset = time.perf_counter() - t
    action = NOOP.copy()
    step_ms, step_min_ms = _timed(lambda: env.step(action), steps)
    render_ms = _timed(env.rerender, steps)[0]
    physics_ms = _timed(lambda: env._physics_step(action), steps)[0] if isinstance(env, PickPlaceEnv) else None
    env.close()
    return {"create_s": create, "reset_s": reset, "step_ms": step_ms, "step_min_ms": step_min_ms,
            "render_2views_ms": render_ms, "physics_ms": physics_ms}  # fmt: skip


def libero_physics_ms(ref, steps: int) -> float:
    """A LIBERO step without cameras (robosuite renders inside its step, so it is timed on an env that has none)."""
    from .libero_suites import get_task

    task = get_task(ref.suite, int(ref.task))  # imports LIBERO with its config in place
    from libero.libero.envs.env_wrapper import ControlEnv

    env = ControlEnv(bddl_file_name=str(task.bddl), has_offscreen_renderer=False, use_camera_obs=False)
    env.seed(7)
    env.reset()
    env.set_init_state(task.init_states()[0])
    ms = _timed(lambda: env.step(NOOP), steps)[0]
    env.close()
    return ms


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
        physics = libero_physics_ms(ref, cfg.libero_steps)
        for res in tqdm(cfg.resolutions, desc="libero"):
            rows[f"{ref.key}@{res}"] = bench_env(
                lambda c, r=ref: make_env(r, c), res, cfg.libero_steps, {"seed": 7, "options": {"init_state": 0}}
            ) | {"physics_ms": physics}
    throughput = {f"{w} worker{'s' if w > 1 else ''}": bench_eval(w, cfg.eval_episodes) for w in (1, 2)}
    return {"envs": rows, "eval_episodes_per_min": throughput}


def format_tables(result: dict) -> str:
    lines = [
        "| env @ px | create s | reset s | step ms (median / min) | physics ms | render 2 views ms |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in result["envs"].items():
        lines.append(
            f"| {name} | {r['create_s']:.2f} | {r['reset_s']:.2f} | {r['step_ms']:.2f} / {r['step_min_ms']:.2f} "
            f"| {r['physics_ms']:.2f} | {r['render_2views_ms']:.2f} |"
        )
    lines += ["", "| built-in expert evaluation @128 px | episodes / min |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in result["eval_episodes_per_min"].items()]
    lines += ["", f"load average at the end of the run (1 / 5 / 15 min): {result['load_average']}"]
    return "\n".join(lines)


def bench(cfg: BenchConfig) -> None:
    result = run(cfg)
    result["load_average"] = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    result |= {
        "config": asdict(cfg),
        "versions": versions(),
        "machine": f"{platform.processor() or platform.machine()}",
    }
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(result, indent=2, default=float))
    print(format_tables(result))
