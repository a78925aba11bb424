"""Figures of the paper reproduction (in the spirit of the paper's Figures 2-5, 7, 8 and 9).

Every function writes one PNG with matplotlib's Agg backend and returns its path. Inputs are plain
arrays: states ``(T+1, 4)`` as ``[x, v, θ, ω]``, inputs ``(T, 1)``, ``dt`` in seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from koopman_pendulum.reporting import agg_pyplot, save_figure

__all__ = [
    "INPUT_LABEL",
    "STATE_LABELS",
    "plot_eigenvalues",
    "plot_kalman",
    "plot_predictions",
    "plot_rollouts",
]

STATE_LABELS: tuple[str, ...] = ("x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]")
INPUT_LABEL = "normalised\ncommand u [-]"
DPI = 110
# Line styles of the paper's figures: truth solid, EDMD dash-dotted, p-q-EDMD dashed.
_STYLES = ("-.", "--", ":", (0, (5, 1, 1, 1)), (0, (1, 1)))


def plot_rollouts(
    rollouts: Sequence[tuple[ArrayLike, ArrayLike, float]],
    path: str | Path,
    *,
    labels: Sequence[str] | None = None,
    title: str = "Excited rollouts from hanging at rest",
) -> Path:
    """States and inputs of several rollouts, one panel per state plus the input (Figure 2).

    Parameters
    ----------
    rollouts : sequence of (states, inputs, dt)
    path : str or Path
        Output PNG.
    labels : sequence of str, optional
        Legend entry per rollout.
    title : str
    """
    plt = agg_pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for i, (states, inputs, dt) in enumerate(rollouts):
        s = np.asarray(states)
        u = np.asarray(inputs).reshape(len(s) - 1, -1)
        t = dt * np.arange(len(s))
        label = labels[i] if labels is not None else None
        for j in range(4):
            axes[j].plot(t, s[:, j], lw=1, label=label)
        axes[4].step(t[:-1], u[:, 0], where="post", lw=1)
    for ax, lab in zip(axes, (*STATE_LABELS, INPUT_LABEL), strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    if labels is not None and len(labels) <= 12:
        axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="rollout")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return save_figure(fig, path, dpi=DPI)


def plot_predictions(
    truths: Sequence[ArrayLike],
    predictions: Mapping[str, Sequence[ArrayLike]],
    dt: float,
    path: str | Path,
    *,
    title: str = "Test rollouts",
    truth_label: str = "true",
    ylim_factor: float = 3.0,
) -> Path:
    """True rollouts against model predictions, one panel per state (Figures 3-5, 8, 9).

    Parameters
    ----------
    truths : sequence of ndarray (T_i+1, 4)
        Reference rollouts (drawn solid, one colour each).
    predictions : dict of name to sequence of ndarray (T_i+1, 4)
        Open-loop predictions of each model for each rollout (one line style per model).
    dt : float
    path : str or Path
    title, truth_label : str
    ylim_factor : float
        A diverging prediction would flatten the plot: the y axis is limited to the truth's range
        widened by this factor (a diverging line leaves the panel).
    """
    plt = agg_pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, truth in enumerate(truths):
        x = np.asarray(truth)
        t = dt * np.arange(len(x))
        c = colors[i % len(colors)]
        for j in range(4):
            axes[j].plot(t, x[:, j], "-", color=c, lw=1.4, label=truth_label if i == 0 else None)
        for k, (name, preds) in enumerate(predictions.items()):
            xh = np.asarray(preds[i])
            for j in range(4):
                axes[j].plot(
                    t[: len(xh)],
                    xh[:, j],
                    linestyle=_STYLES[k % len(_STYLES)],
                    color=c,
                    lw=1.0,
                    alpha=0.9,
                    label=name if i == 0 else None,
                )
    _legend_styles_and_colours(axes[0], truth_label, list(predictions), len(truths), colors)
    all_true = np.concatenate([np.asarray(x) for x in truths], axis=0)
    lo, hi = all_true.min(axis=0), all_true.max(axis=0)
    pad = 0.5 * (ylim_factor - 1.0) * np.maximum(hi - lo, 1e-6)
    for j, ax in enumerate(axes):
        ax.set_ylabel(STATE_LABELS[j])
        ax.set_ylim(lo[j] - pad[j], hi[j] + pad[j])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return save_figure(fig, path, dpi=DPI)


def plot_kalman(
    true_states: ArrayLike,
    measurements: ArrayLike,
    estimates: ArrayLike,
    dt: float,
    path: str | Path,
    *,
    title: str = "Encoder readings and Kalman estimates (one measured rollout)",
) -> Path:
    """True states, encoder readings ``[x, θ]`` and the Kalman estimates (Figure 7)."""
    plt = agg_pyplot()
    s = np.asarray(true_states)
    y = np.asarray(measurements)
    e = np.asarray(estimates)
    t = dt * np.arange(len(s))
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for j in range(4):
        axes[j].plot(t, s[:, j], "-", color="C0", lw=1.4, label="true")
        if j in (0, 2):
            axes[j].plot(t, y[:, j // 2], ".", color="C1", ms=2, alpha=0.5, label="encoder reading")
        axes[j].plot(t, e[:, j], "--", color="C2", lw=1.0, label="Kalman estimate")
        axes[j].set_ylabel(STATE_LABELS[j])
        axes[j].grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), markerscale=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return save_figure(fig, path, dpi=DPI)


def _legend_styles_and_colours(
    ax: object, truth_label: str, models: list[str], n_rollouts: int, colors: list[str]
) -> None:
    """A legend beside ``ax`` that names what line style (truth or model) and colour (rollout)
    mean; the plotted lines carry a colour per rollout, so their own labels would mislead."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", ls="-", lw=1.4, label=truth_label)]
    handles += [
        Line2D([], [], color="k", ls=_STYLES[k % len(_STYLES)], lw=1.0, label=name)
        for k, name in enumerate(models)
    ]
    if n_rollouts > 1:
        handles += [
            Line2D([], [], color=colors[i % len(colors)], lw=3, label=f"rollout {i}")
            for i in range(min(n_rollouts, 8))
        ]
    ax.legend(
        handles=handles,
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title="style: model, colour: rollout" if n_rollouts > 1 else None,
        title_fontsize=8,
    )


def plot_eigenvalues(
    eigenvalues: Mapping[str, ArrayLike],
    path: str | Path,
    *,
    title: str = "Eigenvalues of the selected models (constant mode removed)",
) -> Path:
    """Eigenvalues of several lifted models against the unit circle."""
    plt = agg_pyplot()
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(11, 5.2))
    phi = np.linspace(0, 2 * np.pi, 400)
    markers = ("o", "x", "+", "s", "^", "v", "d")
    for a in (ax, axz):
        a.plot(np.cos(phi), np.sin(phi), "k-", lw=0.8, label="unit circle")
        a.axhline(0, color="0.7", lw=0.5)
        a.axvline(0, color="0.7", lw=0.5)
        a.set_xlabel("Re λ (per step of dt)")
        a.set_ylabel("Im λ (per step of dt)")
        a.grid(alpha=0.3)
    for k, (name, lam) in enumerate(eigenvalues.items()):
        lam = np.asarray(lam, dtype=complex)
        rho = float(np.max(np.abs(lam))) if lam.size else float("nan")
        for a in (ax, axz):
            a.plot(
                lam.real,
                lam.imag,
                markers[k % len(markers)],
                ms=5,
                mfc="none",
                label=f"{name} (ρ = {rho:.4f})" if a is ax else None,
            )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("all eigenvalues")
    axz.set_xlim(0.85, 1.1)
    axz.set_ylim(-0.15, 0.15)
    axz.set_title("zoom near λ = 1")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=2)
    fig.suptitle(title)
    return save_figure(fig, path, dpi=DPI)
