"""`deltawam bench peers`: one chunk query of the policies a user would pick instead of DeltaWAM, timed beside it in
one process and one protocol.

Protocol: each policy built from its LeRobot config at the default size with random weights (no download: ACT's and
Diffusion Policy's ResNet-18 from scratch); the same observation for all: two square camera frames of `resolution`
px (DeltaWAM's by default) and a 9-d state, a 7-d action; batch 1; one query = `predict_action_chunk` on a fresh
observation (Diffusion Policy: its `n_obs_steps` frames; SmolVLA and pi0: a tokenised instruction, random ids), and
for DeltaWAM the whole query `deltawam bench` times (uint8 frames in, chunk out; one sampled future). `warmup`
untimed calls, then `repeats` timed ones, synchronised on CUDA; median and p90. FLOPs: `FlopCounterMode` over one
call; peak memory: the growth of the peak resident set over one call on the CPU (`max_memory_allocated` on CUDA), on
top of the resident weights. On the CPU glibc's mmap threshold is fixed before anything is timed, so that the memory
measure of one policy does not change the allocator under the next one's timing. A policy that cannot be built here
is a row with the reason.
"""

import dataclasses
import datetime
import os

import torch
from deltawam_common.cli import one_line
from deltawam_common.measure import count_flops, fix_malloc_threshold, machine_info, peak_memory, time_calls

from deltawam.bench.case import build_model, make_inputs, with_autocast
from deltawam.bench.query import run_chain, stage_functions
from deltawam.bench.report import write_report
from deltawam.configs import PeersConfig

CAMERAS = ("observation.images.agentview", "observation.images.eye_in_hand")
STATE, ACTION = "observation.state", "action"
NAMES = {"act": "ACT", "diffusion": "Diffusion Policy", "smolvla": "SmolVLA", "pi0": "pi0"}


def deltawam_query(config: PeersConfig, device: torch.device):
    """(the query as a function of nothing, the model, the chunk length)."""
    model = build_model(config, device, "fp32")
    inputs = make_inputs(model, config, device)
    fns = {k: with_autocast(fn, device, "fp32") for k, fn in stage_functions(model).items()}
    return (lambda: run_chain(inputs, device, fns)), model, config.model.horizon


def frame_px(config: PeersConfig) -> int:
    return config.resolution or config.model.resolution


def peer_query(name: str, config: PeersConfig, device: torch.device):
    """(the query, the policy, the chunk length) of LeRobot's `name` policy at its default size, random weights."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import get_policy_class, make_policy_config

    r = frame_px(config)
    inputs = {**{c: PolicyFeature(FeatureType.VISUAL, (3, r, r)) for c in CAMERAS},
              STATE: PolicyFeature(FeatureType.STATE, (9,))}  # fmt: skip
    outputs = {ACTION: PolicyFeature(FeatureType.ACTION, (7,))}
    untrained = {"pretrained_backbone_weights": None} if name in ("act", "diffusion") else {}
    cfg = make_policy_config(name, input_features=inputs, output_features=outputs, device=str(device),
                             push_to_hub=False, **untrained)  # fmt: skip
    torch.manual_seed(config.seed)
    policy = get_policy_class(name)(cfg).to(device).eval()
    g = torch.Generator().manual_seed(config.seed)
    steps = (cfg.n_obs_steps,) if name == "diffusion" else ()
    batch = {k: torch.rand(1, *steps, *f.shape, generator=g).to(device) for k, f in inputs.items()}
    if name in ("smolvla", "pi0"):
        batch["observation.language.tokens"] = torch.randint(0, 1000, (1, 48), generator=g).to(device)
        batch["observation.language.attention_mask"] = torch.ones(1, 48, dtype=torch.bool, device=device)

    def query() -> torch.Tensor:
        with torch.inference_mode():
            return policy.predict_action_chunk(batch)

    return query, policy, cfg.chunk_size if hasattr(cfg, "chunk_size") else cfg.horizon


def measure(name: str, query, model, chunk: int, config: PeersConfig, device: torch.device) -> dict:
    with torch.inference_mode():
        flops = count_flops(query)
    timing = time_calls(query, device, config.warmup, config.repeats, name)
    out = timing.pop("output")
    if not torch.isfinite(out).all():
        raise RuntimeError(f"{name}: the chunk is not finite")
    memory = peak_memory(query, device)
    return {
        "policy": name,
        "params": sum(p.numel() for p in model.parameters()),
        "chunk": chunk,
        "flops": flops,
        **timing,
        "peak_above_start_mb": memory.get("peak_above_start_mb"),
        "memory_measure": memory["memory_measure"],
    }


def peers(config: PeersConfig) -> dict:
    """Measures DeltaWAM, then every peer (a failed build or query is a row with its reason); writes
    `<out>/peers.json` and `<out>/peers.md` and prints the table."""
    if config.threads:
        torch.set_num_threads(config.threads)
    device = torch.device(config.device)
    if device.type == "cpu":
        fix_malloc_threshold()
    rows = [measure("deltawam", *deltawam_query(config, device), config, device)]
    for name in config.peers:
        print(f"== {NAMES[name]}", flush=True)
        try:
            rows.append(measure(name, *peer_query(name, config, device), config, device))
        except Exception as e:  # noqa: BLE001  (a peer that cannot run here is reported, the others still run)
            rows.append({"policy": name, "error": one_line(e)})
    result = {
        "date": datetime.date.today().isoformat(),
        "machine": machine_info(device),
        "load_average": list(os.getloadavg()),
        "config": dataclasses.asdict(config),
        "frame_px": frame_px(config),
        "rows": rows,
    }
    write_report(config.out, "peers", result, markdown(result))
    return result


def markdown(result: dict) -> str:
    rows = result["rows"]
    ours = rows[0]
    lines = [
        f"{result['machine']['device_name']}, load average {result['load_average'][0]:.1f}, "
        f"{result['frame_px']} px frames x 2, batch 1",
        "",
        "| policy | parameters | chunk | median (p90) ms | x DeltaWAM | GFLOP per chunk | peak memory growth MB |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        name = "DeltaWAM" if r["policy"] == "deltawam" else NAMES[r["policy"]]
        if "error" in r:
            lines.append(f"| {name} | not built here: {r['error'][:160]} | | | | | |")
            continue
        mem = "-" if r["peak_above_start_mb"] is None else f"{r['peak_above_start_mb']:.0f}"
        lines.append(f"| {name} | {r['params'] / 1e6:.1f}M | {r['chunk']} | {r['median_ms']:.1f} ({r['p90_ms']:.1f}) "
                     f"| {r['median_ms'] / ours['median_ms']:.2f} | {r['flops'] / 1e9:.1f} | {mem} |")  # fmt: skip
    return "\n".join(lines)
