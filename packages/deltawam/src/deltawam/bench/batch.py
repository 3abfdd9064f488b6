"""`deltawam bench batch`: B environments served by one model, batched (`deltawam.online.select_actions`) against
one environment at a time (B `OnlinePolicy.select_action` calls).

Protocol: one model, B policies with their own instructions and seeds, random uint8 frames at the model's resolution
and a random state. One timed call = `execute` control steps of all B environments, so that every environment
queries exactly once (one query plus `execute - 1` observe-only steps each); `warmup` untimed calls, then `repeats`
timed ones (`deltawam_common.measure.time_calls`). Figures: milliseconds per call, queries per second (B / call) and
the speed-up of batching.
"""

import dataclasses
import datetime
import os

import numpy as np
import torch
from deltawam_common.measure import machine_info, time_calls

from deltawam.bench.report import write_report
from deltawam.configs import BatchBenchConfig
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.online import OnlinePolicy, select_actions


def environments(model: DeltaWAM, b: int, seed: int) -> tuple[list[OnlinePolicy], list[list[dict]]]:
    """B fresh policies and, per control step of one call, their B observations."""
    c = model.config
    rng = np.random.default_rng(seed)
    policies = [OnlinePolicy(model, seed=seed + i) for i in range(b)]
    for i, p in enumerate(policies):
        p.reset(f"put the block on pad {i}")
    steps = [[{**{cam: rng.integers(0, 256, (c.resolution, c.resolution, 3), dtype=np.uint8) for cam in c.cameras},
               "state": rng.normal(size=c.state_dim).astype(np.float32)} for _ in range(b)]
             for _ in range(c.execute)]  # fmt: skip
    return policies, steps


def batched(policies, steps):
    def call() -> torch.Tensor:
        for observations in steps:
            actions = select_actions(policies, observations)
        return torch.from_numpy(np.stack(actions))

    return call


def one_at_a_time(policies, steps):
    def call() -> torch.Tensor:
        for observations in steps:
            actions = [p.select_action(o) for p, o in zip(policies, observations, strict=True)]
        return torch.from_numpy(np.stack(actions))

    return call


def bench(config: BatchBenchConfig) -> dict:
    """Writes `<out>/batch.json` and `<out>/batch.md` and prints the table."""
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    device = torch.device(config.device)
    model = DeltaWAM(config.model).to(device).eval()
    rows = []
    for b in config.batches:
        row = {"batch": b}
        for mode, make in (("batched", batched), ("one_at_a_time", one_at_a_time)):
            timing = time_calls(make(*environments(model, b, config.seed)), device, config.warmup, config.repeats,
                                f"B={b} {mode}")  # fmt: skip
            if not torch.isfinite(timing.pop("output")).all():
                raise RuntimeError(f"B={b} {mode}: the actions are not finite")
            row[mode] = timing
        rows.append(row)
    result = {"date": datetime.date.today().isoformat(), "machine": machine_info(device),
              "load_average": list(os.getloadavg()), "config": dataclasses.asdict(config), "rows": rows}  # fmt: skip
    write_report(config.out, "batch", result, markdown(result))
    return result


def markdown(result: dict) -> str:
    c = result["config"]["model"]
    lines = [
        f"{result['machine']['device_name']}, {result['machine']['threads']} threads, load average "
        f"{result['load_average'][0]:.1f}; {c['resolution']} px x {len(c['cameras'])} views, a query every "
        f"{c['execute']} steps, {c['futures']} future(s) per query",
        "",
        "| environments B | batched ms per query round | queries/s | one at a time ms | queries/s | speed-up |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        b, fast, slow = r["batch"], r["batched"]["median_ms"], r["one_at_a_time"]["median_ms"]
        lines.append(f"| {b} | {fast:.1f} | {1e3 * b / fast:.1f} | {slow:.1f} | {1e3 * b / slow:.1f} | "
                     f"{slow / fast:.2f}x |")  # fmt: skip
    return "\n".join(lines)
