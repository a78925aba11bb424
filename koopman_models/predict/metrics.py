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
from typing import Any

import numpy as np

__all__ = ["ErrorTotals", "absolute_errors", "angle_difference", "trajectory_errors"]


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return ``a - b`` wrapped to :math:`(-\\pi, \\pi]` (difference modulo 2π)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    w = np.mod(d + np.pi, 2.0 * np.pi) - np.pi  # in [-π, π)
    return np.where(w == -np.pi, np.pi, w)


def absolute_errors(
    x_true: np.ndarray, x_pred: np.ndarray, angle_states: Sequence[int] = ()
) -> tuple[np.ndarray, bool]:
    """``|x - x̂|`` as (samples, n), the ``angle_states`` wrapped (inf where the prediction is
    not finite), and whether every prediction is finite; the checks of
    :func:`trajectory_errors`."""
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
    return absd, finite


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
    absd, finite = absolute_errors(x_true, x_pred, angle_states)
    with np.errstate(invalid="ignore", over="ignore"):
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
            "n_samples": int(absd.shape[0]),
            "finite": finite,
        }


class ErrorTotals:
    """:func:`trajectory_errors` over samples given in batches, holding one batch at a time.

    With one batch the result is :func:`trajectory_errors` of it, to the bit; with more, the
    per-state sums, sums of squares and maxima of the batches are added (the means then differ
    from those of the concatenation by rounding, ~1e-16 relative).
    """

    def __init__(self, angle_states: Sequence[int] = ()) -> None:
        self.angles = tuple(angle_states)
        self._first: tuple[np.ndarray, np.ndarray] | None = None
        self._sums: list[Any] | None = None  # abs sum, square sum, max (per state), count, finite

    def add(self, x_true: np.ndarray, x_pred: np.ndarray) -> None:
        """One batch of true and predicted states (samples, n)."""
        if self._first is None and self._sums is None:
            self._first = (x_true, x_pred)
            return
        if self._first is not None:
            first, self._first = self._first, None
            self._sums = self._batch_sums(*first)
        assert self._sums is not None
        abs_sum, sq_sum, top, count, finite = self._batch_sums(x_true, x_pred)
        s = self._sums
        self._sums = [s[0] + abs_sum, s[1] + sq_sum, np.maximum(s[2], top), s[3] + count,
                      s[4] and finite]  # fmt: skip

    def _batch_sums(self, x_true: np.ndarray, x_pred: np.ndarray) -> list[Any]:
        absd, finite = absolute_errors(x_true, x_pred, self.angles)
        with np.errstate(invalid="ignore", over="ignore"):
            return [absd.sum(axis=0), (absd**2).sum(axis=0), absd.max(axis=0), absd.shape[0],
                    finite]  # fmt: skip

    def result(self) -> dict[str, float | np.ndarray]:
        """The errors of every batch added (:func:`trajectory_errors`' keys).

        Raises
        ------
        ValueError
            Without a batch.
        """
        if self._first is not None:
            return trajectory_errors(*self._first, angle_states=self.angles)
        if self._sums is None:
            raise ValueError("no samples to compare")
        abs_sum, sq_sum, top, count, finite = self._sums
        entries = count * abs_sum.size
        with np.errstate(invalid="ignore", over="ignore"):
            return {
                "mean_abs": float(abs_sum.sum() / entries),
                "max_abs": float(top.max()),
                "rmse": float(np.sqrt(sq_sum.sum() / entries)),
                "per_state_mean": abs_sum / count,
                "per_state_max": top,
                "per_state_rmse": np.sqrt(sq_sum / count),
                "n_samples": int(count),
                "finite": bool(finite),
            }
