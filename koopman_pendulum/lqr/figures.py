"""PNG figures of the lqr job's closed-loop evaluations (matplotlib, imported on use, ``Agg``).

Plotting lives with the experiments, not in :mod:`agents`, so that the library imports no
matplotlib. The functions read the results' public attributes only
(:class:`agents.evaluation.RegionOfAttraction`, :class:`agents.evaluation.ClosedLoopResult`) and
save through :func:`koopman_pendulum.reporting.save_figure`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_pendulum.numbers import fmt
from koopman_pendulum.reporting import agg_pyplot, save_figure
from pendulum_env.dynamics import wrap_angle

__all__ = ["plot_success_map", "plot_trajectories"]


def plot_success_map(roa: Any, path: Any, title: str = "") -> Any:
    """Save a :class:`~agents.evaluation.RegionOfAttraction` as a PNG heat map; returns the path.

    Green cells are starts (θ0 and x0 [m] or ω0 [rad/s], the other states at ``roa.fixed`` or
    zero) from which the controller balanced, red ones where it failed; the title gives the
    success region's area [rad·m or rad²/s] and its share of the grid.
    """
    plt = agg_pyplot()
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(6, 4.2))
    cmap = plt.get_cmap("RdYlGn")
    ax.imshow(
        roa.success.astype(float),
        origin="lower",
        aspect="auto",
        extent=roa.extent(),
        cmap=cmap,
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    x_map = roa.axis == "x"
    second = "cart position x0 [m]" if x_map else "angular velocity ω0 [rad/s]"
    ax.set_xlabel("start angle θ0 from upright [rad]")
    ax.set_ylabel(f"start {second}")
    ax.legend(
        [Patch(color=cmap(1.0)), Patch(color=cmap(0.0))],
        ["balanced", "failed"],
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title="closed loop",
        title_fontsize=8,
    )
    area_unit = "rad·m" if x_map else "rad²/s"
    head = f"{title}: region of attraction" if title else "Region of attraction"
    ax.set_title(
        f"{head}\narea {fmt(roa.area)} {area_unit}, {fmt(100 * roa.fraction, 2)} % of the starts",
        fontsize=9,
    )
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
    from matplotlib.lines import Line2D

    labels = ["x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]", "normalised\ncommand u [-]"]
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
    handles = [
        Line2D([], [], color="k", ls=styles[c % 4], lw=1, label=name)
        for c, name in enumerate(results)
    ]
    axes[0].legend(
        handles=handles,
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title="line style: controller\ncolour: start",
        title_fontsize=8,
    )
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Closed loops of the controllers from the same starts")
    save_figure(fig, path, dpi=110)
    return path
