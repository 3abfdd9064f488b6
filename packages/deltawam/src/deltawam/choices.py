"""The names commands accept for the policy's modes, in a module without torch, so that the configs holding them
(`deltawam eval`, `deltawam deploy`, `deltawam bench`) answer `--help` without importing it."""

from typing import Literal

Conditioning = Literal["delta_tokens", "current_dino", "decoded_future_dino"]  # what the Action DiT sees
Precision = Literal["fp32", "bf16", "bf16-weights"]  # of a query: see deltawam.precision
Mode = Literal["eager", "compile", "graph"]  # how `deltawam bench` runs a case: see deltawam.bench.case
