"""Argument checks shared by the envs, wrappers and data modules (one wording for each error).

Each check returns the value in its canonical type (``int`` or ``float`` or a ``(low, high)``
pair of floats) and raises ``ValueError`` with the argument's name on bad input.
This module imports nothing of the project.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["Range", "check_integer", "check_nonnegative", "check_positive", "check_range"]

#: A value that is either fixed (a float) or drawn uniformly from ``(low, high)``.
Range = float | tuple[float, float]


def check_integer(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as an ``int`` if it is a whole number >= ``minimum`` (``bool`` is refused)."""
    try:
        ok = not isinstance(value, bool) and int(value) == value and value >= minimum
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive(name: str, value: Any) -> float:
    """``value`` as a ``float`` if it is finite and > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return number


def check_nonnegative(name: str, value: Any) -> float:
    """``value`` as a ``float`` if it is finite and >= 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return number


def check_range(
    name: str, value: Range, lower: float | None = None, upper: float | None = None
) -> tuple[float, float]:
    """``(low, high)`` of a float (fixed value) or a pair; finite, ordered, in [lower, upper]."""
    try:
        if np.ndim(value) == 0:
            low = high = float(value)  # type: ignore[arg-type]
        else:
            pair = np.asarray(value, dtype=float)
            if pair.shape != (2,):
                raise ValueError
            low, high = float(pair[0]), float(pair[1])
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a float or a (low, high) pair, got {value!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low > high:
        raise ValueError(f"{name} range must satisfy low <= high, got {value!r}")
    if lower is not None and low < lower:
        raise ValueError(f"{name} must be >= {lower}, got {value!r}")
    if upper is not None and high > upper:
        raise ValueError(f"{name} must be <= {upper}, got {value!r}")
    return low, high
