"""`deltaworld bench`: the cost of a Best-of-Many training step (K = 1 vs K = 256) and of multi-sample rollouts, at
the paper size, on the machine it runs on. Each case runs in a fresh process so its peak memory is its own.

Beside the time, each case reports its FLOPs (`FlopCounterMode`: matrix products and attention, forward + backward)
and the rate it reached against a plain matrix product timed in the same run. From those follows the least time the
K-dependent work can take on this machine, and so whether the K=256 / K=1 goal is reachable here at all."""

import dataclasses
import multiprocessing as mp
import platform

import torch
from deltawam_common.engine import adamw
from deltawam_common.measure import count_flops, machine_info, matmul_rate, median_seconds

from deltaworld.bom import bom_loss
from deltaworld.configs import BenchConfig
from deltaworld.modeling_deltaworld import DeltaWorld
from deltaworld.rollout import rollout


def peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    with open("/proc/self/status") as f:  # high-water mark of this process's resident memory
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


def resident_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def run_case(config: BenchConfig, case: str, n: int, queue) -> None:
    """One measurement in this (fresh) process: ms per call, peak memory and memory above the set-up."""
    device = torch.device(config.device)
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    torch.manual_seed(0)
    model = DeltaWorld(config.model).to(device)
    c = config.model
    b, v = config.batch_size, config.num_views
    text = (torch.randn(b, config.text_tokens, c.text_dim, device=device),
            torch.ones(b, config.text_tokens, dtype=torch.bool, device=device)) if c.text_dim else None  # fmt: skip
    autocast = torch.autocast(device.type, torch.bfloat16, enabled=config.bf16)
    if case == "bom":
        tokens = torch.randn(b, config.num_frames, v, c.token_dim, device=device)
        times = torch.arange(config.num_frames, device=device).float().expand(b, -1) * 0.1
        optimizer = adamw(model, 1e-4, 0.4)

        def call():
            with autocast:
                loss = bom_loss(model, tokens, times, text, n, config.candidate_chunk).loss
            loss.backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
    else:
        model.eval()
        tokens = torch.randn(1, config.context, v, c.token_dim, device=device)
        times = torch.arange(config.context + config.horizon, device=device).float()[None] * 0.1
        one_text = None if text is None else (text[0][:1], text[1][:1])

        def call():
            with autocast, torch.inference_mode():
                rollout(model, tokens, times[:, : config.context], times[:, config.context :], n, one_text)

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    base = resident_mb() if device.type != "cuda" else torch.cuda.memory_allocated(device) / 2**20
    seconds = median_seconds(call, config.warmup, config.repeats, device)
    peak = peak_memory_mb(device)
    flops = count_flops(call) if config.flops else 0
    row = {"case": case, "n": n, "ms": seconds * 1000, "peak_mb": peak, "above_setup_mb": peak - base}
    queue.put(row | {"gflop": flops / 1e9, "tflop_s": flops / seconds / 1e12, "threads": torch.get_num_threads()})


def run(config: BenchConfig) -> list[dict]:
    if config.device == "auto":
        config = dataclasses.replace(config, device="cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(config.device)
    dtype = "bf16" if config.bf16 else "fp32"
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    reference = matmul_rate(config.matmul_size, dtype, device, config.warmup, config.repeats)
    # Each case forks from one server process that imported torch and DeltaWorld once: a fresh process per case (its
    # own peak memory) without paying the imports per case.
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["deltaworld.bench"])
    rows = []
    cases = [("bom", k) for k in config.candidates] + [("rollout", k) for k in config.rollout_samples]
    for case, n in cases:
        queue = ctx.Queue()
        proc = ctx.Process(target=run_case, args=(config, case, n, queue))
        proc.start()
        rows.append(queue.get())
        proc.join()
    params = sum(p.numel() for p in DeltaWorld(config.model).parameters())
    m = config.model
    name = machine_info(device)["device_name"]
    print(f"\ndeltaworld bench on {name} ({platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads), {'bf16' if config.bf16 else 'fp32'}, DeltaWorld {params / 1e6:.1f}M "
          f"params (hidden {m.hidden_size}, {m.num_layers} blocks, text_dim {m.text_dim})")  # fmt: skip
    print(f"BoM train step: B={config.batch_size} clips x {config.num_frames} frames x {config.num_views} views "
          f"(scoring chunk {config.candidate_chunk}); rollout: {config.context} context frames, {config.horizon} steps,"
          f" "
          f"{config.num_views} views, tokens only")  # fmt: skip
    print(f"matmul {config.matmul_size}^3 {dtype}: {reference / 1e12:.3f} TFLOP/s ({rows[0]['threads']} threads)")
    print("\n| case | K / samples | ms | GFLOP | TFLOP/s | of matmul rate | peak MB | MB above set-up |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        name = "BoM train step" if r["case"] == "bom" else "rollout"
        r["of_matmul"] = r["tflop_s"] * 1e12 / reference
        print(f"| {name} | {r['n']} | {r['ms']:.0f} | {r['gflop']:.1f} | {r['tflop_s']:.3f} | {r['of_matmul']:.0%} | "
              f"{r['peak_mb']:.0f} | {r['above_setup_mb']:.0f} |")  # fmt: skip
    bom = {r["n"]: r for r in rows if r["case"] == "bom"}
    if 1 in bom and len(bom) > 1:
        k = max(bom)
        print(f"\nK={k} costs {bom[k]['ms'] / bom[1]['ms']:.1f}x K=1 (goal: at most 3x)")
        if config.flops:
            extra = (bom[k]["gflop"] - bom[1]["gflop"]) * 1e9
            floor_ms = extra / reference * 1000
            print(f"K={k} adds {extra / 1e12:.2f} TFLOP: at least {floor_ms:.0f} ms at the matmul rate, so 3x needs "
                  f"K=1 >= {floor_ms / 2:.0f} ms (measured {bom[1]['ms']:.0f} ms)")  # fmt: skip
    return rows
