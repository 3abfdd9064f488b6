"""``action-dit bench`` / ``python -m action_dit.bench``: the cost of one action chunk at the paper size.

Protocol: a randomly initialised model of the chosen preset (default ``paper``), batch 1, a memory of 2 x 1024 patches +
2 x 6 summary tokens + the state + 8 executed actions (2069 tokens), one chunk = ``steps`` (10) Euler steps. Timed:
device tensors in, chunk out, synchronised before and after every call (CUDA), ``time.perf_counter``; ``warmup`` untimed
calls, then ``iters`` timed calls; median, p90, mean and std in ms. Input checks are off (they cost a host sync per
call); everything else is ``ActionDiT``'s own code path (``precompute``, then the forward inside
``flow_matching.euler_sample``).

- cached: what ``ActionDiT.sample`` does: ``precompute(memory)`` once and the adaLN modulation of all steps in one
  batched call, then every step reuses both;
- uncached: every step re-encodes the memory, recomputes every block's keys and values and its own modulation;
- fp32 / bf16: the weights themselves are cast (bf16-resident weights; the Euler state stays fp32);
- eager / compile (``torch.compile`` of the forward, default mode; the first call's time is reported as compile time) /
  cuda_graph (CUDA only: the whole query, precompute and all steps, captured once into one CUDA graph and replayed).
- FLOPs per chunk: ``torch.utils.flop_counter.FlopCounterMode`` over one eager call (matmuls and attention; the CPU
  attention kernel is registered with the same formula as the CUDA ones).
- peak memory: on CUDA ``torch.cuda.max_memory_allocated`` over one call (and above what was allocated before it); on
  CPU the growth of the process's peak resident set over one call (Linux ``VmHWM`` after resetting it through
  ``/proc/self/clear_refs``), i.e. the call's working memory on top of the resident weights.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable

import torch
from deltawam_common.measure import count_flops, machine_info, peak_memory, time_calls

from . import __version__
from . import flow_matching as fm
from .configuration_bench import BenchConfig
from .memory import MemoryPart
from .modeling_action_dit import ActionDiT

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


# -- the thing measured ------------------------------------------------------------------------------------------------
def build_memory(model: ActionDiT, bc: BenchConfig, device, dtype) -> dict:
    cfg = model.config
    g = torch.Generator().manual_seed(bc.seed)
    names = {p.name for p in cfg.memory}

    def rand(*shape):
        return torch.randn(*shape, generator=g).to(device, dtype)

    mem = {"patches": rand(bc.batch, bc.cameras, bc.patches, cfg.part("patches").dim)}
    if "summary" in names and bc.summary:
        t = torch.arange(1, bc.summary + 1, dtype=torch.float32, device=device) * 0.1
        mem["summary"] = MemoryPart(rand(bc.batch, bc.cameras, bc.summary, cfg.part("summary").dim), time=t)
    if "state" in names:
        mem["state"] = rand(bc.batch, 1, cfg.part("state").dim)
    if "actions" in names and bc.history:
        t = torch.arange(-bc.history, 0, dtype=torch.float32, device=device) * 0.05
        mem["actions"] = MemoryPart(rand(bc.batch, bc.history, cfg.part("actions").dim), time=t)
    return mem


def chunk_fn(model: ActionDiT, forward: Callable, memory: dict, noise: torch.Tensor, grid: torch.Tensor, cached: bool):
    """One chunk query, exactly as ``ActionDiT.sample`` runs it."""

    def run() -> torch.Tensor:
        if cached:
            cache = model.precompute(memory)
            return fm.euler_sample(model.cached_velocity(cache, grid, forward=forward), noise, grid)
        return fm.euler_sample(lambda a, s, k: forward(a, s, memory), noise, grid)

    return run


def cuda_graph_fn(model: ActionDiT, memory: dict, noise: torch.Tensor, grid: torch.Tensor, cached: bool):
    """Captures one whole query into a CUDA graph over static input buffers; replaying copies the inputs in first."""
    static_mem = {
        k: (MemoryPart(v.tokens.clone(), time=v.time) if isinstance(v, MemoryPart) else v.clone())
        for k, v in memory.items()
    }
    static_noise = noise.clone()
    run = chunk_fn(model, model, static_mem, static_noise, grid, cached)
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(3):
            run()
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        static_out = run()

    def replay() -> torch.Tensor:
        for k, v in memory.items():
            dst = static_mem[k].tokens if isinstance(v, MemoryPart) else static_mem[k]
            dst.copy_(v.tokens if isinstance(v, MemoryPart) else v)
        static_noise.copy_(noise)
        graph.replay()
        return static_out

    return replay


# -- the driver --------------------------------------------------------------------------------------------------------
def run_bench(bc: BenchConfig, log: Callable[[str], None] = print) -> list[dict]:
    if bc.threads:
        torch.set_num_threads(bc.threads)
    device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if bc.device == "auto" else bc.device)
    warmup = bc.warmup if bc.warmup is not None else (5 if device.type == "cuda" else 1)
    iters = bc.iters if bc.iters is not None else (20 if device.type == "cuda" else 3)
    cfg = dataclasses.replace(bc.model, check_values=False)
    torch.manual_seed(bc.seed)
    base = ActionDiT(cfg).eval()
    counts = base.num_parameters_by_part()
    info = machine_info(device) | {"action_dit": __version__}
    size = f"{cfg.depth} x {cfg.width}, {counts['total'] / 1e6:.1f}M parameters"
    log(f"# action-dit bench: {size}, {info['device_name']}")
    records = []
    for dname in bc.dtypes:
        dtype = DTYPES[dname]
        model = ActionDiT(cfg).eval()
        model.load_state_dict(base.state_dict())
        model = model.to(device=device, dtype=dtype)
        memory = build_memory(model, bc, device, dtype)
        noise = torch.randn(bc.batch, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(bc.seed))
        noise = noise.to(device)
        grid = fm.sampling_grid(bc.steps, cfg.flow.sample_shift, device=device)
        n_tokens = model.precompute(memory).num_tokens
        for cached in [True, False] if bc.uncached else [True]:
            eager_run = chunk_fn(model, model, memory, noise, grid, cached)
            with torch.no_grad():
                flops = count_flops(eager_run)
                mem_stats = peak_memory(eager_run, device)
            for mode in bc.modes:
                if mode == "cuda_graph" and device.type != "cuda":
                    continue
                with torch.no_grad():
                    if mode == "eager":
                        run = eager_run
                    elif mode == "compile":
                        run = chunk_fn(model, torch.compile(model), memory, noise, grid, cached)
                    else:
                        run = cuda_graph_fn(model, memory, noise, grid, cached)
                    desc = f"{dname} {mode} {'cached' if cached else 'uncached'}"
                    timing = time_calls(run, device, warmup, iters, desc)
                if not torch.isfinite(timing.pop("output")).all():
                    raise RuntimeError(f"{dname} {mode} produced a non-finite chunk")
                rec = {
                    "dtype": dname,
                    "mode": mode,
                    "cache": cached,
                    "batch": bc.batch,
                    "steps": bc.steps,
                    "memory_tokens": n_tokens,
                    "params": counts["total"],
                    "flops_per_chunk": flops,
                    **timing,
                    **mem_stats,
                    **info,
                    "warmup": warmup,
                    "bench_config": dataclasses.asdict(bc),
                    "model_config": cfg.to_dict(),
                }
                records.append(rec)
                log(
                    f"{dname:>4} {mode:<10} {'cached' if cached else 'uncached':<8}"
                    f" median {timing['median_ms']:9.2f} ms"
                    f"  p90 {timing['p90_ms']:9.2f}  mean {timing['mean_ms']:9.2f} +- {timing['std_ms']:7.2f}"
                    f"  first {timing['first_ms']:9.1f}  {flops / 1e9:7.1f} GFLOP"
                )
                if mode == "compile":
                    torch._dynamo.reset()
        del model
    if bc.out:
        with open(bc.out, "a") as f:
            for rec in records:
                f.write(json.dumps(rec) + "\n")
    log("")
    log(markdown_table(records))
    return records


def markdown_table(records: list[dict]) -> str:
    """One row per (dtype, mode): cached and uncached time, the speed-up, FLOPs and peak memory."""
    rows = {}
    for r in records:
        rows.setdefault((r["dtype"], r["mode"]), {})["cached" if r["cache"] else "uncached"] = r
    lines = [
        "| dtype | mode | cached median (p90) ms | uncached median (p90) ms | cache speed-up | GFLOP cached / uncached "
        "| peak memory MB cached / uncached |",
        "|---|---|---|---|---|---|---|",
    ]

    def mem(r):
        if r is None:
            return "-"
        v = r.get("peak_mb", r.get("peak_above_start_mb"))
        return "-" if v is None else f"{v:.0f}"

    for (dname, mode), pair in rows.items():
        c, u = pair.get("cached"), pair.get("uncached")
        t = lambda r: "-" if r is None else f"{r['median_ms']:.1f} ({r['p90_ms']:.1f})"  # noqa: E731
        speed = f"{u['median_ms'] / c['median_ms']:.2f}x" if c and u else "-"
        fl = " / ".join("-" if r is None else f"{r['flops_per_chunk'] / 1e9:.1f}" for r in (c, u))
        lines.append(f"| {dname} | {mode} | {t(c)} | {t(u)} | {speed} | {fl} | {mem(c)} / {mem(u)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from .cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))
