"""action-dit: a flow-matching Action DiT over a chunk of H action tokens, conditioned on a memory of named parts.

from action_dit import ActionDiT, tiny
model = ActionDiT(tiny())
loss = model.loss(actions, memory)                 # training
chunk = model.sample(memory, steps=10, generator=0)  # inference: K/V of the memory computed once
"""

from deltawam_common.exports import lazy_exports

__version__ = "0.1.0"
# Imported on first use, so that the command line starts without torch.
_EXPORTS = {
    **dict.fromkeys(("PRESETS", "ActionDiTConfig", "FlowConfig", "MemoryPartConfig", "paper", "tiny"),
                    "action_dit.configuration_action_dit"),
    **dict.fromkeys(("ChunkExecutor", "ExecutorConfig"), "action_dit.executor"),
    **dict.fromkeys(("Memory", "MemoryEncoder", "MemoryPart", "MemoryTokens"), "action_dit.memory"),
    **dict.fromkeys(("ActionDiT", "MemoryCache"), "action_dit.modeling_action_dit"),
}  # fmt: skip
__all__, __getattr__ = lazy_exports(__name__, _EXPORTS)
