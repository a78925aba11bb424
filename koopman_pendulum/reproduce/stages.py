"""The model stages of one protocol: EDMD, p-q-EDMD, trig p-q-EDMD, long-term rows.

Each stage adds its rows to ``results.csv`` (through :func:`add_model_rows`) and writes its sweep
table in ``sweeps/``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import write_csv
from koopman_pendulum.reproduce.config import (
    CSV_COLUMNS,
    HONEST,
    JACOBI_PARAMS,
    NO_SELECTION,
    PAPER_STYLE,
    Protocol,
    TrigGrid,
)
from koopman_pendulum.reproduce.context import Context, timed
from koopman_pendulum.reproduce.formatting import csv_cell, fit_options
from koopman_pendulum.reproduce.selection import (
    SweepOutcome,
    fit_and_score,
    flatten_scores,
    heldout_sweep,
    paper_style_among,
)

__all__ = [
    "add_csv_row",
    "add_model_rows",
    "run_protocol",
    "stage_edmd",
    "stage_long_term",
    "stage_pq",
    "stage_trig",
    "trig_sweep",
    "write_sweep_csv",
]


def write_sweep_csv(ctx: Context, protocol: str, outcome: SweepOutcome) -> Path:
    """``sweeps/<protocol>_<sweep>.csv``: one row per distinct basis, held-out scores added."""
    from koopman_models.selection.sweep import TABLE_COLUMNS

    extra = sorted(
        {
            k
            for r in outcome.rows
            for k in r
            if k not in TABLE_COLUMNS and k != "config" and not k.endswith("_finite")
        }
    )
    cols = [c for c in TABLE_COLUMNS if c != "error"] + extra + ["error"]
    path = ctx.out / "sweeps" / f"{protocol}_{outcome.name}.csv"
    return write_csv(path, cols, ([csv_cell(r.get(c)) for c in cols] for r in outcome.rows))


def add_csv_row(ctx: Context, **kw: Any) -> None:
    """Append one results.csv row (floats written with ``repr``: exact, round-trip)."""
    row = {c: "" for c in CSV_COLUMNS}
    for k, v in kw.items():
        if k not in row:
            raise KeyError(k)
        row[k] = csv_cell(v) if not isinstance(v, float) else repr(v)
    ctx.csv_rows.append(row)


def add_model_rows(
    ctx: Context,
    protocol: str,
    table: str,
    model: str,
    selection: str,
    r: dict[str, Any],
    evals: tuple[str, ...],
    paper: Any = None,
    paper_eval: str = "test",
    note: str = "",
) -> None:
    """One results.csv row per evaluation set of a selected sweep row ``r``."""
    basis = r.get("n_observables", r.get("n_final"))
    for ev in evals:
        if f"{ev}_mean_abs" not in r:
            continue
        is_paper = paper is not None and ev == paper_eval
        add_csv_row(
            ctx,
            protocol=protocol,
            table=table,
            model=model,
            selection=selection,
            family=r["family"],
            p=r["p"],
            q=r.get("q"),
            basis=basis,
            basis_with_input=None if basis is None else basis + 1,
            eval=ev,
            mean_abs=float(r[f"{ev}_mean_abs"]),
            max_abs=float(r[f"{ev}_max_abs"]),
            val_mean_abs=float(r.get("val_mean_abs", math.nan)),
            spectral_radius=float(r.get("spectral_radius", math.nan)),
            status=r.get("status", ""),
            paper_basis=paper.basis if is_paper else None,
            paper_mean_abs=paper.mean_abs if is_paper else None,
            paper_max_abs=paper.max_abs if is_paper else None,
            note=note,
        )


def stage_edmd(
    ctx: Context, protocol: str, train: list[Any], evalsets: dict[str, list[Any]]
) -> dict[int, dict[str, Any]]:
    """Traditional EDMD: Jacobi(5, 3) full tensor, p = 1 and p = 2 (no selection)."""
    from koopman_pendulum.reproduce import paper_reference as ref

    out = {}
    for p, paper in zip((1, 2), ref.EDMD, strict=True):
        cfg = {"family": "jacobi", "p": p, "family_params": JACOBI_PARAMS, "full_tensor": True}
        r = flatten_scores(fit_and_score(cfg, train, evalsets))
        r.update(family="jacobi", p=p, q=None, config=cfg, status="fixed")
        out[p] = r
        if r.get("error"):
            ctx.warnings.append(f"{protocol} EDMD p={p}: {r['error']}")
            continue
        add_model_rows(
            ctx,
            protocol,
            "edmd",
            f"EDMD Jacobi(5,3) full tensor p={p}",
            NO_SELECTION,
            r,
            tuple(evalsets),
            paper=paper if protocol == "paper" else None,
        )
    return out


def stage_pq(
    ctx: Context, protocol: str, train: list[Any], val: list[Any], evalsets: dict[str, list[Any]]
) -> SweepOutcome:
    """p-q-EDMD, Jacobi(5, 3), p ∈ {2, 3, 5}, q ∈ {0.3 … 1.3}, with (robust) pruning."""
    from koopman_pendulum.reproduce import paper_reference as ref

    oc = heldout_sweep(ctx, "pq_jacobi", train, val, evalsets, **ctx.grids.pq_sweep_keywords())
    write_sweep_csv(ctx, protocol, oc)
    paper = ref.PQ_EDMD if protocol == "paper" else None
    for sel, r in oc.selections():
        if r is not None:
            add_model_rows(
                ctx, protocol, "pq_edmd", "p-q-EDMD Jacobi(5,3)", sel, r, tuple(evalsets), paper
            )
    return oc


def trig_sweep(
    ctx: Context,
    name: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    grid: TrigGrid,
) -> SweepOutcome:
    """The trig p-q-EDMD sweep on θ over ``grid`` (Jacobi with the paper's (a, b))."""
    return heldout_sweep(
        ctx,
        name,
        train,
        val,
        evalsets,
        **grid.sweep_keywords(),
        prune=list(grid.prune),
        stabilize=list(grid.stabilize),
    )


def stage_trig(
    ctx: Context,
    protocol: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    grid: TrigGrid,
    *,
    name: str = "trig",
    table: str = "trig_table3",
) -> tuple[SweepOutcome, dict[str, dict[str, Any]]]:
    """Trig p-q-EDMD on θ over families × p × q × fit options; the Table 3 analogue."""
    from koopman_models.selection.rule import select_best
    from koopman_pendulum.reproduce import paper_reference as ref

    fams = list(grid.families)
    oc = trig_sweep(ctx, name, train, val, evalsets, grid)
    write_sweep_csv(ctx, protocol, oc)
    per_family: dict[str, dict[str, Any]] = {}
    for fam in fams:
        rows = [r for r in oc.rows if r["family"] == fam]
        honest = select_best(rows, fallback_unstable=True)
        paper_style = paper_style_among(rows)
        per_family[fam] = {"honest": honest, "paper_style": paper_style}
        pref = None
        if protocol == "paper" and table == "trig_table3":
            mean, mx = ref.TRIG_TABLE3[fam]
            pref = ref.PaperResult("trig", fam, None, None, None, mean, mx)
        for sel, r in ((HONEST, honest), (PAPER_STYLE, paper_style)):
            if r is not None:
                add_model_rows(
                    ctx,
                    protocol,
                    table,
                    f"trig p-q-EDMD {fam}",
                    sel,
                    r,
                    tuple(evalsets),
                    pref,
                    note=fit_options(r),
                )
    return oc, per_family


def stage_long_term(
    ctx: Context,
    protocol: str,
    label: str,
    selections: dict[str, dict[str, Any] | None],
    paper: Any = None,
) -> None:
    """Rows for the long (3×) and stability (10×) rollouts of the selected models."""
    for sel, r in selections.items():
        if r is None:
            continue
        add_model_rows(
            ctx,
            protocol,
            "long_term",
            label,
            sel,
            r,
            ("long", "stability"),
            paper,
            paper_eval="long",
            note=fit_options(r),
        )


def run_protocol(
    ctx: Context, protocol: Protocol, data: dict[str, list[Any]], grid: TrigGrid
) -> dict[str, Any]:
    """EDMD, p-q-EDMD, trig p-q-EDMD and long-term rollouts on one protocol's true-state data."""
    from koopman_pendulum.reproduce import paper_reference as ref
    from pendulum_env.datasets import as_tuples

    name = protocol.name
    train, val = as_tuples(data["train"]), as_tuples(data["val"])
    evalsets = {k: as_tuples(data[k]) for k in ("test", "long", "stability")}
    res: dict[str, Any] = {}
    with timed(ctx, f"{name}.edmd"):
        res["edmd"] = stage_edmd(ctx, name, train, evalsets)
    with timed(ctx, f"{name}.pq_edmd"):
        res["pq"] = stage_pq(ctx, name, train, val, evalsets)
    with timed(ctx, f"{name}.trig"):
        res["trig"], res["trig_families"] = stage_trig(ctx, name, train, val, evalsets, grid)
    paper_long = ref.LONG_TERM["simulation"] if name == "paper" else None
    stage_long_term(
        ctx,
        name,
        "trig p-q-EDMD, selected (all families)",
        {HONEST: res["trig"].honest, PAPER_STYLE: res["trig"].paper_style},
        paper_long,
    )
    return res
