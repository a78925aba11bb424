"""Aggregation of the RL units over seeds, and the ``results.md`` tables."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from koopman_pendulum.reporting import markdown_table
from koopman_pendulum.rl.config import METHODS, TASKS, Budget

__all__ = ["HEADER", "cell", "markdown", "mean_std", "summarize"]

#: Columns of the results tables (one table per task).
HEADER: tuple[str, ...] = (
    "method",
    "N",
    "real steps",
    "return (mean ± std across seeds)",
    "success",
    "best checkpoint",
    "wall time [s]",
    "model",
    "model ε",
    "open-loop H50",
    "H100",
    "stress return",
    "stress success",
    "notes",
)


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and std of the non-None values (NaN, NaN if there are none)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std())


def summarize(units: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (task, method, N), aggregated over seeds."""
    groups: dict[tuple[str, str, Any], list[dict[str, Any]]] = {}
    for u in units:
        groups.setdefault((u["task"], u["method"], u.get("n_real")), []).append(u)
    rows = []
    for (task, method, n_real), us in groups.items():
        ok = [u for u in us if "final" in u]
        ret = mean_std([u["final"]["mean_return"] for u in ok])
        succ = mean_std([u["final"]["success_rate"] for u in ok])
        row = {
            "task": task,
            "method": method,
            "n_real": n_real,
            "seeds": sorted(u["seed"] for u in us if u["seed"] is not None),
            "real_steps": mean_std([u.get("real_steps") for u in us])[0],
            "return_mean": ret[0],
            "return_std": ret[1],
            "success_rate": succ[0],
            "best_checkpoint_return": mean_std(
                [max(r["mean_return"] for r in u["curve"]) for u in ok if u.get("curve")]
            )[0],
            "wall_time": mean_std([u.get("wall_time") for u in us])[0],
            "errors": [u["error"] for u in us if u.get("error")],
        }
        models = [u["model"] for u in us if u.get("model")]
        if models:
            row["model_val_error"] = mean_std([m.get("val_mean_abs") for m in models])[0]
            row["model_basis"] = sorted(
                {
                    f"{m.get('family')} p={m.get('p')} q={m.get('q')} d={m.get('n_final')}"
                    for m in models
                }
            )
        loops = [u["open_loop"] for u in us if u.get("open_loop")]
        if loops:
            row["open_loop_H50"] = mean_std([o.get("H50") for o in loops])[0]
            row["open_loop_H100"] = mean_std([o.get("H100") for o in loops])[0]
        stress = [u["stress"] for u in us if u.get("stress")]
        if stress:
            row["stress_return"] = mean_std([s["mean_return"] for s in stress])[0]
            row["stress_success_rate"] = mean_std([s["success_rate"] for s in stress])[0]
        rows.append(row)
    order = {m: i for i, m in enumerate(METHODS)}
    rows.sort(key=lambda r: (TASKS.index(r["task"]), order[r["method"]], r["n_real"] or 0))
    return rows


def cell(v: Any, spec: str = ".1f") -> str:
    """``format(v, spec)``, or "–" for None and non-finite numbers."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def markdown(rows: list[dict[str, Any]], budget: Budget) -> str:
    """The results table (one per task) as markdown."""
    lines = [
        "# RL vs Koopman surrogate vs LQR on the cart-pendulum",
        "",
        f"Seeds {list(budget.seeds)}; {budget.eval_episodes} real-env evaluation episodes per "
        f"checkpoint (seed {budget.eval_seed}); return = sum of rewards over the 10 s episode "
        "(balance: 1 per step alive, max 1000; swing-up: ½(1+cos θ) − ¼(x/0.5)² per step). "
        "Return and success: final policy, mean ± std across seeds of each seed's mean over "
        "its evaluation episodes (± is 0 with one seed and for seedless methods); best "
        "checkpoint: the best real-env evaluation during training (optimistic, it selects on "
        "the evaluation). "
        "Real steps: env steps on the real plant (training for model-free, excitation data for "
        "Koopman, none for LQR / energy swing-up). Wall time: per seed, training + checkpoint "
        "evaluations. Model ε: validation open-loop error of the selected model (0.25 s windows); "
        "open-loop H50/H100: mean |s − ŝ| of the model along the agent's real closed loop over "
        "0.5 s / 1 s (– = diverged).",
        "",
    ]
    for task in TASKS:
        trows = [r for r in rows if r["task"] == task]
        if not trows:
            continue
        cells_of_rows = []
        for r in trows:
            notes = "; ".join(sorted(set(r["errors"])))[:200].replace("|", "/")
            success, stress = r["success_rate"], r.get("stress_success_rate")
            cells = [
                r["method"],
                str(r["n_real"] or ""),
                cell(r["real_steps"], ".0f"),
                f"{cell(r['return_mean'])} ± {cell(r['return_std'])}",
                cell(None if success != success else 100 * success, ".0f") + "%",
                cell(r["best_checkpoint_return"]),
                cell(r["wall_time"], ".0f"),
                ", ".join(r.get("model_basis", [])),
                cell(r.get("model_val_error"), ".3g"),
                cell(r.get("open_loop_H50"), ".3g"),
                cell(r.get("open_loop_H100"), ".3g"),
                cell(r.get("stress_return")),
                cell(None if stress is None else 100 * stress, ".0f"),
                notes,
            ]
            cells_of_rows.append(cells)
        lines += [f"## {task}", "", markdown_table(HEADER, cells_of_rows), ""]
    return "\n".join(lines)
