"""`deltatok bench`: time per frame of the backbone, encoder and decoder (and, asked for, the DINO-to-RGB head), their
FLOPs, how close they come to the matrix-product rate of the same machine, measured in the same run, and on CUDA the
peak memory of a call."""

import contextlib
import os
from collections.abc import Callable

import torch
from deltawam_common.measure import count_flops, machine_info, matmul_rate, median_seconds, peak_memory
from tqdm import tqdm

from deltatok.backbone import DinoBackbone
from deltatok.configs import BenchConfig
from deltatok.modeling_deltatok import DeltaTok
from deltatok.modeling_rgb_head import RGBHead


def autocast(dtype: str, device: torch.device) -> contextlib.AbstractContextManager:
    return torch.autocast(device.type, torch.bfloat16) if dtype == "bf16" else contextlib.nullcontext()


@torch.inference_mode()
def run(config: BenchConfig) -> list[dict]:
    device = torch.device(
        "cuda" if config.device == "auto" and torch.cuda.is_available() else config.device.replace("auto", "cpu")
    )
    backbone = DinoBackbone.from_config(config.backbone).to(device)
    tokenizer = DeltaTok(config.model).to(device).eval()
    head = None
    if "rgb_head" in config.parts:
        head = RGBHead(config.rgb_head).eval().reads_from(backbone)

    def rates_now() -> dict[str, float]:
        return {dt: matmul_rate(config.matmul_size, dt, device, config.warmup, config.repeats) for dt in config.dtypes}

    before = rates_now()
    rows = []
    cases = [
        (r, b, dt, p)
        for r in config.resolutions
        for b in config.batch_sizes
        for dt in config.dtypes
        for p in config.parts
    ]
    for res, batch, dtype, part in tqdm(cases, desc="bench"):
        backbone.bf16 = dtype == "bf16"
        call = workload(part, dtype, res, batch, backbone, tokenizer, head, device)
        seconds = median_seconds(call, config.warmup, config.repeats, device)
        # CUDA only: the CPU measure changes the allocator for every case timed after it
        peak = peak_memory(call, device)["peak_above_start_mb"] if device.type == "cuda" else None
        flops = count_flops(call)
        achieved = flops / seconds
        rows.append(
            {
                "part": part,
                "px": res,
                "batch": batch,
                "dtype": dtype,
                "ms_per_frame": 1e3 * seconds / batch,
                "gflop_per_frame": flops / batch / 1e9,
                "tflop_s": achieved / 1e12,
                "peak_mb": peak,
            }
        )
    load = ", load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()) if hasattr(os, "getloadavg") else ""
    # The machine's attainable rate: the better of a measurement before and after the cases, so a disturbance during
    # one of them does not inflate every ratio.
    after = rates_now()
    rates = {dt: max(before[dt], after[dt]) for dt in config.dtypes}
    for r in rows:
        r["of_matmul"] = r["tflop_s"] * 1e12 / rates[r["dtype"]]
    name = machine_info(device)["device_name"]
    print(f"\ndevice: {name}; torch {torch.__version__}, {torch.get_num_threads()} threads{load}")
    for dt, rate in rates.items():
        print(
            f"matmul {config.matmul_size}^3 {dt}: {rate / 1e12:.3f} TFLOP/s "
            f"(before {before[dt] / 1e12:.3f}, after {after[dt] / 1e12:.3f})"
        )
    print("\n| part | px | batch | dtype | ms / frame | GFLOP / frame | TFLOP/s | of matmul rate | peak MB (CUDA) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        peak = "-" if r["peak_mb"] is None else f"{r['peak_mb']:.0f}"
        print(
            f"| {r['part']} | {r['px']} | {r['batch']} | {r['dtype']} | {r['ms_per_frame']:.1f} | "
            f"{r['gflop_per_frame']:.1f} | {r['tflop_s']:.3f} | {r['of_matmul']:.0%} | {peak} |"
        )
    return rows


def workload(
    part: str, dtype: str, res: int, batch: int, backbone: DinoBackbone, tokenizer: DeltaTok, head: RGBHead | None,
    device: torch.device,
) -> Callable[[], torch.Tensor]:  # fmt: skip
    """One call of `part` on random inputs of this size."""
    g, d = res // backbone.patch_size, tokenizer.config.hidden_size
    images = torch.randint(0, 256, (batch, 3, res, res), dtype=torch.uint8, device=device)
    prev, cur, token = (torch.randn(batch, *shape, device=device) for shape in ((g * g, d), (g * g, d), (d,)))
    calls = {
        "backbone": lambda: backbone(images),
        "encoder": lambda: tokenizer.encode(prev, cur),
        "decoder": lambda: tokenizer.decode(token, prev),
    }
    if head is not None:
        maps = torch.randn(batch, head.config.in_size, g, g, device=device)
        calls["rgb_head"] = lambda: head(maps)

    def call() -> torch.Tensor:
        with autocast(dtype, device):
            return calls[part]()

    return call
