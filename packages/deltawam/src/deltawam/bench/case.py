"""One benchmark case (a precision and a mode), run in a process of its own so that its peak memory and its compiled
code are its own: build the model, count FLOPs per stage, time every stage and the whole query, measure peak memory,
and the matrix-product rate of the same process before and after (the floor's denominator)."""

import json
import os
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import get_args

import torch
from deltawam_common.files import atomic_write
from deltawam_common.measure import count_flops, matmul_rate, peak_memory, time_calls
from torch import nn

from deltawam.bench import flops as analytic
from deltawam.bench.query import STAGE_NAMES, QueryInputs, graph_chain, run_chain, stage_arguments, stage_functions
from deltawam.choices import Mode
from deltawam.info import parameter_counts
from deltawam.modeling_deltawam import DeltaWAM
from deltawam.precision import PRECISIONS, autocast, check_precision, compile_blocks, weights_dtype

MODES = get_args(Mode)


def load_average() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


class EncodedText(nn.Module):
    """Stands where the text encoder would: the benchmark feeds the instruction already encoded (T5 runs once per
    episode, outside the timer), so no T5 is built, loaded or counted."""

    def forward(self, instructions: list[str]):
        raise RuntimeError("deltawam bench passes encoded text tokens; the text encoder is outside the benchmark")


def build_model(config, device: torch.device, precision: str) -> DeltaWAM:
    """The preset's model with random weights (no download), eval mode, on the device, its weights in the
    precision's dtype (`check_precision`)."""
    check_precision(precision, device)
    text = EncodedText() if config.model.has_text else None
    model = DeltaWAM(config.model, text_encoder=text).eval().requires_grad_(False)
    return model.to(device=device, dtype=weights_dtype(precision))


def make_inputs(model, config, device: torch.device) -> QueryInputs:
    """Random inputs of the right shapes: a new uint8 frame per view, the cached state of earlier queries, and the
    encoded instruction (random text tokens of the text encoder's width: T5 is outside the timer)."""
    c = config.model
    g = torch.Generator().manual_seed(config.seed)
    v, n, d, r = c.num_views, c.num_patches, c.backbone.hidden_size, c.resolution
    rand = lambda *shape: torch.randn(*shape, generator=g).to(device)  # noqa: E731
    text = None
    if c.has_text:
        tokens = rand(1, config.text_tokens, c.world_config.text_dim)
        text = (tokens, torch.ones(1, config.text_tokens, dtype=torch.bool, device=device))
    return QueryInputs(
        frames_host=torch.randint(0, 256, (1, 1, v, 3, r, r), generator=g, dtype=torch.uint8),
        prev_features=rand(1, v, n, d),
        past_tokens=rand(1, c.context - 1, v, c.world_config.token_dim),
        context_times=torch.tensor([c.context_times()], device=device),
        future_times=torch.tensor([c.future_times(c.future_steps)], device=device),
        state=rand(1, c.state_dim).clamp(-1, 1),
        history=rand(1, c.history, c.action_dim).clamp(-1, 1),
        text=text,
        steps=c.flow_steps,
        seed=config.seed,
    )


def analytic_flops(model, config, memory_spans: dict[str, tuple[int, int]]) -> dict[str, int]:
    c = config.model
    v, n = c.num_views, c.num_patches
    parts = {name: end - start for name, (start, end) in memory_spans.items()}
    m = sum(parts.values())
    text_tokens = config.text_tokens if c.has_text else 0
    return {
        "features": analytic.backbone(c.backbone, v, c.resolution),
        "tokenize": analytic.tokenizer_encoder(c.tokenizer_config, v, n),
        "rollout": analytic.world_rollout(c.world_config, v, c.context, c.future_steps, 1, text_tokens),
        "memory": 0,
        "precompute": analytic.dit_precompute(model.dit.config, parts),
        "sample": analytic.dit_steps(model.dit.config, m, c.flow_steps),
    }


def part_counts(model: DeltaWAM) -> dict[str, int]:
    """Per part and in total, as `deltawam info` counts them (the text encoder is not built here: 0)."""
    counts = parameter_counts(model)
    return {**{k: v for k, v in counts["parts"].items() if v}, "total": counts["total"]}


def resident_bytes(model) -> int:
    return sum(t.numel() * t.element_size() for t in [*model.parameters(), *model.buffers()])


def with_autocast(fn: Callable, device: torch.device, precision: str) -> Callable:
    """Runs `fn` under no-grad (and bf16 autocast): what every timed call sees."""

    def run(*args):
        with torch.inference_mode(), autocast(device, precision):
            return fn(*args)

    return run


def measure(config, precision: str, mode: str) -> dict:
    if config.threads:
        torch.set_num_threads(config.threads)
    device = torch.device(config.device)
    warmup, repeats = config.resolved_counts(device, mode)
    load_before = load_average()
    started = time.time()
    matmul_dtype = "bf16" if PRECISIONS[precision][1] else "fp32"
    rate_before = matmul_rate(config.matmul_size, matmul_dtype, device, warmup, repeats)
    model = build_model(config, device, precision)
    inputs = make_inputs(model, config, device)
    eager = {k: with_autocast(fn, device, precision) for k, fn in stage_functions(model).items()}
    args = stage_arguments(inputs, device, eager)

    # FLOPs: one eager call of each stage, and of the whole query (which must be their sum)
    counted = {name: int(count_flops(lambda name=name: eager[name](*args[name]))) for name in STAGE_NAMES}
    chunk_flops = int(count_flops(lambda: run_chain(inputs, device, eager)))
    expected = analytic_flops(model, config, args["sample"][0].spans)

    if mode == "compile":
        compile_blocks(model)  # in place: from here on every stage runs compiled blocks
    fns = eager
    query = lambda: run_chain(inputs, device, fns)  # noqa: E731
    # graph: the backbone and the new token stay eager (as OnlinePolicy observes), the rest is one graph in which
    # the stages cannot be timed alone
    timed = STAGE_NAMES if mode != "graph" else ("features", "tokenize")
    if mode == "graph":
        query = graph_chain(model, inputs, device, fns, precision)
    latency = {}
    for name in timed:
        latency[name] = time_calls(lambda name=name: fns[name](*args[name]), device, warmup, repeats, name)
        latency[name].pop("output")
    chunk = time_calls(query, device, warmup, repeats, "chunk")
    out = chunk.pop("output")
    if not torch.isfinite(out).all():
        raise RuntimeError(f"{precision} {mode}: the chunk is not finite")
    latency["chunk"] = chunk
    memory = peak_memory(query, device)  # last: it changes the allocator on CPU
    rate_after = matmul_rate(config.matmul_size, matmul_dtype, device, warmup, repeats)
    rate = max(rate_before, rate_after)  # the run's best rate of this dtype gives every case its floor
    return {
        "precision": precision,
        "mode": mode,
        "device": str(device),
        "warmup": warmup,
        "repeats": repeats,
        "chunk_shape": list(out.shape),
        "params": part_counts(model),
        "resident_weights_mb": resident_bytes(model) / 2**20,
        "memory_tokens": args["sample"][0].num_tokens,
        "flops": {
            "counted": counted,
            "counted_chunk": chunk_flops,
            "analytic": expected,
            "analytic_chunk": sum(expected.values()),
        },
        "latency_ms": latency,
        "memory": memory,
        "matmul": {
            "size": config.matmul_size,
            "dtype": matmul_dtype,
            "before_tflop_s": rate_before / 1e12,
            "after_tflop_s": rate_after / 1e12,
            "tflop_s": rate / 1e12,
        },
        "load_average": {"before": load_before, "after": load_average()},
        "seconds": time.time() - started,
    }


def run_case(config, precision: str, mode: str, path: str) -> None:
    """Process entry point: the record, or the error that stopped the case, written atomically to `path`."""
    try:
        record = measure(config, precision, mode)
    except Exception as err:
        record = {"precision": precision, "mode": mode, "error": f"{type(err).__name__}: {err}",
                  "traceback": traceback.format_exc()}  # fmt: skip
        atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(record, indent=2)))
        raise
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(record, indent=2)))
