"""One chunk query of a `DeltaWAM`, as its stages (DESIGN.md section 2, inference), each a function of the previous
stages' outputs, so that each can be timed and FLOP-counted on its own and the whole chained as one query.

State carried between queries and therefore *outside* the timer, as in the online policy: the DINO features of the
frame `stride` steps back (the tokenizer's previous frame), the delta tokens of the earlier context frames (history is
cached, never recomputed), the executed actions, and the instruction's text tokens (T5 runs once per episode; the
official benchmark also times without it). Inside the chunk timer: the new uint8 frame of every view copied to the
device, backbone, one new delta token per view, the DeltaWorld rollout (one forward per future step, views in parallel,
one sample), the DiT memory, its keys/values, the Euler steps, and the chunk copied back to the host.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

# (stage, what the table calls it)
STAGES = (
    ("features", "backbone (new frames)"),
    ("tokenize", "tokenizer (new tokens)"),
    ("rollout", "world rollout"),
    ("memory", "DiT memory"),
    ("precompute", "DiT K/V precompute"),
    ("sample", "flow steps"),
)
STAGE_NAMES = tuple(name for name, _ in STAGES)


@dataclass
class QueryInputs:
    """Everything one query needs, on the device except the new frames (host, as a camera delivers them)."""

    frames_host: torch.Tensor  # uint8 (1, 1, V, 3, R, R): the new frame of every view
    prev_features: torch.Tensor  # (1, V, N, D): features of the frame `stride` steps back
    past_tokens: torch.Tensor  # (1, context - 1, V, D): the cached tokens of the earlier context frames
    context_times: torch.Tensor  # (1, context) seconds, the last 0
    future_times: torch.Tensor  # (1, L) seconds
    state: torch.Tensor  # (1, S) normalised
    history: torch.Tensor  # (1, K, A) executed actions, normalised
    text: Any  # the encoded instruction, as `DeltaWAM` takes it (cached per episode)
    steps: int  # Euler steps
    seed: int


Stage = Callable[..., Any]


def stage_functions(model) -> dict[str, Stage]:
    """Each stage as a function of tensors, in query order."""
    return {
        "features": lambda frames: model.features(frames)[:, 0],  # (1, V, N, D)
        "tokenize": lambda prev, cur: model.tokenize(prev, cur),  # (1, V, D)
        "rollout": lambda context, times, future_times, text: model.rollout(context, times, future_times, text, 1),
        "memory": lambda anchor, future, state, history, text: model.memory(anchor, future, state, history, text),
        "precompute": lambda memory: model.precompute(memory),
        "sample": lambda cache, steps, generator: model.sample(cache, steps, generator),
    }


def stage_arguments(inputs: QueryInputs, device: torch.device, fns: dict[str, Stage]) -> dict[str, tuple]:
    """The arguments of every stage, from one eager run of the chain (so each stage can be timed alone)."""
    args: dict[str, tuple] = {}
    outputs = run_chain(inputs, device, fns, args)
    assert outputs.shape[0] == 1, f"chunk {tuple(outputs.shape)}"
    return args


def run_chain(inputs: QueryInputs, device: torch.device, fns: dict[str, Stage], record: dict | None = None):
    """One whole query: host frames in, the chunk (1, H, A) on the host out. `record` (if given) receives the
    arguments each stage was called with."""
    i = inputs

    def call(name: str, *a):
        if record is not None:
            record[name] = a
        return fns[name](*a)

    frames = i.frames_host.to(device, non_blocking=True)
    features = call("features", frames)
    token = call("tokenize", i.prev_features, features)
    context = torch.cat([i.past_tokens, token[:, None]], dim=1)
    future = call("rollout", context, i.context_times, i.future_times, i.text)[:, 0]  # (1, L, V, D): sample 0
    memory = call("memory", features, future, i.state, i.history, i.text)
    cache = call("precompute", memory)
    chunk = call("sample", cache, i.steps, torch.Generator().manual_seed(i.seed))
    return chunk.cpu()


def graph_chain(model, inputs: QueryInputs, device: torch.device, fns: dict[str, Stage], precision: str):
    """The whole query as `OnlinePolicy(graph=True)` runs it: the backbone and the new token as `fns` run them, then
    `online.answer_query` compiled whole (`online.query_graph`: one graph, on CUDA a CUDA graph), its noise drawn
    from the query's seed on the host, as eager's Euler steps draw theirs. Returns the chain as a function of
    nothing: host frames in, the chunk (1, H, A) on the host out."""
    from deltawam.online import Query, query_graph
    from deltawam.precision import autocast

    graphed, c, i = query_graph(), model.config, inputs

    def chain() -> torch.Tensor:
        g = torch.Generator().manual_seed(i.seed)
        features = fns["features"](i.frames_host.to(device, non_blocking=True))
        token = fns["tokenize"](i.prev_features, features)
        world_noise = model.world.sample_noise(1, c.future_steps, 1, generator=g) if model.uses_future else None
        x = Query(context=torch.cat([i.past_tokens, token[:, None]], dim=1), anchor=features, state=i.state,
                  history=i.history, history_mask=torch.ones(i.history.shape[:2], dtype=torch.bool, device=device),
                  text=i.text, world_noise=None if world_noise is None else world_noise.to(device),
                  dit_noise=torch.randn((1, c.horizon, c.action_dim), generator=g).to(device))  # fmt: skip
        with torch.inference_mode(), autocast(device, precision):
            chunk, _ = graphed(model, x)
        return chunk.cpu()

    return chain
