"""The refusals configs make where they are built, so that a bad value fails before anything runs: a zero rate would
kill a thread (1 / hz), a negative limit invert a clip, a negative count run and mean nothing."""

from __future__ import annotations

import math
from collections.abc import Callable


def as_option(field: str) -> str:
    """A config field as its command-line option: `state_hz` -> `--state-hz`."""
    return "--" + field.replace("_", "-")


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def require_positive(config: object, *fields: str, label: Callable[[str], str] = as_option) -> None:
    """Each of `config`'s `fields` is a finite number > 0, or a ValueError names the first that is not."""
    for field in fields:
        value = getattr(config, field)
        if not (_finite(value) and value > 0):
            raise ValueError(f"{label(field)} must be a finite number > 0, got {value!r}")


def require_non_negative(config: object, field: str, zero_means: str, label: Callable[[str], str] = as_option) -> None:
    """`config.field` is a finite number >= 0, where 0 has a meaning of its own (`zero_means`, said in the error)."""
    value = getattr(config, field)
    if not (_finite(value) and value >= 0):
        raise ValueError(f"{label(field)} must be >= 0 (0: {zero_means}), got {value!r}")
