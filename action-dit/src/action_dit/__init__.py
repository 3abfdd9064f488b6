"""action-dit: a flow-matching Action DiT over a chunk of H action tokens, conditioned on a memory of named parts.

from action_dit import ActionDiT, tiny
model = ActionDiT(tiny())
loss = model.loss(actions, memory)                 # training
chunk = model.sample(memory, steps=10, generator=0)  # inference: K/V of the memory computed once
"""

__version__ = "0.1.0"

from .configuration_action_dit import (
    PRESETS,
    ActionDiTConfig,
    FlowConfig,
    MemoryPartConfig,
    apply_overrides,
    paper,
    preset,
    tiny,
)
from .executor import ChunkExecutor, ExecutorConfig
from .memory import Memory, MemoryEncoder, MemoryPart, MemoryTokens
from .modeling_action_dit import ActionDiT, MemoryCache

__all__ = [
    "PRESETS",
    "ActionDiT",
    "ActionDiTConfig",
    "ChunkExecutor",
    "ExecutorConfig",
    "FlowConfig",
    "Memory",
    "MemoryCache",
    "MemoryEncoder",
    "MemoryPart",
    "MemoryPartConfig",
    "MemoryTokens",
    "__version__",
    "apply_overrides",
    "paper",
    "preset",
    "tiny",
]
