"""The CUDA paths (the CUDA-graph capture of the benchmark included); skipped on machines without a CUDA device."""

import dataclasses

import pytest
import torch
from action_dit import ActionDiT, tiny
from action_dit import flow_matching as fm
from action_dit.bench import BenchConfig, build_memory, chunk_fn, cuda_graph_fn, run_bench
from adit_helpers import make_memory, randomize_

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


def cuda_model():
    torch.manual_seed(0)
    return randomize_(ActionDiT(dataclasses.replace(tiny(), check_values=False))).eval().cuda()


def test_cached_equals_uncached_on_cuda_and_seeds_match_the_cpu():
    model = cuda_model()
    cfg = model.config
    mem_cpu = make_memory(cfg)
    mem = {
        k: (v.cuda() if torch.is_tensor(v) else type(v)(v.tokens.cuda(), time=v.time.cuda()))
        for k, v in mem_cpu.items()
    }
    cached = model.sample(mem, generator=0)
    torch.testing.assert_close(model.sample(mem, generator=0, use_cache=False), cached, rtol=0, atol=1e-4)
    on_cpu = model.cpu().sample(mem_cpu, generator=0)
    torch.testing.assert_close(cached.cpu(), on_cpu, rtol=0, atol=1e-3)


@pytest.mark.parametrize("cached", [True, False])
def test_cuda_graph_replay_equals_eager(cached):
    model = cuda_model()
    bc = BenchConfig(model=tiny(), patches=16, summary=6, history=8)
    memory = build_memory(model, bc, "cuda", torch.float32)
    noise = torch.randn(1, 16, 7, device="cuda")
    grid = fm.sampling_grid(10, 5.0, device="cuda")
    eager = chunk_fn(model, model, memory, noise, grid, cached)()
    replay = cuda_graph_fn(model, memory, noise, grid, cached)
    torch.testing.assert_close(replay(), eager, rtol=0, atol=1e-4)
    noise.copy_(torch.randn_like(noise))  # new inputs flow through the static buffers
    torch.testing.assert_close(replay(), chunk_fn(model, model, memory, noise, grid, cached)(), rtol=0, atol=1e-4)


def test_bench_on_cuda_has_graph_rows():
    records = run_bench(
        BenchConfig(model=tiny(), patches=16, modes=["eager", "cuda_graph"], warmup=1, iters=2), log=lambda _: None
    )
    assert {(r["dtype"], r["mode"], r["cache"]) for r in records} >= {
        ("bf16", "cuda_graph", True),
        ("fp32", "eager", False),
    }
    assert all(r["memory_measure"] == "torch.cuda.max_memory_allocated" for r in records)
