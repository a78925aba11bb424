"""Argument checks shared by the modules of the package (one rule each, one error style).

Every checker either returns the converted value or raises ``ValueError`` with a message that
names the argument and the value received.

Examples
--------
>>> from koopman_models.checks import is_integer
>>> is_integer(3), is_integer(3.0), is_integer(3.0, strict=True), is_integer(True)
(True, True, False, False)
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "as_2d",
    "as_float_array",
    "check_choice",
    "finite_real",
    "is_integer",
    "nonnegative_int_rows",
]


def check_choice(value: Any, choices: Sequence[Any], what: str) -> Any:
    """Return ``value`` if it is one of ``choices``, else raise a ``ValueError`` naming ``what``
    (``"unknown criterion 'x'; choose one of (...)"``)."""
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; choose one of {tuple(choices)}")
    return value


def is_integer(value: Any, *, strict: bool = False) -> bool:
    """Whether ``value`` is an integer (``bool`` never is).

    ``strict=False`` also accepts integral-valued finite reals (``3.0``); ``strict=True`` only
    instances of :class:`numbers.Integral` (``int``, numpy integers).
    """
    if isinstance(value, bool):
        return False
    if isinstance(value, numbers.Integral):
        return True
    if strict or not isinstance(value, numbers.Real):
        return False
    return math.isfinite(float(value)) and float(value).is_integer()


def finite_real(value: Any, what: str) -> float:
    """``float(value)`` for a finite real number (not a bool); ``what`` names it in errors."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return v


def as_float_array(value: Any, name: str) -> np.ndarray:
    """``np.asarray(value, dtype=float)``, a ValueError naming ``name`` when not numeric."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array ({exc})") from exc


def as_2d(a: ArrayLike, name: str, *, finite: bool = False) -> NDArray[np.float64]:
    """A ``(samples, features)`` float array; a 1-D input is one feature.

    With ``finite=True`` non-finite entries are refused too.
    """
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D (samples, features), got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    return arr


def nonnegative_int_rows(value: Any, what: str = "indices") -> NDArray[np.int64]:
    """A 2-D array of non-negative integers without duplicate rows, as ``int64``.

    Integral-valued floats are accepted. The shape is the caller's to check (before this, so
    that its message comes first).
    """
    arr = np.asarray(value)
    integral = arr.dtype.kind in "iu" or (
        arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.array_equal(arr, np.round(arr))
    )
    if not integral:
        raise ValueError(f"{what} must be non-negative integers")
    arr = arr.astype(np.int64)
    if (arr < 0).any():
        raise ValueError(f"{what} must be non-negative integers")
    if np.unique(arr, axis=0).shape[0] != arr.shape[0]:
        raise ValueError(f"{what} contain duplicate rows")
    return arr
