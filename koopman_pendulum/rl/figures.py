"""The RL comparison's figure: return on the real env against real env steps, per task."""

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

__all__ = ["plot"]


def plot(task: str, units: list[dict[str, Any]], rows: list[dict[str, Any]], path: Path) -> Path:
    """Return against real env steps for every method of ``task`` (see the module docstring)."""
    plt = agg_pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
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
    ax.set_xlabel("real env steps (training for model-free, excitation data for Koopman)")
    ax.set_ylabel("real-env return (mean over episodes; band/bars: std over seeds)")
    ax.set_title(f"{task}: return on the real env vs real env steps")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # nothing to label when every unit failed
        ax.legend(fontsize=8, loc="best")
    return save_figure(fig, path, dpi=120)
