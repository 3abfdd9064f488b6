"""`LoopConfig`: the options every training command shares. Torch-free, so that a command's `--help` (its config
inherits these fields) answers without importing torch; the loop itself is `deltawam_common.engine`."""

from dataclasses import dataclass

from deltawam_common.checks import require_positive


@dataclass
class LoopConfig:
    """The options every training command shares, with the same meaning and default everywhere (a command's config
    inherits them, so they stay top-level options: `--warmup-steps`, `--resume`, ...). Each command declares its own
    `out`, `steps`, `batch_size`, `lr`, `weight_decay` and `grad_clip`, whose defaults are its paper recipe's."""

    init: str | None = None  # None: from scratch; else weights to start from (the command says which kinds)
    out: str = "runs/train"
    steps: int = 1000
    batch_size: int = 32  # samples per process per micro-batch
    grad_accum: int = 1  # micro-batches per optimiser step: a step sees batch_size x grad_accum x processes samples
    lr: float = 1e-4
    weight_decay: float = 0.0
    warmup_steps: int = 5000  # linear warm-up, then constant
    cooldown_steps: int = 0  # the last steps of the run fall linearly to a zero rate; 0: constant to the end
    grad_clip: float = 0.0  # max gradient norm; 0: no clipping
    bf16: bool = True  # bf16 autocast of the forward pass
    num_workers: int = 4
    log_every: int = 10
    save_every: int = 1000
    resume: bool = False  # continue from out/checkpoints/latest: weights, optimiser, schedule, RNG, data position
    device: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self, "steps", "batch_size", "grad_accum", "lr", "log_every", "save_every")
