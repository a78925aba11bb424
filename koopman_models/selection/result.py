"""The outcome of a sweep: :class:`SweepResult` (table, selection, models) and its export."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TABLE_COLUMNS", "SweepResult", "format_cell"]

#: Columns of :attr:`SweepResult.table` (one row per distinct basis), in CSV/markdown order.
TABLE_COLUMNS: tuple[str, ...] = (
    "id",
    "family",
    "family_params",
    "trig",
    "trig_mode",
    "alpha",
    "prune",
    "stabilize",
    "inputs",
    "predictor",
    "relift_margin",
    "p",
    "q",
    "n_grid_points",
    "n_initial",
    "n_independent",
    "n_final",
    "n_dependent",
    "n_pruned",
    "val_mean_abs",
    "val_max_abs",
    "long_max_dev",
    "spectral_radius",
    "stable",
    "status",
    "selected",
    "selected_as",
    "fit_time",
    "error",
)


def format_cell(value: Any, digits: int = 6) -> str:
    """A table cell as text: floats with ``digits`` significant digits, lists and dicts
    ``;``-joined, ``None`` empty."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.{digits}g}"
    if isinstance(value, Mapping):
        return ";".join(f"{k}={v}" for k, v in sorted(value.items()))
    if isinstance(value, (list, tuple)):
        return ";".join(format_cell(v, digits) for v in value)
    return str(value)


@dataclass
class SweepResult:
    """Outcome of :func:`sweep`.

    Attributes
    ----------
    best : PQEDMD or None
        The selected model (fitted on ``train``): the best stable candidate, or, when no
        candidate is stable, the least diverging one (``best_row["selected_as"] ==
        "least_diverging"``, with a warning). ``None`` only for a sweep without any row.
    best_row : dict or None
        Its row of :attr:`table`.
    table : list of dict
        One row per distinct basis (keys :data:`TABLE_COLUMNS`): family and options, the
        ``p`` and ``q`` values that give this basis (``";"``-joined when several), the basis size
        initially / after dropping dependent columns / after pruning, validation ε and ε_M,
        ``long_max_dev`` (largest deviation of the extended rollout in units of the state widths),
        spectral radius, ``stable``, ``status`` (``"ok"``, ``"unstable"``, ``"diverged"`` or
        ``"error"``), ``selected``, ``selected_as`` (``"stable"`` or ``"least_diverging"`` for
        the selected row, else empty), ``fit_time`` [s] and the error message of a failed fit;
        then the items of ``extra_scores`` (if given to :func:`sweep`).
    rows : list of dict
        One row per grid point (family, options, p, q) with the ``id`` of its basis in ``table``.
    models : dict of int to PQEDMD
        Every fitted model by table ``id`` (only with ``keep_models=True``; else just the best).
    criterion : str
    settings : dict
        The sweep's arguments (without the data).
    elapsed : float
        Wall seconds of the whole sweep.
    configs : list of dict
        The model configuration of every table row (by ``id``):
        ``koopman_models.model_factory.make_model(configs[i]).fit(train)`` refits row ``i``.
    """

    best: Any
    best_row: dict[str, Any] | None
    table: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    models: dict[int, Any] = field(default_factory=dict)
    criterion: str = "mean_abs"
    settings: dict[str, Any] = field(default_factory=dict)
    elapsed: float = 0.0
    configs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def n_fits(self) -> int:
        """Number of distinct bases fitted (= ``len(table)``)."""
        return len(self.table)

    def to_csv(self, path: str | Path) -> Path:
        """Write :attr:`table` as CSV (header :data:`TABLE_COLUMNS`) and return the path."""
        path = Path(path)
        with path.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(TABLE_COLUMNS)
            for row in self.table:
                writer.writerow([format_cell(row.get(c)) for c in TABLE_COLUMNS])
        return path

    def to_markdown(self, columns: Sequence[str] | None = None) -> str:
        """:attr:`table` as a GitHub markdown table (``columns`` default: all but ``error``)."""
        cols = list(columns) if columns is not None else [c for c in TABLE_COLUMNS if c != "error"]
        lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
        for row in self.table:
            cells = [format_cell(row.get(c)).replace("|", "\\|") for c in cols]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def __repr__(self) -> str:
        best = None if self.best_row is None else (self.best_row["family"], self.best_row["p"])
        return (
            f"SweepResult(n_fits={self.n_fits}, n_grid_points={len(self.rows)}, "
            f"criterion={self.criterion!r}, best={best}, elapsed={self.elapsed:.2f}s)"
        )
