"""The selection rule of the sweep, on table rows: best validation error among stable rows.

A row is a mapping with ``"stable"`` (bool) and ``"val_mean_abs"`` / ``"val_max_abs"`` (the
validation ε and ε_M), e.g. a row of :attr:`koopman_models.selection.sweep.SweepResult.table`.

Examples
--------
>>> from koopman_models.selection.rule import select_best
>>> rows = [{"stable": False, "val_mean_abs": 0.1}, {"stable": True, "val_mean_abs": 0.3},
...         {"stable": True, "val_mean_abs": 0.2}, {"stable": True, "val_mean_abs": 0.2}]
>>> rows.index(select_best(rows))  # ties keep the first
2
>>> select_best(rows[:1]) is None, select_best(rows[:1], fallback_unstable=True) is rows[0]
(True, True)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from koopman_models.checks import check_choice

__all__ = ["CRITERIA", "select_best", "select_least_diverging"]

#: Validation errors the selection can minimise: ε (``"mean_abs"``) or ε_M (``"max_abs"``).
CRITERIA: tuple[str, ...] = ("mean_abs", "max_abs")

Row = TypeVar("Row", bound=Mapping[str, Any])


def _error(row: Mapping[str, Any], column: str) -> float:
    value = row.get(column, math.inf)
    try:
        value = float(value)
    except (TypeError, ValueError):
        return math.inf
    return value if math.isfinite(value) else math.inf


def select_best(
    rows: Sequence[Row], criterion: str = "mean_abs", *, fallback_unstable: bool = False
) -> Row | None:
    """The row with the smallest finite ``val_<criterion>`` among the stable rows.

    Ties keep the first row in the given order. Without a stable row with a finite error the
    result is None, or, with ``fallback_unstable=True``, the row with the smallest finite
    validation error among all rows (None when there is none). The row itself is returned (not a
    copy).

    Raises
    ------
    ValueError
        For an unknown criterion.
    """
    check_choice(criterion, CRITERIA, "criterion")
    column = "val_" + criterion
    pools = [[r for r in rows if r.get("stable")]]
    if fallback_unstable:
        pools.append(list(rows))
    for pool in pools:
        finite = [r for r in pool if _error(r, column) < math.inf]
        if finite:
            return min(finite, key=lambda r: _error(r, column))
    return None


def select_least_diverging(rows: Sequence[Row], criterion: str = "mean_abs") -> Row | None:
    """The fallback when no row is stable: the smallest extended-rollout deviation
    ``long_max_dev`` (not measured, NaN, counts as infinite), then the smallest finite
    ``val_<criterion>``; rows that failed with an error (``status == "error"``) never. None when
    every row failed.
    """
    check_choice(criterion, CRITERIA, "criterion")
    pool = [r for r in rows if r.get("status") != "error"]
    if not pool:
        return None
    column = "val_" + criterion
    return min(pool, key=lambda r: (_error(r, "long_max_dev"), _error(r, column)))
