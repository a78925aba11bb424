r"""Settings of the learned swing-up's MPC derived from the rig's data and interface, not tuned.

Two scales set every setting that depends on the rig:

``swing period T`` [s]
    Measured on the excitation data (:func:`swing_period`): the small-swing period of the rod
    about hanging, from a least-squares fit of the rod's angular acceleration,
    :math:`\dot\omega \approx a \sin\varphi + b\,\omega + c\,u + d\,v + e\,u\cos\varphi`
    (:math:`\varphi = \theta - \pi`), :math:`T = 2\pi/\sqrt{-a}`. No physical parameter is
    read; the fit uses the observations the loop has (through encoders: the Kalman estimates).
``track half-length`` [m]
    The task's interface fact (``track_limit``).

From them (:func:`derived_mpc_options`), each scaled from the settings that were chosen on the
nominal rig (:data:`NOMINAL_PERIOD`, :data:`NOMINAL_TRACK`):

- ``horizon`` = one swing period, in :data:`N_BLOCKS` blocks (``block = round(T / (N_BLOCKS
  dt))``): the MPC sees a whole swing ahead whatever the rod's length, and the QP keeps its size
  (its solve time) on every rig;
- ``margin`` = the same fraction of the track (0.08 m of 0.5 m);
- ``state_weights`` (Bryson's rule on the rig's own scales): ``q_x ∝ 1/x_max²``,
  ``q_v ∝ (T/x_max)²``, ``q_ω ∝ T²``, ``q_θ`` (on ``1 − cos θ``, dimensionless) fixed. On the
  nominal rig they are the nominal settings again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "NOMINAL_MPC_OPTIONS",
    "NOMINAL_PERIOD",
    "NOMINAL_TRACK",
    "N_BLOCKS",
    "derived_mpc_options",
    "swing_period",
]

#: Swing period [s] measured by :func:`swing_period` on the nominal rig's 400 excitation steps
#: (1.18-1.19 s on seeds 0-1; the small-swing formula 2π√(l/g) gives 1.21 s).
NOMINAL_PERIOD = 1.185
#: Track half-length [m] of the nominal rig.
NOMINAL_TRACK = 0.5
#: MPC settings chosen on the nominal rig (the scales above); the derived settings scale them.
NOMINAL_MPC_OPTIONS: dict[str, Any] = {
    "horizon": 120, "block": 5, "margin": 0.08, "state_weights": (3.0, 0.1, 2.0, 0.01),
}  # fmt: skip
#: Decision blocks of the plan: 24 blocks of 5 steps on the nominal rig.
N_BLOCKS = 24


def swing_period(episodes: Sequence[Any], dt: float) -> float | None:
    """Small-swing period [s] of the rod about hanging, from recorded episodes (module
    docstring); ``None`` when the data show no restoring term (``a >= 0``) or too few steps.

    Parameters
    ----------
    episodes : sequence of EpisodeRecord
        ``observations (T+1, 4)`` ``[x, v, θ, ω]`` and ``inputs (T,)``.
    dt : float
        Sampling time [s].
    """
    rows, targets = [], []
    for ep in episodes:
        obs, u = np.asarray(ep.observations, float), np.asarray(ep.inputs, float)
        if u.size < 2:
            continue
        phi = obs[:-1, 2] - np.pi
        rows.append(np.column_stack([np.sin(phi), obs[:-1, 3], u, obs[:-1, 1], np.cos(phi) * u]))
        targets.append((obs[1:, 3] - obs[:-1, 3]) / dt)
    if not rows or sum(len(t) for t in targets) < 20:
        return None
    x, y = np.vstack(rows), np.concatenate(targets)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return None
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    if not coef[0] < 0:
        return None
    return float(2.0 * math.pi / math.sqrt(-coef[0]))


def derived_mpc_options(period: float | None, dt: float, track_limit: float) -> dict[str, Any]:
    """``horizon``, ``block``, ``margin``, ``state_weights`` of
    :class:`agents.constrained_mpc.ConstrainedKoopmanMPC` for a rig of swing period ``period``
    [s] and track half-length ``track_limit`` [m] (module docstring); with ``period=None`` (not
    measurable) the nominal period.

    Raises
    ------
    ValueError
        On a non-positive or non-finite ``dt``, ``track_limit`` or ``period``.
    """
    t = NOMINAL_PERIOD if period is None else float(period)
    for name, value in (("period", t), ("dt", dt), ("track_limit", track_limit)):
        if not (math.isfinite(float(value)) and float(value) > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    block = max(1, round(t / (N_BLOCKS * dt)))
    track_ratio = float(track_limit) / NOMINAL_TRACK
    # x_max scales with the track (the margin is a fixed fraction of it).
    s_x, s_t = track_ratio, t / NOMINAL_PERIOD
    q_x, q_v, q_th, q_w = NOMINAL_MPC_OPTIONS["state_weights"]
    weights = (q_x / s_x**2, q_v * (s_t / s_x) ** 2, q_th, q_w * s_t**2)
    return {
        "horizon": N_BLOCKS * block,
        "block": block,
        "margin": NOMINAL_MPC_OPTIONS["margin"] * track_ratio,
        "state_weights": tuple(float(w) for w in weights),
    }
