"""action-dit: a flow-matching Action DiT over a chunk of H action tokens, conditioned on a memory of named parts.

from action_dit import ActionDiT, tiny
model = ActionDiT(tiny())
loss = model.loss(actions, memory)                 # training
chunk = model.sample(memory, steps=10, generator=0)  # inference: K/V of the memory computed once
"""

import importlib

__version__ = "0.1.0"
# Imported on first use (PEP 562), so that the command line starts without torch.
_EXPORTS = {
    **dict.fromkeys(("PRESETS", "ActionDiTConfig", "FlowConfig", "MemoryPartConfig", "apply_overrides", "paper",
                     "preset", "tiny"), "action_dit.configuration_action_dit"),
    **dict.fromkeys(("ChunkExecutor", "ExecutorConfig"), "action_dit.executor"),
    **dict.fromkeys(("Memory", "MemoryEncoder", "MemoryPart", "MemoryTokens"), "action_dit.memory"),
    **dict.fromkeys(("ActionDiT", "MemoryCache"), "action_dit.modeling_action_dit"),
}  # fmt: skip
__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'action_dit' has no attribute {name!r}")
