"""Prediction errors: the paper's ε (mean absolute) and ε_M (max absolute), per state, angle-aware.

For true states :math:`x` and predictions :math:`\\hat x` of shape ``(..., n)`` (all samples of all
test rollouts),

.. math::

    \\varepsilon = \\frac{1}{N n} \\sum_{i, j} |x_{ij} - \\hat x_{ij}|, \\qquad
    \\varepsilon_M = \\max_{i, j} |x_{ij} - \\hat x_{ij}|.

For the states listed in ``angle_states`` the difference is wrapped to :math:`(-\\pi, \\pi]` before
taking its absolute value, so that an angle recovered with ``atan2`` is not charged ``2π``.

Examples
--------
>>> import numpy as np
>>> from koopman_models.predict.metrics import trajectory_errors
>>> e = trajectory_errors(np.zeros((3, 2)), np.array([[0.0, 1.0], [0.0, -1.0], [0.5, 0.0]]))
>>> float(e["mean_abs"]), float(e["max_abs"])
(0.4166666666666667, 1.0)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["angle_difference", "trajectory_errors"]


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return ``a - b`` wrapped to :math:`(-\\pi, \\pi]` (difference modulo 2π)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    w = np.mod(d + np.pi, 2.0 * np.pi) - np.pi  # in [-π, π)
    return np.where(w == -np.pi, np.pi, w)


def trajectory_errors(
    x_true: np.ndarray, x_pred: np.ndarray, angle_states: Sequence[int] = ()
) -> dict[str, float | np.ndarray]:
    """Errors between true and predicted states.

    Parameters
    ----------
    x_true, x_pred : array_like, shape (..., n)
        Same shape; every leading axis counts as samples.
    angle_states : sequence of int
        State columns compared modulo 2π.

    Returns
    -------
    dict
        ``"mean_abs"`` (ε), ``"max_abs"`` (ε_M), ``"rmse"`` (over all entries) as floats;
        ``"per_state_mean"``, ``"per_state_max"``, ``"per_state_rmse"`` as ``(n,)`` arrays;
        ``"n_samples"`` (number of compared states) and ``"finite"`` (whether every prediction is
        finite). Non-finite predictions give ``inf``/``nan`` errors rather than an exception: a
        diverging model is scored, not refused.
    """
    xt = np.asarray(x_true, dtype=float)
    xp = np.asarray(x_pred, dtype=float)
    if xt.shape != xp.shape:
        raise ValueError(f"x_true has shape {xt.shape} but x_pred has shape {xp.shape}")
    if xt.ndim == 0:
        raise ValueError("x_true and x_pred must have at least one axis")
    if xt.ndim == 1:
        xt, xp = xt[:, None], xp[:, None]
    n = xt.shape[-1]
    xt = xt.reshape(-1, n)
    xp = xp.reshape(-1, n)
    if xt.shape[0] == 0:
        raise ValueError("no samples to compare")
    angles = sorted({int(i) for i in angle_states})
    for i in angles:
        if not -n <= i < n:
            raise ValueError(f"angle state {i} is outside the {n} states")
    finite = bool(np.isfinite(xp).all())
    with np.errstate(invalid="ignore", over="ignore"):
        diff = xt - xp
        if angles:
            diff[:, angles] = angle_difference(xt[:, angles], xp[:, angles])
        # Wrapping maps inf to nan; a diverged angle counts as an infinite error.
        absd = np.abs(diff)
        absd[~np.isfinite(xp)] = np.inf
        sq = absd**2
        per_mean = absd.mean(axis=0)
        per_max = absd.max(axis=0)
        per_rmse = np.sqrt(sq.mean(axis=0))
        return {
            "mean_abs": float(absd.mean()),
            "max_abs": float(absd.max()),
            "rmse": float(np.sqrt(sq.mean())),
            "per_state_mean": per_mean,
            "per_state_max": per_max,
            "per_state_rmse": per_rmse,
            "n_samples": int(xt.shape[0]),
            "finite": finite,
        }
