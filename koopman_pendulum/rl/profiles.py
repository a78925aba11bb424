"""Figures of the RL statistics: performance profiles and IQM intervals per method.

:func:`plot_profiles` draws, per task, the fraction of runs whose final real-env return exceeds
τ against τ (rliable's score distribution) with its 95 % bootstrap band, one line per
(method, N); :func:`plot_iqm` draws each summary row's IQM with its interval. Both use
:mod:`koopman_pendulum.rl.statistics` and write atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.reporting import agg_pyplot, save_figure
from koopman_pendulum.rl.statistics import group_units, performance_profiles

__all__ = ["label_of", "plot_iqm", "plot_profiles", "task_profiles"]


def label_of(method: str, n_real: int | None) -> str:
    """``method`` or ``method N=<n>`` (the figures' and tables' label of a row)."""
    return method if n_real is None else f"{method} N={n_real}"


def task_profiles(
    units: list[dict[str, Any]], task: str, taus: Any = None, *, reps: int = 2000, seed: int = 0
) -> dict[str, dict[str, list[float]]]:
    """Performance profiles of ``task``'s (method, N) groups (final mean returns per run)."""
    scores = {
        label_of(m, n): [u["final"]["mean_return"] for u in us]
        for (t, m, n), us in group_units(units).items()
        if t == task
    }
    if taus is None:
        hi = max((max(v) for v in scores.values()), default=1.0)
        taus = np.linspace(0.0, max(hi, 1.0), 101)
    return performance_profiles(scores, taus, reps=reps, seed=seed)


def plot_profiles(units: list[dict[str, Any]], task: str, path: Path, **kwargs: Any) -> Path:
    """Performance-profile figure of ``task`` (keywords: :func:`task_profiles`)."""
    plt = agg_pyplot()
    from matplotlib.patches import Patch

    from koopman_pendulum.rl.figures import BAND_LABEL

    profiles = task_profiles(units, task, **kwargs)
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    for i, (label, p) in enumerate(profiles.items()):
        ax.plot(p["tau"], p["profile"], color=f"C{i % 10}", label=label)
        ax.fill_between(p["tau"], p["low"], p["high"], color=f"C{i % 10}", alpha=0.15)
    ax.set_xlabel("final real-env return τ (sum of rewards)")
    ax.set_ylabel("fraction of runs with return > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{task}: performance profiles of the final return, per method and data N")
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Patch(color="0.5", alpha=0.25))
    labels.append(BAND_LABEL)
    ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    return save_figure(fig, path, dpi=120)


def plot_iqm(rows: list[dict[str, Any]], task: str, path: Path) -> Path:
    """IQM of the final return with its 95 % interval, one bar per summary row of ``task``
    (rows after :func:`koopman_pendulum.rl.statistics.add_statistics`)."""
    plt = agg_pyplot()
    trows = [r for r in rows if r["task"] == task and r.get("iqm") == r.get("iqm")]
    fig, ax = plt.subplots(figsize=(7, 0.4 * len(trows) + 1.6))
    for i, r in enumerate(trows):
        lo, hi = r["iqm_ci"]
        ax.plot(
            [lo, hi],
            [i, i],
            color="C0",
            lw=6,
            alpha=0.4,
            solid_capstyle="butt",
            label="95 % CI (stratified bootstrap over seeds)" if i == 0 else None,
        )
        ax.plot([r["iqm"]], [i], "k|", ms=12, label="IQM over seeds" if i == 0 else None)
    ax.set_yticks(range(len(trows)), [label_of(r["method"], r.get("n_real")) for r in trows])
    ax.set_ylabel("method (data N)")
    ax.set_xlabel("IQM of the final real-env return (sum of rewards)")
    ax.set_title(f"{task}: interquartile mean of the final return with its 95 % CI")
    if trows:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="x", alpha=0.3)
    return save_figure(fig, path, dpi=120)
