"""Helpers shared by the action-dit tests (a module name of its own, so that no other package's tests shadow it)."""

import torch
from action_dit import ActionDiT, MemoryPart


def make_memory(cfg, batch: int = 2, seed: int = 0, parts=("patches", "summary", "state", "actions")) -> dict:
    """A memory for the tiny preset's layout: 2 cameras of patches and summary tokens, the state, a timed history."""
    g = torch.Generator().manual_seed(seed)
    dim = {p.name: p.dim for p in cfg.memory}
    mem = {}
    if "patches" in parts:
        mem["patches"] = torch.randn(batch, 2, 16, dim["patches"], generator=g)
    if "summary" in parts:
        mem["summary"] = MemoryPart(
            torch.randn(batch, 2, 6, dim["summary"], generator=g), time=torch.arange(1, 7) * 0.1
        )
    if "state" in parts:
        mem["state"] = torch.randn(batch, 1, dim["state"], generator=g)
    if "actions" in parts:
        mem["actions"] = MemoryPart(torch.randn(batch, 8, dim["actions"], generator=g), time=torch.arange(-8, 0) * 0.05)
    if "text" in parts:
        mem["text"] = torch.randn(batch, 5, dim["text"], generator=g)
    return mem


def randomize_(model: ActionDiT, seed: int = 0, std: float = 0.05) -> ActionDiT:
    """Gives the zero-initialised layers (adaLN, output, conditioning) random weights, so every path carries signal."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            if p.abs().sum() == 0:
                p.copy_(torch.randn(p.shape, generator=g) * std)
    return model
