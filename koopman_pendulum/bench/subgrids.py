"""Smaller grids than the default, judged on the same sweep: what could the default grid drop?

A candidate's fit and validation scores do not depend on the other candidates, so the sweep of a
sub-grid (a subset of the default grid's dimension values, in the same grid order) selects
exactly what the sweep's rule selects among those rows of the full table: the smallest
validation ε among the rows passing the stability rule, first in grid order on ties. The
rows the full sweep left ``"unchecked"`` are checked here when a sub-grid needs them
(:func:`koopman_models.selection.candidate.check_group`, the sweep's own rule). The benchmark
records the
test scores of each sub-grid's selection (never used to select anything).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from koopman_models.selection.candidate import StabilityRule, check_group
from koopman_models.selection.sweep import score_value

__all__ = ["SUBGRIDS", "passing_in_order", "subgrid_selections"]

Row = Mapping[str, Any]


def _families(*names: str) -> Callable[[Row], bool]:
    return lambda r: r["family"] in names


def _mode(mode: str) -> Callable[[Row], bool]:
    return lambda r: r["trig_mode"] == mode


def _margins(*values: float) -> Callable[[Row], bool]:
    return lambda r: r["relift_margin"] in (None, *values)


def _max_p(limit: int) -> Callable[[Row], bool]:
    return lambda r: max(r["p"] if isinstance(r["p"], list) else [r["p"]]) <= limit


#: name -> which rows of the default grid the sub-grid keeps.
SUBGRIDS: dict[str, Callable[[Row], bool]] = {
    "legendre": _families("legendre"),
    "legendre+hermite": _families("legendre", "hermite"),
    "legendre+hermite+laguerre": _families("legendre", "hermite", "laguerre"),
    "replace mode only": _mode("replace"),
    "append mode only": _mode("append"),
    "margins 0.25, 1": _margins(0.25, 1.0),
    "margin 1 only": _margins(1.0),
    "p <= 4": _max_p(4),
    "p <= 3": _max_p(3),
}


def passing_in_order(
    result: Any,
    train: list[Any],
    rule: StabilityRule,
    keep: Callable[[Row], bool] = lambda r: True,
    criterion: str = "mean_abs",
    models: dict[int, Any] | None = None,
) -> Iterator[tuple[dict[str, Any], Any]]:
    """``(row, fitted model)`` of the rows of ``result.table`` kept by ``keep`` that pass the
    sweep's rule, in the selection's order (validation error, then grid order); the first is
    the sweep's selection among them. Rows left ``"unchecked"`` are checked when reached (the
    rows are updated); ``models`` caches the fitted models by id."""
    column = "val_" + criterion
    models = {} if models is None else models
    models.setdefault(result.best_row["id"], result.best)
    finite = (r for r in result.table if keep(r) and score_value(r, column) < math.inf)
    for row in sorted(finite, key=lambda r: (score_value(r, column), r["id"])):
        cid = row["id"]
        if row["status"] == "unchecked" or (row["stable"] and cid not in models):
            ((upd, model),) = check_group([result.configs[cid]], [row], train, rule)
            row.update(upd)
            models[cid] = model
        if row["stable"]:
            yield row, models[cid]


def subgrid_selections(
    result: Any, train: list[Any], rule: StabilityRule, criterion: str = "mean_abs"
) -> dict[str, tuple[dict[str, Any], Any, int] | None]:
    """Per :data:`SUBGRIDS` name: ``(row, fitted model, number of candidates)`` of its
    selection in ``result`` (a default-grid :class:`SweepResult`; its table rows are updated
    with the checks run here), or None when no row of the sub-grid passes the rule."""
    models: dict[int, Any] = {}
    out: dict[str, tuple[dict[str, Any], Any, int] | None] = {}
    for name, keep in SUBGRIDS.items():
        n_rows = sum(1 for r in result.table if keep(r))
        first = next(passing_in_order(result, train, rule, keep, criterion, models), None)
        out[name] = None if first is None else (*first, n_rows)
    return out
