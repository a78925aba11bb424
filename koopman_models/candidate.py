r"""Evaluation of one sweep candidate: fit, validation score, the stability rule, extra scores.

Instability criterion (applied to every candidate)
--------------------------------------------------
A fitted model is *unstable* and can never be selected when either

1. its spectral radius without the constant mode exceeds ``1 + radius_tol``
   (:func:`koopman_models.stability.spectral_radius`; default ``radius_tol = 1e-3``, i.e. a
   mode may grow by at most ``e^{10^{-3} T}``, ×11 over a 2450-step horizon), or
2. its open-loop rollout from each validation trajectory's first state, *extended* to
   ``long_horizon`` × the shortest validation trajectory's length by repeating the recorded input
   sequence (``numpy.tile``; for the sinusoidal excitation this is a persistent excitation of the
   same amplitude), becomes non-finite or leaves the box
   ``|x̂_j - c_j| ≤ divergence_factor · w_j`` (``c_j``, ``w_j``: centre and width of state ``j``
   over the training and validation states; default ``divergence_factor = 10``).

The rollout test is skipped (``long_max_dev`` NaN) for models already unstable by 1.

A model with ``predictor="relifted"`` is judged by rule 2 only: re-lifting retracts to the state
every step, so :math:`\rho(A)` does not bound its rollouts (it is still reported); with
clipping (``relift_margin`` not None) they are bounded by construction, but the bound may lie
outside the box.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_models.blas_threads import single_blas_thread
from koopman_models.data import Trajectory
from koopman_models.model_factory import make_model

__all__ = ["ExtraScores", "StabilityRule", "evaluate_candidate"]

#: ``extra_scores(model, row) -> Mapping[str, Any]``: further columns of a candidate's row.
ExtraScores = Callable[[Any, Mapping[str, Any]], Mapping[str, Any]]


@dataclass(frozen=True)
class StabilityRule:
    """The sweep's instability criterion (module docstring), with the data's box.

    Attributes
    ----------
    center, width : ndarray, shape (n,)
        Centre and width of every state over the training and validation states.
    long_horizon : int
        Extended rollout length, in multiples of the shortest validation trajectory.
    divergence_factor : float
        Largest deviation of the extended rollout from ``center``, in units of ``width``.
    radius_tol : float
        Spectral radii up to ``1 + radius_tol`` count as stable.
    """

    center: np.ndarray
    width: np.ndarray
    long_horizon: int = 10
    divergence_factor: float = 10.0
    radius_tol: float = 1e-3

    @classmethod
    def for_data(cls, trajectories: Sequence[Trajectory], **kw: Any) -> StabilityRule:
        """The rule with the box of ``trajectories`` (train and validation together)."""
        all_states = np.concatenate([t.states for t in trajectories], axis=0)
        lo, hi = all_states.min(axis=0), all_states.max(axis=0)
        center = 0.5 * (lo + hi)
        width = np.maximum(hi - lo, 1e-12 * np.maximum(1.0, np.abs(center)))
        return cls(center=center, width=width, **kw)

    def judge(self, model: Any, validation: Sequence[Trajectory], out: dict[str, Any]) -> None:
        """Set ``spectral_radius``, ``long_max_dev``, ``status`` and ``stable`` in ``out``.

        ``out`` holds the validation errors ``val_mean_abs`` / ``val_max_abs`` already.
        """
        radius = float(model.spectral_radius())
        out["spectral_radius"] = radius
        relifted = getattr(model, "predictor", "lifted") == "relifted"
        if radius > 1.0 + self.radius_tol and not relifted:
            # Unstable by its spectrum already: the extended rollout is not needed (NaN = not run).
            out["long_max_dev"] = math.nan
            out["status"] = "unstable"
            return
        # Extended horizon: each validation input sequence repeated long_horizon times, all
        # trajectories in one batched rollout (cut to a common length, the shortest one's).
        n_long = self.long_horizon * min(t.n_steps for t in validation)
        x0 = np.stack([t.states[0] for t in validation])
        u_long = np.stack([np.tile(t.inputs, (self.long_horizon, 1))[:n_long] for t in validation])
        x_hat = model.predict(x0, u_long)
        if np.all(np.isfinite(x_hat)):
            dev = float(np.max(np.abs(x_hat - self.center) / self.width))
        else:
            dev = math.inf
        out["long_max_dev"] = dev
        finite = bool(np.isfinite(out["val_mean_abs"]) and np.isfinite(out["val_max_abs"]))
        if not finite or dev > self.divergence_factor:
            out["status"] = "diverged"
        else:
            out["status"] = "ok"
        out["stable"] = out["status"] == "ok"


def _empty_result(n_initial: int) -> dict[str, Any]:
    return {
        "n_initial": n_initial,
        "n_independent": None,
        "n_final": None,
        "n_dependent": None,
        "n_pruned": None,
        "val_mean_abs": math.inf,
        "val_max_abs": math.inf,
        "long_max_dev": math.inf,
        "spectral_radius": math.inf,
        "stable": False,
        "status": "error",
        "fit_time": 0.0,
        "error": "",
    }


@single_blas_thread
def evaluate_candidate(
    config: Mapping[str, Any],
    n_initial: int,
    train: list[Trajectory],
    validation: list[Trajectory],
    rule: StabilityRule,
    keep_model: bool = False,
    extra_scores: ExtraScores | None = None,
    reserved: Sequence[str] = (),
) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """Fit ``make_model(config)`` on ``train`` and judge it on ``validation`` (one BLAS thread).

    Returns
    -------
    result : dict
        The evaluation columns of the table row (``n_initial`` … ``error``).
    extra : dict
        ``extra_scores(model, row)`` for a fitted model (also an unstable one), with ``row``
        the configuration and ``result``; empty when the fit failed or without ``extra_scores``.
    model : PQEDMD or None
        The fitted model when ``keep_model`` (else None).

    Raises
    ------
    ValueError
        When ``extra_scores`` returns no mapping or a key of ``reserved`` (the table's columns).
    """
    out = _empty_result(n_initial)
    t0 = time.perf_counter()
    try:
        model = make_model(config).fit(train)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        out["fit_time"] = time.perf_counter() - t0
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out, {}, None
    out["fit_time"] = time.perf_counter() - t0
    sizes = model.basis_size_
    out["n_independent"] = int(sizes["independent"])
    out["n_final"] = int(sizes["final"])
    out["n_dependent"] = len(model.dropped_["dependent"])
    out["n_pruned"] = len(model.dropped_["pruned"])
    score = model.score(validation)
    out["val_mean_abs"] = float(score["mean_abs"])
    out["val_max_abs"] = float(score["max_abs"])
    rule.judge(model, validation, out)
    extra: dict[str, Any] = {}
    if extra_scores is not None:
        items = extra_scores(model, {**config, **out})
        if not isinstance(items, Mapping):
            raise ValueError(f"extra_scores must return a mapping, got {type(items).__name__}")
        clash = sorted(set(items) & set(reserved))
        if clash:
            raise ValueError(f"extra_scores must not return the table's own columns {clash}")
        extra = dict(items)
    return out, extra, (model if keep_model else None)
