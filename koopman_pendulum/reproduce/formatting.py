"""Cell formatting of the reproduction's tables (CSV cells, markdown numbers, model labels)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from koopman_models.selection.result import format_cell
from koopman_pendulum.numbers import fmt
from koopman_pendulum.reproduce.config import TrigGrid
from koopman_pendulum.reproduce.selection import SweepOutcome

__all__ = [
    "basis_cell",
    "csv_cell",
    "error_pair",
    "fit_options",
    "grid_text",
    "md_num",
    "pq_cells",
    "score",
    "selection_cells",
    "sweep_header",
]


def csv_cell(value: Any) -> str:
    """A cell of the reproduction's CSVs: the sweep tables' cell with 4 significant digits
    (:func:`koopman_models.selection.result.format_cell`), except a mapping (``family_params``),
    which is written as its Python repr, as the committed outputs have it."""
    if isinstance(value, Mapping):
        return str(value)
    return format_cell(value, digits=4)


def md_num(value: Any, digits: int = 5) -> str:
    """A markdown number with ``digits`` significant digits (:func:`koopman_pendulum.numbers.fmt`:
    '–' if missing, scientific from a million and below 1e-4); 5 digits keep the paper's
    numbers (2.4686) as published."""
    return fmt(value, digits)


def score(r: Mapping[str, Any], split: str, stat: str = "mean_abs") -> Any:
    """A held-out score of a result: a sweep row's ``{split}_{stat}``, else an EDMD result's
    ``r[split][stat]`` (``None`` when it has neither)."""
    if f"{split}_{stat}" in r:
        return r[f"{split}_{stat}"]
    return r.get(split, {}).get(stat)


def error_pair(r: Mapping[str, Any], split: str) -> str:
    """``"ε / ε_M"`` of ``split`` (mean and max absolute error, markdown numbers)."""
    return f"{md_num(score(r, split))} / {md_num(score(r, split, 'max_abs'))}"


def fit_options(r: dict[str, Any] | None) -> str:
    """The fit variant of a row: ``stabilize=…``, ``prune=…`` or ``plain LS``."""
    if r is None:
        return ""
    parts = []
    if r.get("stabilize"):
        parts.append(f"stabilize={r['stabilize']}")
    if r.get("prune"):
        parts.append(f"prune={r['prune']}")
    return ", ".join(parts) or "plain LS"


def pq_cells(r: dict[str, Any] | None) -> tuple[str, str]:
    """The (p, q) cells of a row ('–' for a missing row or q)."""
    if r is None:
        return "–", "–"
    return csv_cell(r["p"]), (csv_cell(r.get("q")) or "–")


def basis_cell(r: dict[str, Any] | None) -> str:
    """Basis size with the input, and the initial size if pruning shrank it."""
    if r is None:
        return "–"
    b = r.get("n_observables", r.get("n_final"))
    if b is None:
        return "–"
    n0 = r.get("n_initial")
    return f"{b} (+1)" if n0 in (None, b) else f"{b} (+1) of {n0}"


def selection_cells(r: dict[str, Any] | None, ev: str = "test") -> list[str]:
    """p, q, basis, ε, ε_M on ``ev`` and status; fit of a selected row."""
    if r is None:
        return ["–"] * 6
    p, q = pq_cells(r)
    return [
        p,
        q,
        basis_cell(r),
        md_num(r.get(f"{ev}_mean_abs")),
        md_num(r.get(f"{ev}_max_abs")),
        f"{r.get('status', '')}; {fit_options(r)}",
    ]


def sweep_header(oc: SweepOutcome) -> str:
    """One sentence on a sweep: grid points, distinct bases, stable ones, time."""
    sizes = sorted({int(r["n_initial"]) for r in oc.rows})
    n_stable = sum(1 for r in oc.rows if r.get("stable"))
    n_err = sum(1 for r in oc.rows if r.get("status") == "error")
    refused = f", {n_err} refused or failed (see `error` in sweeps/)" if n_err else ""
    return (
        f"{oc.n_grid_points} grid points, **{len(oc.rows)} distinct bases** "
        f"(initial sizes {sizes[0]} … {sizes[-1]}){refused}; {n_stable} pass the sweep's "
        f"stability test; {oc.elapsed:.1f} s (sweep + held-out scoring)."
    )


# ----------------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------------


def grid_text(grid: TrigGrid) -> str:
    """A trig grid in words: families, p, q, fit variants, size cap."""
    fits = ", ".join("plain LS" if v is None else f"stabilize={v}" for v in grid.stabilize)
    return (
        f"families {', '.join(grid.families)}; p ∈ {list(grid.p)}, q ∈ {list(grid.q)}; fit: "
        f"{fits}"
        + (
            f"; bases above {grid.max_observables} observables refused"
            if grid.max_observables
            else ""
        )
    )
