"""How a query runs fast: its precision and regional compilation. One place for `deltawam bench`, which measures each
mode, and for `OnlinePolicy` (so `deltawam eval`, `deltawam deploy` and the LeRobot plugin), which runs it."""

import contextlib
from typing import get_args

import torch
from torch import nn

from deltawam.choices import Precision

# precision -> (dtype the weights are held in, bf16 autocast around every stage)
PRECISIONS = {
    "fp32": (torch.float32, False),
    "bf16": (torch.float32, True),  # fp32-resident weights, bf16 matrix products (autocast)
    "bf16-weights": (torch.bfloat16, True),  # bf16-resident weights too (half the memory); CUDA only, see below
}
assert tuple(PRECISIONS) == get_args(Precision), "deltawam.choices.Precision names these"


def check_precision(precision: str, device: torch.device) -> None:
    """Unknown precisions are refused, and bf16-resident weights off CUDA: CPU autocast does not run LayerNorm in
    fp32, so the fp32 features the backbone hands on would meet bf16 LayerNorm weights there."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; precisions are {list(PRECISIONS)}")
    if PRECISIONS[precision][0] != torch.float32 and device.type != "cuda":
        raise ValueError(f"precision {precision!r} needs a CUDA device (CPU autocast cannot mix fp32 activations with "
                         f"bf16 LayerNorm weights); use 'bf16' (autocast over fp32 weights) on the CPU")  # fmt: skip


def weights_dtype(precision: str) -> torch.dtype:
    return PRECISIONS[precision][0]


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bf16 autocast for the bf16 precisions, nothing for fp32."""
    return torch.autocast(device.type, torch.bfloat16) if PRECISIONS[precision][1] else contextlib.nullcontext()


def compile_blocks(model: nn.Module) -> int:
    """Regional compilation: `torch.compile` (default mode) every block of every `ModuleList` in place (the layers of
    the backbone, the tokenizer, DeltaWorld and the DiT); the code between blocks (the rollout and Euler loops, the
    memory) stays eager. Identical blocks share one compiled graph, so compiling costs minutes, where compiling whole
    stages unrolls every loop (10 Euler steps x 12 blocks) into one graph that takes far longer to build on a CPU.
    Returns the number of blocks compiled."""
    blocks = [block for module in model.modules() if isinstance(module, nn.ModuleList) for block in module]
    for block in blocks:
        block.compile()
    return len(blocks)
