"""The RL comparison's figures, per task: return on the real env against real env steps
(:func:`plot`), the performance profiles of the final returns (:func:`plot_profiles`), and how
the model-free agents fail while they learn (:func:`plot_failures`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.reporting import agg_pyplot, save_figure
from koopman_pendulum.rl.config import (
    ALGORITHMS,
    KOOPMAN_METHODS,
    METHODS,
    SEEDLESS_METHODS,
    SURROGATE_METHODS,
)

__all__ = ["BAND_LABEL", "plot", "plot_failures", "plot_profiles"]

#: Legend entry of the performance profiles' shaded intervals.
BAND_LABEL = "shaded: 95 % CI (stratified bootstrap over seeds)"


def plot(task: str, units: list[dict[str, Any]], rows: list[dict[str, Any]], path: Path) -> Path:
    """Return against real env steps for every method of ``task`` (see the module docstring)."""
    plt = agg_pyplot()
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(10.5, 5))
    colors = {m: f"C{i}" for i, m in enumerate(METHODS)}
    for algo in ALGORITHMS:  # model-free learning curves, mean ± std over seeds on the eval grid
        curves = [
            u["curve"]
            for u in units
            if u["task"] == task and u["method"] == algo and u.get("curve")
        ]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        x = np.array([[c[i]["real_steps"] for i in range(n)] for c in curves]).mean(axis=0)
        y = np.array([[c[i]["mean_return"] for i in range(n)] for c in curves])
        ax.plot(x, y.mean(axis=0), "-o", ms=3, color=colors[algo], label=f"{algo.upper()} (real)")
        ax.fill_between(
            x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), color=colors[algo], alpha=0.2
        )
    for r in rows:
        if r["task"] != task or not math.isfinite(r["return_mean"]):
            continue
        m = r["method"]
        if m in SEEDLESS_METHODS:
            ax.axhline(r["return_mean"], color=colors[m], ls="--", label=m.replace("_", " "))
    for m in KOOPMAN_METHODS:
        pts = [
            r
            for r in rows
            if r["task"] == task and r["method"] == m and math.isfinite(r["return_mean"])
        ]
        if pts:
            ax.errorbar(
                [r["real_steps"] for r in pts],
                [r["return_mean"] for r in pts],
                yerr=[r["return_std"] for r in pts],
                fmt="s-." if m in SURROGATE_METHODS else "D:",
                color=colors[m],
                capsize=3,
                label=m.replace("_", " ") + " (vs data N)",
            )
    ax.set_xscale("symlog", linthresh=100)
    ax.set_xlabel(
        "real env interactions [steps] (training for model-free, the model's data for Koopman)"
    )
    ax.set_ylabel("real-env return (sum of rewards, mean over episodes)")
    ax.set_title(f"{task}: return on the real env against real env steps")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # nothing to label when every unit failed
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Patch(color="0.5", alpha=0.2))
        labels.append("band / error bars: ± 1 std over seeds")
        ax.legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return save_figure(fig, path, dpi=120)


def plot_profiles(task: str, units: list[dict[str, Any]], path: Path, *, seed: int = 0) -> Path:
    """Performance profiles of ``task``: the fraction of runs whose final real-env return
    exceeds τ, against τ, per (method, N), with 95 % stratified-bootstrap bands (rliable's
    ``plot_performance_profiles``; :func:`koopman_pendulum.rl.statistics.performance_profiles`).

    A curve that stays high further to the right is better; a step is one run.
    """
    from koopman_pendulum.rl.statistics import group_units, performance_profiles

    plt = agg_pyplot()
    from matplotlib.patches import Patch

    groups = {k: us for k, us in group_units(units).items() if k[0] == task}
    scores = {
        m if n is None else f"{m} N={n}": [u["final"]["mean_return"] for u in us]
        for (_, m, n), us in sorted(
            groups.items(), key=lambda kv: (METHODS.index(kv[0][1]), kv[0][2] or 0)
        )
    }
    fig, ax = plt.subplots(figsize=(10.5, 5))
    if scores:
        values = np.concatenate([np.asarray(v, dtype=float) for v in scores.values()])
        lo, hi = float(np.min(values)), float(np.max(values))
        taus = np.linspace(min(lo, 0.0), hi + 1e-9 + 0.02 * abs(hi), 201)
        profiles = performance_profiles(scores, taus, seed=seed)
        for k, (label, prof) in enumerate(profiles.items()):
            color = f"C{k % 10}"
            ls = "-" if k < 10 else "--"
            ax.plot(prof["tau"], prof["profile"], ls, color=color, label=label, lw=1.5)
            ax.fill_between(prof["tau"], prof["low"], prof["high"], color=color, alpha=0.12)
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Patch(color="0.5", alpha=0.25))
        labels.append(BAND_LABEL)
        ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_xlabel("final real-env return τ (sum of rewards)")
    ax.set_ylabel("fraction of runs with return > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{task}: performance profiles of the final return, per method and data N")
    ax.grid(alpha=0.3)
    return save_figure(fig, path, dpi=120)


#: Panels of :func:`plot_failures`: checkpoint key, axis label.
FAILURE_PANELS: tuple[tuple[str, str], ...] = (
    ("mean_return", "real-env return\n(sum of rewards)"),
    ("track_terminations", "fraction of episodes\nended at the track end"),
    ("upright_fraction", "fraction of time within\n0.2 rad of upright"),
    ("closest_to_upright", "closest approach\nto upright [rad]"),
)


def plot_failures(task: str, units: list[dict[str, Any]], path: Path) -> Path | None:
    """Why the model-free agents fail on ``task``: per checkpoint of their training on the real
    env, the return, the fraction of evaluation episodes that ended at the track end, the
    fraction of time the rod spent near upright and its closest approach (means over seeds;
    thin lines: seeds). ``None`` (no file) when no unit recorded these (older units)."""
    curves = {
        algo: [
            u["curve"]
            for u in units
            if u["task"] == task
            and u["method"] == algo
            and u.get("curve")
            and "track_terminations" in u["curve"][-1]
        ]
        for algo in ALGORITHMS
    }
    if not any(curves.values()):
        return None
    plt = agg_pyplot()
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(len(FAILURE_PANELS), 1, figsize=(10, 9), sharex=True)
    for k, algo in enumerate(ALGORITHMS):
        for i, (key, label) in enumerate(FAILURE_PANELS):
            ax = axes[i]
            ys = []
            for c in curves[algo]:
                x = [r["real_steps"] for r in c]
                y = [math.nan if r.get(key) is None else r[key] for r in c]
                ax.plot(x, y, color=f"C{k}", lw=0.6, alpha=0.35)
                ys.append((x, y))
            if ys:
                n = min(len(y) for _, y in ys)
                mean = np.nanmean([y[:n] for _, y in ys], axis=0)
                ax.plot(ys[0][0][:n], mean, "-o", ms=3, color=f"C{k}", label=algo.upper())
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Line2D([], [], color="0.4", lw=0.6, alpha=0.6))
    labels.append("thin lines: single seeds")
    axes[0].legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xlabel("real env interactions of training [steps]")
    axes[0].set_title(
        f"{task}: how the model-free agents fail (deterministic evaluations, mean over seeds)"
    )
    return save_figure(fig, path, dpi=120)
