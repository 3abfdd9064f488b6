"""What every benchmark of the project measures the same way: a call's median time, its FLOPs (attention on the CPU
included), its CUDA peak memory, and the machine's matrix-product rate to compare against. Needs torch (the `torch`
extra)."""

import platform
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils import flop_counter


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


def peak_mb(call: Callable[[], object], device: torch.device) -> float | None:
    """Peak memory one call allocates beyond what is held before it (CUDA only: the CPU allocator keeps no count)."""
    if device.type != "cuda":
        return None
    torch.cuda.synchronize()
    held = torch.cuda.memory_allocated(device)
    torch.cuda.reset_peak_memory_stats(device)
    call()
    torch.cuda.synchronize()
    return (torch.cuda.max_memory_allocated(device) - held) / 2**20


def describe(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU {platform.processor() or platform.machine()}"
