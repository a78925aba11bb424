"""Figures of the swingup job: the final episode, the learning curve, the recovery sweep (PNG),
the episode (GIF).

matplotlib (``Agg``) and pillow are imported on use; every file goes through
:func:`koopman_pendulum.reporting.atomic_path` (the PNGs by way of its ``save_figure``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.reporting import agg_pyplot, atomic_path, save_figure

__all__ = ["plot_episode", "plot_learning_curve", "plot_recovery", "write_gif"]


def plot_episode(
    episode: Any, dt: float, track_limit: float, margin: float, hold_angle: float, path: Path
) -> Path:
    """x, wrapped θ and u of an :class:`agents.swingup_learning.EpisodeRecord` against t, with
    the track and its MPC constraint, the hold band and the command bounds."""
    plt = agg_pyplot()
    s = episode.true_states
    t = np.arange(len(s)) * dt
    theta = (s[:, 2] + np.pi) % (2 * np.pi) - np.pi
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    axes[0].plot(t, s[:, 0], "C0", label="cart position")
    for sign in (-1, 1):
        first = sign < 0  # one legend entry per line style
        axes[0].axhline(sign * track_limit, color="k", lw=1, label="track end" if first else None)
        axes[0].axhline(
            sign * (track_limit - margin), color="C3", ls="--", lw=1,
            label=f"MPC constraint (track end − {margin:g} m)" if first else None,
        )  # fmt: skip
        axes[2].axhline(
            sign, color="C3", ls="--", lw=1, label="command bounds ±1" if first else None
        )
    axes[1].axhspan(
        -hold_angle, hold_angle, color="C2", alpha=0.15,
        label=f"hold band |θ| < {hold_angle:g} rad (success: held there 5 s)",
    )  # fmt: skip
    axes[0].set_ylabel("x [m]")
    fig.suptitle("final swing-up episode (true states)")
    axes[1].plot(t, theta, "C1", label="pole angle, 0 upright, ±π hanging")
    axes[1].set_ylabel("wrap(θ) [rad]")
    axes[2].step(t[:-1], episode.inputs, "C4", where="post", label="command u")
    axes[2].set_ylabel("u [-] (force = G·u)")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    return save_figure(fig, path, dpi=110)


def plot_learning_curve(history: Sequence[dict[str, Any]], path: Path) -> Path:
    """Largest swing from hanging and episode return of each iteration against real steps."""
    plt = agg_pyplot()
    steps = [h["real_steps"] for h in history]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(steps, [h["max_abs_theta"] for h in history], "o-C0", label="largest swing |θ − π|")
    ax.axhline(np.pi, color="C0", ls=":", lw=1, label="upright (π from hanging)")
    ax.set_xlabel("real env steps (excitation included)")
    ax.set_ylabel("largest swing from hanging [rad]", color="C0")
    ax2 = ax.twinx()
    ax2.plot(steps, [h["episode_return"] for h in history], "s--C1", label="episode return")
    ax2.set_ylabel("episode return [-]", color="C1")
    for h, x in zip(history, steps, strict=True):
        if h["success"]:
            ax.annotate("success", (x, h["max_abs_theta"]), textcoords="offset points",
                        xytext=(-20, -15))  # fmt: skip
    ax.set_title("learned swing-up: one MPC episode per refit")
    lines = ax.get_legend_handles_labels()
    more = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path, dpi=110)


def plot_recovery(recovery: Any, track_limit: float, path: Path) -> Path:
    """Time to catch and largest ``|x|`` against the start angle θ0 of an
    :class:`agents.rest_recovery.RecoveryResult` (failures marked at the time limit)."""
    plt = agg_pyplot()
    th, ok = recovery.thetas, recovery.success
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    axes[0].plot(th[ok], recovery.time_to_catch[ok], "o", color="C2", label="caught and held")
    axes[0].plot(th[~ok], np.full((~ok).sum(), recovery.time_limit), "x", color="C3", ms=9,
                 mew=2, label=f"failed (no {recovery.hold_time:g} s hold)")  # fmt: skip
    axes[0].set_ylabel("time to catch [s]")
    axes[0].set_title(
        f"recovery from rest at x0 = {recovery.x0:g} m: {recovery.n_success} of {th.size}"
    )
    axes[0].legend(loc="upper center", fontsize=8)
    axes[1].plot(th, recovery.max_abs_x, "o-", color="C0", ms=4)
    axes[1].axhline(track_limit, color="k", lw=1)
    axes[1].set_ylabel("max |x| [m]")
    axes[1].set_xlabel("start angle θ0 [rad] (0 upright, ±π hanging)")
    for ax in axes:
        ax.grid(alpha=0.3)
    return save_figure(fig, path, dpi=110)


def write_gif(frames: Sequence[np.ndarray], fps: float, path: Path) -> Path:
    """Animated GIF (pillow) of ``rgb_array`` frames at ``fps`` frames per second, looping."""
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(
            tmp, format="GIF", save_all=True, append_images=images[1:],
            duration=round(1000.0 / fps), loop=0,
        )  # fmt: skip
    return Path(path)
