"""`deltawam bench`: what one chunk query of the DeltaWAM policy costs, per stage, on the machine it runs on.

Protocol (the README's "Speed and memory" states it with the figures):
- model: the chosen preset with random weights (no download), batch 1, one sample of the future, `flow_steps` Euler
  steps; the text tokens are random tensors of the text encoder's width (T5 runs once per episode, outside the timer);
- one case = one precision (fp32; bf16 = bf16 autocast over fp32 weights; bf16-weights = bf16-resident weights
  under autocast, CUDA only) x one mode (eager; compile = `torch.compile`, default mode, of every transformer block
  in place, the loops between them eager; graph = the backbone and the new token eager, the rest of the query
  compiled whole as `OnlinePolicy(graph=True)` runs it, on CUDA a CUDA graph, its stages not timed alone; the first
  call of each stage, compilation included, is `first_ms`), each in a fresh process;
- timed: each stage alone on the outputs of the stages before it, and the whole query (host uint8 frames in, chunk on
  the host out; see `deltawam.bench.query` for what is inside and outside the timer); `warmup` untimed calls, then
  `repeats` timed ones, synchronised before and after each on CUDA, `time.perf_counter`; median, p90, mean, std;
- FLOPs: `torch.utils.flop_counter.FlopCounterMode` over one eager call of each stage and of the whole query (which
  must equal their sum), beside a count by hand from the architectures (`deltawam.bench.flops`);
- floor: the query's counted FLOPs at the rate of an n^3 matrix product in the same precision, measured in each
  case's process before and after it; every case's floor uses the best such rate of the run (`floor_rate` names the
  case that measured it), so a case that measured a slow rate gets no flattering floor;
- peak memory: CUDA `torch.cuda.max_memory_allocated` over one query (weights included); CPU the growth of the
  process's peak resident set over one query (VmHWM after clear_refs) on top of the resident weights.
"""

import dataclasses
import datetime
import json
import multiprocessing as mp
from pathlib import Path

import torch
from deltawam_common.measure import machine_info

from deltawam.bench.case import run_case
from deltawam.bench.report import floors_at_the_best_rate, markdown, summary, write_report
from deltawam.configs import BenchConfig


def bench(config: BenchConfig) -> dict:
    """Runs every (precision, mode) case in a fresh process, then writes `<out>/bench.json` and `<out>/bench.md` and
    prints the tables. A failed case is recorded with its error; the others still run; the command then fails."""
    config.check()
    config = dataclasses.replace(config, device=config.resolved_device(), precisions=config.resolved_precisions())
    out = Path(config.out)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    # Each case forks from one server process that imported torch and the model code once: a fresh process per case
    # (its own peak memory and compiled code) without paying the imports per case.
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deltawam.bench.case"])
    records = []
    for precision in config.precisions:
        for mode in config.modes:
            path = out / "cases" / f"{precision}-{mode}.json"
            print(f"== case {precision} {mode} ({config.device}), fresh process", flush=True)
            proc = ctx.Process(target=run_case, args=(config, precision, mode, str(path)))
            proc.start()
            proc.join()
            if path.exists():
                record = json.loads(path.read_text())
            else:
                record = {
                    "precision": precision,
                    "mode": mode,
                    "error": f"the case process died (exit {proc.exitcode})",
                }
            records.append(record)
    floors_at_the_best_rate(records)
    result = {
        "command": "deltawam bench",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(torch.device(config.device)),
        "config": dataclasses.asdict(config),
        "cases": records,
        "summary": summary(records),
    }
    write_report(out, "bench", result, markdown(result))
    failed = [f"{r['precision']} {r['mode']}: {r['error']}" for r in records if "error" in r]
    if failed:
        raise SystemExit("deltawam bench: cases failed (details in bench.json):\n  " + "\n  ".join(failed))
    return result
