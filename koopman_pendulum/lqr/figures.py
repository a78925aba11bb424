"""PNG figures of the lqr job's closed-loop evaluations (matplotlib, imported on use, ``Agg``).

Plotting lives with the experiments, not in :mod:`agents`, so that the library imports no
matplotlib. The functions read the results' public attributes only
(:class:`agents.evaluation.RegionOfAttraction`, :class:`agents.evaluation.ClosedLoopResult`) and
save through :func:`koopman_pendulum.reporting.save_figure`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_pendulum.reporting import agg_pyplot, save_figure
from pendulum_env.dynamics import wrap_angle

__all__ = ["plot_success_map", "plot_trajectories"]


def plot_success_map(roa: Any, path: Any, title: str = "") -> Any:
    """Save a :class:`~agents.evaluation.RegionOfAttraction` as a PNG heat map; returns the path."""
    plt = agg_pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.imshow(
        roa.success.astype(float),
        origin="lower",
        aspect="auto",
        extent=roa.extent(),
        cmap="RdYlGn",
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    unit = "m" if roa.axis == "x" else "rad/s"
    ax.set_xlabel("θ0 [rad]")
    ax.set_ylabel(("x0" if roa.axis == "x" else "ω0") + f" [{unit}]")
    ax.set_title(f"{title}\narea {roa.area:.3g}, success {100 * roa.fraction:.0f} %", fontsize=9)
    save_figure(fig, path, dpi=110)
    return path


def plot_trajectories(results: dict[str, Any], path: Any, title: str = "") -> Any:
    """Plot recorded closed loops (:class:`~agents.evaluation.ClosedLoopResult`, same starts) of
    several controllers state by state; returns the path.

    Raises
    ------
    ValueError
        When a result was not recorded (``simulate(..., record=True)``).
    """
    plt = agg_pyplot()
    labels = ["x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]", "u [-]"]
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), sharex=True)
    styles = ["-", "--", ":", "-."]
    for c, (name, res) in enumerate(results.items()):
        if res.states is None or res.inputs is None:
            raise ValueError(f"result {name!r} was not recorded (simulate(..., record=True))")
        t = res.dt * np.arange(res.states.shape[0])
        for i in range(res.states.shape[1]):
            color = f"C{i % 10}"
            lab = name if i == 0 else None
            for j in range(4):
                y = res.states[:, i, j] if j != 2 else wrap_angle(res.states[:, i, j])
                axes[j].plot(t, y, styles[c % 4], color=color, lw=1, label=lab)
            axes[4].plot(t[:-1], res.inputs[:, i], styles[c % 4], color=color, lw=1)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    save_figure(fig, path, dpi=110)
    return path
