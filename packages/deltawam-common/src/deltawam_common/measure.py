"""What every benchmark of the project measures the same way: a call's time (`time_calls`: the first call, warm-up,
median and p90; `median_seconds`), its FLOPs (attention on the CPU included), its peak memory, the machine's
matrix-product rate to compare against, and the machine itself. Needs torch (the `torch` extra)."""

import datetime
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils import flop_counter
from tqdm import tqdm


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_seconds(fn: Callable[[], object], warmup: int, repeats: int, device: torch.device) -> float:
    """Median wall time of `fn` over `repeats` calls after `warmup` untimed ones, synchronised on CUDA."""

    def timed() -> float:
        sync(device)
        start = time.perf_counter()
        fn()
        sync(device)
        return time.perf_counter() - start

    for _ in range(warmup):
        timed()
    return statistics.median(timed() for _ in range(repeats))


def register_cpu_attention_flops() -> None:
    """`FlopCounterMode` has formulas for the CUDA attention kernels only: without this, attention on the CPU counts
    zero. Registers the same formula for the CPU kernel (once)."""
    op = getattr(torch.ops.aten, "_scaled_dot_product_flash_attention_for_cpu", None)
    if op is None or op in flop_counter.flop_registry:
        return

    @flop_counter.register_flop_formula(op)
    def _cpu_sdpa(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs):
        return flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of `fn` (matrix products, convolutions and attention; 2 per multiply-add)."""
    register_cpu_attention_flops()
    with flop_counter.FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def matmul_rate(n: int, dtype: str, device: torch.device, warmup: int, repeats: int) -> float:
    """FLOP/s of an n x n x n matrix product in this dtype ("fp32" or "bf16") on this device."""
    torch_dtype = torch.bfloat16 if dtype == "bf16" else torch.float32
    a, b = (torch.randn(n, n, device=device, dtype=torch_dtype) for _ in range(2))
    return 2 * n**3 / median_seconds(lambda: a @ b, warmup, max(repeats, 5), device)


def time_calls(run: Callable[[], torch.Tensor], device: torch.device, warmup: int, iters: int, desc: str = "") -> dict:
    """The first call is timed on its own (it includes compilation or graph capture), then ``warmup - 1`` more untimed
    calls, then ``iters`` timed ones."""
    bar = tqdm(total=max(warmup, 1) + iters, desc=desc, leave=False, unit="call")
    sync(device)
    t0 = time.perf_counter()
    output = run()
    sync(device)
    first = time.perf_counter() - t0
    bar.update()
    for _ in range(max(warmup - 1, 0)):
        run()
        bar.update()
    sync(device)
    times = []
    for _ in range(iters):
        sync(device)
        t = time.perf_counter()
        run()
        sync(device)
        times.append((time.perf_counter() - t) * 1e3)
        bar.update()
    bar.close()
    times.sort()
    return {
        "first_ms": first * 1e3,
        "median_ms": statistics.median(times),
        "p90_ms": times[min(len(times) - 1, int(round(0.9 * (len(times) - 1))))],
        "mean_ms": statistics.fmean(times),
        "std_ms": statistics.stdev(times) if len(times) > 1 else 0.0,
        "iters": iters,
        "output": output,
    }


def _rss_bytes(field_name: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def fix_malloc_threshold() -> None:
    """glibc only: a fixed mmap threshold makes every large buffer its own mapping, returned to the system when freed,
    so that the resident set follows the live tensors (otherwise freed heap memory stays resident and is reused)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 64 * 1024)  # M_MMAP_THRESHOLD
        libc.malloc_trim(0)
    except (OSError, AttributeError):
        pass


def peak_memory(run: Callable[[], torch.Tensor], device: torch.device) -> dict:
    """Peak memory of one call of `run`: on CUDA `max_memory_allocated` (in all, and above what was held before);
    on the CPU the growth of the process's peak resident set (Linux). The CPU measure fixes glibc's mmap threshold
    for the rest of the process (`fix_malloc_threshold`), which changes later timings: measure it after them."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        before = torch.cuda.memory_allocated(device)
        run()
        torch.cuda.synchronize(device)
        peak = torch.cuda.max_memory_allocated(device)
        return {
            "peak_mb": peak / 2**20,
            "peak_above_start_mb": (peak - before) / 2**20,
            "memory_measure": "torch.cuda.max_memory_allocated",
        }
    fix_malloc_threshold()
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    except OSError:
        return {"peak_above_start_mb": None, "memory_measure": "unavailable (no /proc/self/clear_refs)"}
    before = _rss_bytes("VmRSS")
    run()
    peak = _rss_bytes("VmHWM")
    if before is None or peak is None:
        return {"peak_above_start_mb": None, "memory_measure": "unavailable"}
    return {
        "peak_rss_mb": peak / 2**20,
        "peak_above_start_mb": (peak - before) / 2**20,
        "memory_measure": "peak RSS growth over one call (VmHWM after clear_refs)",
    }


def machine_info(device: torch.device) -> dict:
    info = {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "threads": torch.get_num_threads(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
    }
    if device.type == "cuda":
        info["device_name"] = torch.cuda.get_device_name(device)
    else:
        name = platform.processor() or platform.machine()
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        info["device_name"] = f"{name} ({os.cpu_count()} logical CPUs visible, {torch.get_num_threads()} torch threads)"
    return info
