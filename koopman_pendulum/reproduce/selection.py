"""Held-out scoring and the sweeps of the reproduction, on koopman_models' selection engine.

:func:`heldout_sweep` runs one :func:`koopman_models.selection.sweep.sweep` per grid with
:func:`heldout_scores` as its ``extra_scores`` hook (the test / long / stability scores computed in
the sweep's workers) and takes both selections of the reproduction: the honest one, the sweep's
rule (:func:`koopman_models.selection.rule.select_best`, falling back to the unstable rows when no
candidate is stable), and the paper's test-set selection (:func:`paper_style_among`). The fixed
EDMD models are fitted and scored by :func:`fit_and_score`
(:func:`koopman_models.model_factory.make_model`).
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_pendulum.numbers import basis_label
from koopman_pendulum.reproduce.config import HONEST, PAPER_STYLE
from koopman_pendulum.reproduce.context import Context
from koopman_pendulum.terminal import show_progress

__all__ = [
    "SweepOutcome",
    "fit_and_score",
    "flatten_scores",
    "heldout_scores",
    "heldout_sweep",
    "paper_style_among",
    "score_model",
    "score_rollouts",
]


def score_rollouts(
    model: Any,
    trajs: list[tuple[Any, Any, float]],
    angle_states: tuple[int, ...] = (),
    preds: list[Any] | None = None,
) -> dict[str, Any]:
    """ε, ε_M and the largest predicted |state| from one open-loop rollout per trajectory.

    The same errors as ``PQEDMD.score`` (``koopman_models.predict.metrics.trajectory_errors`` over
    all
    states and samples, ``x_0`` included), computed from a single prediction so that the peak of
    the prediction comes for free. A diverging model gives inf, without a warning.
    ``angle_states`` are compared modulo 2π (the variant rows, whose replace-mode models return
    θ in (-π, π]; the paper's rows keep ``()``, their numbers unchanged). ``preds``: the
    predictions of ``trajs`` when already computed (:mod:`~koopman_pendulum.reproduce.heldout`).
    """
    from koopman_models.predict.metrics import trajectory_errors

    with np.errstate(all="ignore"):
        if preds is None:
            preds = [model.predict(t[0][0], t[1]) for t in trajs]
        true = np.concatenate([np.asarray(t[0]) for t in trajs])
        pred = np.concatenate(preds)
        e = trajectory_errors(true, pred, angle_states)
        peak = float(np.max(np.abs(pred)))
    return {
        "mean_abs": float(e["mean_abs"]),
        "max_abs": float(e["max_abs"]),
        "finite": bool(e["finite"]),
        "max_abs_prediction": peak if math.isfinite(peak) else math.inf,
    }


def fit_and_score(
    cfg: dict[str, Any], train: list[Any], evalsets: dict[str, list[Any]]
) -> dict[str, Any]:
    """Fit ``make_model(cfg)`` on ``train`` and score it on every evaluation set."""
    from koopman_models.model_factory import make_model

    out: dict[str, Any] = {"error": ""}
    try:
        with np.errstate(all="ignore"):
            model = make_model(cfg).fit(train)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    return {**out, **score_model(model, evalsets)}


def flatten_scores(result: dict[str, Any]) -> dict[str, Any]:
    """Add ``"<set>_<metric>"`` keys for the nested per-set scores (the sweep rows' layout)."""
    out = dict(result)
    for key, val in result.items():
        if isinstance(val, dict):
            for k2, v2 in val.items():
                out[f"{key}_{k2}"] = v2
    return out


def score_model(model: Any, evalsets: dict[str, list[Any]]) -> dict[str, Any]:
    """Basis size, spectral radius and the scores of a fitted model on every evaluation set."""
    out: dict[str, Any] = {
        "n_observables": int(model.n_observables_),
        "spectral_radius": float(model.spectral_radius()),
    }
    for name, trajs in evalsets.items():
        out[name] = score_rollouts(model, trajs)
    return out


@dataclass
class SweepOutcome:
    """A sweep's table with held-out scores, and its selections."""

    name: str
    rows: list[dict[str, Any]]
    honest: dict[str, Any] | None
    paper_style: dict[str, Any] | None
    elapsed: float
    n_grid_points: int
    warning: str = ""

    def selections(self) -> tuple[tuple[str, dict[str, Any] | None], ...]:
        """``(label, row)`` of both selections: validation (honest), then test (paper-style)."""
        return ((HONEST, self.honest), (PAPER_STYLE, self.paper_style))


def heldout_scores(
    model: Any,
    row: Mapping[str, Any],
    *,
    evalsets: dict[str, list[Any]],
    angle_states: tuple[int, ...] = (),
    margins: tuple[float, ...] = (),
) -> dict[str, Any]:
    """The sweep's ``extra_scores`` hook: basis size and ``"<set>_<metric>"`` held-out scores.

    Runs in the sweep's workers on every fitted candidate (``row`` is unused: the scores depend
    on the model only). The spectral radius is the sweep's own column already. ``margins``: the
    sweep's clipping margins; a re-lifted fit's rollouts for all of them are computed together
    (:func:`~koopman_pendulum.reproduce.heldout.relifted_predictions`, the same numbers).
    """
    from koopman_pendulum.reproduce.heldout import relifted_predictions

    out: dict[str, Any] = {"n_observables": int(model.n_observables_)}
    shared = relifted_predictions(model, evalsets, margins)
    for name, trajs in evalsets.items():
        preds = None if shared is None else shared[name]
        for key, value in score_rollouts(model, trajs, angle_states, preds).items():
            out[f"{name}_{key}"] = value
    return out


def heldout_sweep(
    ctx: Context,
    name: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    angle_states: tuple[int, ...] = (),
    **grid: Any,
) -> SweepOutcome:
    """One ``koopman_models.selection.sweep.sweep`` over ``grid``, held-out scores, both selections.

    The held-out scores are the sweep's ``extra_scores`` (computed in its workers, never part of
    its selection); every row gets ``"config"``, the sweep's configuration to refit it. The
    honest row is the sweep's rule (stable only, smallest validation ε, first in grid order on
    ties), falling back to the smallest validation ε among the unstable rows when no candidate is
    stable (then recorded in ``ctx.warnings``; the sweep's own warning is dropped).
    ``angle_states``: compared modulo 2π in the held-out scores (:func:`score_rollouts`).
    """
    from koopman_models.selection.rule import select_best
    from koopman_models.selection.sweep import sweep

    t0 = time.perf_counter()
    mus = grid.get("relift_margin", ())
    margins = tuple(mus) if isinstance(mus, (list, tuple)) else (mus,)
    hook = functools.partial(
        heldout_scores, evalsets=evalsets, angle_states=tuple(angle_states), margins=margins
    )
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always", UserWarning)
        bar = show_progress(ctx.progress)
        res = sweep(train, val, n_jobs=ctx.n_jobs, progress=bar, extra_scores=hook, **grid)
    rows = res.table
    for row in rows:
        row["config"] = dict(res.configs[row["id"]])
    honest = select_best(rows, fallback_unstable=True)
    for row in rows:  # the sweep flags its own choice (also the least diverging): here, the
        row["selected"] = row is honest and bool(row.get("stable"))  # honest row if stable
    msg = ""
    if res.best_row.get("selected_as") != "stable":  # the sweep always selects a model
        msg = (
            f"no stable candidate among {len(rows)} bases; the honest row is the smallest "
            "validation error among the unstable ones"
        )
        ctx.warnings.append(f"{name}: {msg}")
    elapsed = time.perf_counter() - t0
    best = basis_label(honest) if honest is not None else "none"
    print(f"{name}: {len(rows)} bases, best {best}, {elapsed:.1f} s", flush=True)
    return SweepOutcome(
        name=name,
        rows=rows,
        honest=honest,
        paper_style=paper_style_among(rows),
        elapsed=elapsed,
        n_grid_points=len(res.rows),
        warning=msg,
    )


def paper_style_among(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The row with the smallest finite test ε (the paper's test-set selection)."""
    finite = [r for r in rows if math.isfinite(r.get("test_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["test_mean_abs"]) if finite else None
