"""The demo's outputs: one printed line per rollout and the figure of all rollouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from koopman_pendulum.reporting import agg_pyplot, save_figure

__all__ = ["HEADER", "plot", "summary_line"]

#: Header of the printed table.
HEADER = f"{'rollout':>7} {'samples':>7} {'max|x| m':>9} {'θ range rad':>16} {'max|u|':>7}"
LABELS = ("x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]", "u [-] (force G·u)")


def summary_line(i: int, states: np.ndarray, inputs: np.ndarray) -> str:
    """Rollout ``i``: samples, largest |x| [m], θ range [rad], largest |u|."""
    lo, hi = states[:, 2].min(), states[:, 2].max()
    return (
        f"{i:>7} {len(inputs):>7} {np.abs(states[:, 0]).max():>9.3f} "
        f"{lo:>7.3f}..{hi:<7.3f} {np.abs(inputs).max():>7.3f}"
    )


def plot(rollouts: list[tuple[np.ndarray, np.ndarray, float]], path: Path) -> Path:
    """States and input of every rollout against time, one panel each; returns ``path``."""
    plt = agg_pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), sharex=True)
    for i, (states, inputs, dt) in enumerate(rollouts):
        t = dt * np.arange(len(states))
        for j in range(4):
            axes[j].plot(t, states[:, j], lw=1, label=f"rollout {i}")
        axes[4].step(t[:-1], inputs, where="post", lw=1)
    axes[0].legend(loc="upper left", fontsize=8, ncol=min(len(rollouts), 5))
    for ax, label in zip(axes, LABELS, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Sinusoidally excited rollouts from hanging at rest")
    return save_figure(fig, path, dpi=120)
