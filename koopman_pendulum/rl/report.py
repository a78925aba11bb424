"""Aggregation of the RL units over seeds, and the ``results.md`` tables."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from koopman_pendulum.numbers import fmt
from koopman_pendulum.reporting import markdown_table
from koopman_pendulum.rl.config import METHODS, REFERENCE_METHODS, TASKS, Budget

__all__ = ["HEADER", "MODEL_HEADER", "cell", "interval", "markdown", "mean_std", "summarize"]

#: Columns of the results tables (one table per task).
HEADER: tuple[str, ...] = (
    "method",
    "N",
    "real steps [steps]",
    "return IQM [95 % CI]",
    "return mean ± std",
    "success [%]",
    "real steps to 95 % (IQM [95 % CI])",
    "best checkpoint",
    "levelled off",
    "runs",
    "wall time [s]",
    "notes",
)
#: Columns of the model tables (rows of methods that use a model or were stress-tested).
MODEL_HEADER: tuple[str, ...] = (
    "method",
    "N",
    "model",
    "model ε",
    "open-loop H50",
    "H100",
    "stress return",
    "stress success [%]",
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
                    f"{m.get('family')} p={fmt(m.get('p'))} q={fmt(m.get('q'))} "
                    f"d={m.get('n_final')}"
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


def _unreached(v: Any) -> bool:
    """Steps that never reached a target: ``inf`` in memory, ``None`` (null) from JSON."""
    return v is None or (isinstance(v, float) and math.isinf(v))


def _steps(v: Any) -> str:
    """Real steps, or "not reached"."""
    return "not reached" if _unreached(v) else cell(v, ".0f")


def _levelled(counts: Any) -> str:
    """``k/n`` runs levelled off, or "–" when no run has a learning curve."""
    return f"{counts[0]}/{counts[1]}" if counts and counts[1] else "–"


def interval(point: Any, ci: Any, fmt: Any = cell) -> str:
    """``point [low, high]`` with ``fmt`` for each number ("–" when there is no point)."""
    if point is None or (isinstance(point, float) and math.isnan(point)):
        return "–"
    if isinstance(point, float) and math.isinf(point):
        return fmt(point)
    low, high = ci if ci is not None else (None, None)
    return f"{fmt(point)} [{fmt(low)}, {fmt(high)}]"


def _ratio_line(route: str, res: dict[str, Any]) -> str:
    """One Koopman route's step ratio, with its interval and what it shows."""
    if "error" in res:
        return f"- `{route}`: – ({res['error']})"
    koop, free = res["koopman"], res["model_free"]

    def reached(side: dict[str, Any]) -> str:
        steps = _steps(side["steps"])
        return f"{side['method']}: {steps}{'' if _unreached(side['steps']) else ' real steps'}"

    head = (
        f"- `{route}` ({reached(koop)}, {koop['censored']:.0%} of seeds not reaching) / best "
        f"model-free ({reached(free)}, {free['censored']:.0%} not reaching): "
    )
    if _unreached(koop["steps"]):
        return head + "no ratio, the Koopman route does not reach the target."
    if _unreached(free["steps"]):
        bound = res.get("ratio_upper_bound")
        shown = "fewer real steps shown" if bound is not None and bound < 1 else "nothing shown"
        return (
            head + f"the model-free runs do not reach it within {free['max_real_steps']:.0f} real "
            f"steps, so the ratio is < **{cell(bound, '.3g')}**: {shown}."
        )
    low, high = (math.nan if v is None else v for v in res["ratio_ci"])  # null from JSON
    if high < 1.0:
        verdict = "fewer real steps, the interval excludes 1"
    elif low > 1.0:
        verdict = "more real steps, the interval excludes 1"
    else:
        verdict = "the interval includes 1, no difference shown"
    return (
        head
        + f"ratio **{cell(res['ratio'], '.3g')}** [{cell(low, '.3g')}, {cell(high, '.3g')}]: "
        + f"{verdict}."
    )


def _ratio_lines(
    ratios: dict[str, dict[str, Any]], what: str = "95 % of the task's best"
) -> list[str]:
    """The step ratios of a task's Koopman routes, under one sentence naming the target."""
    return [
        f"Real steps to a return of {_target(ratios):.0f} ({what}), IQM over "
        "seeds, Koopman route / best model-free method, 95 % bootstrap interval over seeds:",
        "",
        *(_ratio_line(route, res) for route, res in ratios.items()),
    ]


def _target(ratios: dict[str, dict[str, Any]]) -> float:
    """The target return of a task's ratio results (NaN if none was computed)."""
    return next((r["target"] for r in ratios.values() if "target" in r), math.nan)


def markdown(
    rows: list[dict[str, Any]],
    budget: Budget,
    ratios: dict[str, dict[str, dict[str, Any]]] | None = None,
    reference_ratios: dict[str, dict[str, dict[str, Any]]] | None = None,
) -> str:
    """The results tables (one per task, then its model table and step ratios: to 95 % of the
    best return, and to the classical reference's return) as markdown."""
    lines = [
        "# RL vs Koopman surrogate vs LQR on the cart-pendulum",
        "",
        f"Seeds {list(budget.seeds)}; {budget.eval_episodes} real-env evaluation episodes per "
        f"checkpoint (seed {budget.eval_seed}); return = sum of rewards over the 10 s episode "
        "(balance: 1 per step alive, max 1000; swing-up: ½(1+cos θ) − ¼(x/0.5)² per step). "
        "Return and success: final policy, per seed the mean over its evaluation episodes; IQM: "
        "interquartile mean over seeds with its 95 % stratified-bootstrap interval (rliable's "
        "estimator); mean ± std across seeds (± is 0 with one seed and for seedless methods). "
        "Real steps to 95 %: real env steps at the first checkpoint whose return reaches 95 % "
        "of the task's best return (any method), IQM over seeds (not reached: more than a "
        "quarter of the seeds never got there). Best checkpoint: the best real-env evaluation "
        "during training (optimistic, it selects on the evaluation). Levelled off: runs whose "
        "best return rose by at most 5 % of the task's best in the last quarter of training. "
        "Real steps: env steps on the real plant (training for model-free, excitation data for "
        "Koopman, the learned swing-up's every step for koopman_mpc (swing-up) and its model's "
        "koopman_swing_*, none for LQR / energy swing-up). Wall time: per seed, training + "
        "checkpoint evaluations. Model ε: validation open-loop error of the selected model "
        "(0.25 s windows); open-loop H50/H100: mean |s − ŝ| of the model along the agent's real "
        "closed loop over 0.5 s / 1 s (– = diverged).",
        "",
    ]
    for task in TASKS:
        trows = [r for r in rows if r["task"] == task]
        if not trows:
            continue
        main, models = [], []
        for r in trows:
            notes = "; ".join(sorted(set(r["errors"])))[:200].replace("|", "/")
            success, stress = r["success_rate"], r.get("stress_success_rate")
            main.append(
                [
                    r["method"],
                    str(r["n_real"] or ""),
                    cell(r["real_steps"], ".0f"),
                    interval(r.get("iqm"), r.get("iqm_ci")),
                    f"{cell(r['return_mean'])} ± {cell(r['return_std'])}",
                    cell(None if success != success else 100 * success, ".0f"),
                    interval(r.get("steps_to_95"), r.get("steps_to_95_ci"), _steps),
                    cell(r["best_checkpoint_return"]),
                    _levelled(r.get("levelled_off")),
                    str(r.get("n_runs", len(r["seeds"]) or 1)),
                    cell(r["wall_time"], ".0f"),
                    notes,
                ]
            )
            if r.get("model_basis") or r.get("stress_return") is not None:
                models.append(
                    [
                        r["method"],
                        str(r["n_real"] or ""),
                        ", ".join(r.get("model_basis", [])),
                        cell(r.get("model_val_error"), ".3g"),
                        cell(r.get("open_loop_H50"), ".3g"),
                        cell(r.get("open_loop_H100"), ".3g"),
                        cell(r.get("stress_return")),
                        cell(None if stress is None else 100 * stress, ".0f"),
                    ]
                )
        lines += [f"## {task}", "", markdown_table(HEADER, main), ""]
        if models:
            lines += [f"### {task}: models", "", markdown_table(MODEL_HEADER, models), ""]
        if ratios and ratios.get(task):
            lines += [f"### {task}: real-step ratio", "", *_ratio_lines(ratios[task]), ""]
        if reference_ratios and reference_ratios.get(task):
            what = f"that of the classical reference, {REFERENCE_METHODS[task]}"
            lines += [f"### {task}: real-step ratio to the classical reference", ""]
            lines += [*_ratio_lines(reference_ratios[task], what), ""]
    return "\n".join(lines)
