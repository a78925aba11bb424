"""The multi-index set of a fit: its size checked before allocation, then built.

A custom set (``indices=``), the full tensor set :math:`\\alpha_j \\le p` or the p-q set
:math:`\\|\\alpha\\|_q < p` of :mod:`koopman_models.indices`, on the ``m`` embedded variables.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_models.checks import nonnegative_int_rows
from koopman_models.indices import count_pq_indices, full_tensor_indices, pq_indices

__all__ = ["IndexSetSpec", "check_custom_indices", "require_enough_pairs"]


def check_custom_indices(value: Any, m: int, cap: int) -> np.ndarray:
    """Validate a custom multi-index set (without allocating more than its own size)."""
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[1] != m or arr.shape[0] < 1:
        raise ValueError(
            f"indices must have shape (d, {m}) for {m} embedded variables, got {arr.shape}"
        )
    if arr.shape[0] > cap:
        raise ValueError(
            f"indices hold {arr.shape[0]} observables, more than max_observables={cap}"
        )
    arr = nonnegative_int_rows(arr)
    if not (~arr.any(axis=1)).any():
        raise ValueError("indices must contain the constant (a row of zeros)")
    return arr


@dataclass(frozen=True)
class IndexSetSpec:
    """The index set of a fit on ``m`` embedded variables.

    A custom set (``custom``, already checked), the full tensor set or the p-q set; at most
    ``cap`` observables.
    """

    m: int
    p: int | float
    q: float
    custom: np.ndarray | None
    full_tensor: bool
    index_tol: float
    cap: int

    def size(self) -> int:
        """Number of observables ``d0``; ValueError when it exceeds ``cap``.

        Nothing of size ``d0`` is allocated: the p-q count is exact up to 1000x the cap (the
        message states the size), beyond that counting stops.
        """
        m, p, q, cap, full_tensor = self.m, self.p, self.q, self.cap, self.full_tensor
        if self.custom is not None:
            d0 = self.custom.shape[0]
        elif full_tensor:
            d0 = (p + 1) ** m
        else:
            d0 = count_pq_indices(m, p, q, tol=self.index_tol, limit=1000 * cap)
        if d0 > cap:
            kind = "full tensor" if full_tensor else "p-q"
            size = str(d0) if full_tensor or d0 <= 1000 * cap else f"more than {1000 * cap}"
            raise ValueError(
                f"the {kind} basis of {m} embedded variables with p={p}"
                + ("" if full_tensor else f", q={q}")
                + f" has {size} observables, more than max_observables={cap}"
            )
        return int(d0)

    def build(self) -> np.ndarray:
        """The ``(d0, m)`` int64 multi-indices (constant first, graded order when built)."""
        if self.custom is not None:
            alpha_set = self.custom
        elif self.full_tensor:
            alpha_set = full_tensor_indices(self.m, self.p, max_size=self.cap)
        else:
            alpha_set = pq_indices(self.m, self.p, self.q, tol=self.index_tol, max_size=self.cap)
        return np.asarray(alpha_set, dtype=np.int64)


def require_enough_pairs(n_pairs: int, d0: int, r: int, bilinear: bool = False) -> None:
    """The least squares needs at least ``d0 + r`` snapshot pairs (``d0 + r + r (d0 - 1)`` for a
    bilinear fit: the products ``u_i ψ_j`` are regressors too)."""
    need = d0 + r + (r * (d0 - 1) if bilinear else 0)
    if n_pairs < need:
        what = f"d + r + r (d - 1) = {need}" if bilinear else f"d + r = {d0} + {r} = {need}"
        raise ValueError(
            f"too few snapshot pairs for the basis: {n_pairs} pairs, need at least {what}"
        )
