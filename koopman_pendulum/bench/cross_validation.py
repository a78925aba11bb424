"""The benchmark's cross-validated protocol: every method selected by K-fold cross-validation
over the training + validation rollouts (folds by rollout), then refitted on all of them.

The same folds (:func:`koopman_models.sweep_cv.fold_splits`, round robin) for every method:

* ours: :func:`koopman_models.sweep_cv.cross_validated_sweep` on the default grid (with its
  ``fold_check``: every fold's model must pass that fold's stability rule, then the refit);
* pykoop: each (order, α) of :data:`~koopman_pendulum.bench.methods.PYKOOP_ORDERS` ×
  :data:`~koopman_pendulum.bench.methods.PYKOOP_ALPHAS` fitted on K-1 folds and scored on the
  held-out one, per predictor (re-lifted, lifted); the best mean refitted on all rollouts —
  ``GridSearchCV`` with ``GroupKFold`` and ``refit=True``, as scikit-learn (and so pykoop, whose
  estimators are scikit-learn estimators) does it;
* DMD: α of :data:`~koopman_pendulum.bench.methods.DMD_ALPHAS` the same way.

The test rollouts enter nothing but the scores (:func:`run_cv_case`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.sweep_cv import cross_validated_sweep, fold_splits
from koopman_pendulum.bench.methods import (
    DMD_ALPHAS,
    OURS_KEYS,
    PYKOOP_ALPHAS,
    PYKOOP_ORDERS,
    Fitted,
    dmd_fit,
    dmd_predictor,
    pykoop_fit,
    pykoop_predictor,
    rollout_errors,
)

__all__ = ["CV_METHODS", "CV_SUFFIX", "fit_cv_methods", "run_cv_case"]

#: Name of a method's cross-validated version: ``<method>_cv``.
CV_SUFFIX = "_cv"
CV_METHODS: tuple[str, ...] = tuple(
    m + CV_SUFFIX for m in ("ours", "pykoop_relifted", "pykoop_lifted", "dmd")
)


def _cv_best(
    options: Sequence[Any],
    fit: Callable[[Sequence[Any], Any], Any],
    predictors: Mapping[str, Callable[[Any], Any]],
    splits: Sequence[tuple[list[Any], list[Any]]],
) -> dict[str, tuple[float, Any]]:
    """Per predictor name: (mean held-out ε, option) of the best option; ties: the first."""
    scores = {name: np.zeros(len(options)) for name in predictors}
    for j, opt in enumerate(options):
        for train, held in splits:
            model = fit(train, opt)
            for name, make in predictors.items():
                scores[name][j] += rollout_errors(make(model), held)["mean_abs"] / len(splits)
    return {name: (float(s.min()), options[int(np.argmin(s))]) for name, s in scores.items()}


def fit_cv_methods(
    train: Sequence[Any],
    validation: Sequence[Any],
    *,
    folds: int = 4,
    quick: bool = False,
    n_jobs: int = 1,
    fold_check: bool = True,
) -> dict[str, Fitted]:
    """Every method of :data:`CV_METHODS`, selected by ``folds``-fold cross-validation over
    ``train + validation`` and refitted on all of it (module docstring)."""
    rollouts = list(train) + list(validation)
    splits = fold_splits(rollouts, folds)
    out: dict[str, Fitted] = {}

    t0 = time.perf_counter()
    kw: dict[str, Any] = {"p": [2, 3], "q": [1.0]} if quick else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cross_validated_sweep(
            rollouts, folds, trig=[2], n_jobs=n_jobs, fold_check=fold_check, **kw
        )
    row = res.best_row
    config = {k: row.get(k) for k in OURS_KEYS if k in row}
    config.update(folds=folds, fold_check=fold_check, rank=row["rank"], n_checked=res.n_checked)
    model = res.best
    out["ours" + CV_SUFFIX] = Fitted(
        "ours" + CV_SUFFIX,
        lambda x0, u: model.predict(x0, u),
        config,
        float(row["cv_mean_abs"]),
        time.perf_counter() - t0,
    )

    t0 = time.perf_counter()
    orders = (1, 2) if quick else PYKOOP_ORDERS
    options = [(o, a) for o in orders for a in PYKOOP_ALPHAS]
    preds = {
        "pykoop_relifted": lambda kp: pykoop_predictor(kp, True),
        "pykoop_lifted": lambda kp: pykoop_predictor(kp, False),
    }
    best = _cv_best(options, lambda r, oa: pykoop_fit(r, *oa), preds, splits)
    elapsed = time.perf_counter() - t0
    for name, (score, (order, alpha)) in best.items():
        t1 = time.perf_counter()
        kp = pykoop_fit(rollouts, order, alpha)
        cfg = {"order": order, "alpha": alpha, "relift_state": name == "pykoop_relifted"}
        out[name + CV_SUFFIX] = Fitted(
            name + CV_SUFFIX,
            preds[name](kp),
            {**cfg, "folds": folds},
            score,
            elapsed + time.perf_counter() - t1,
        )

    t0 = time.perf_counter()
    dmd = _cv_best(list(DMD_ALPHAS), dmd_fit, {"dmd": dmd_predictor}, splits)
    score, alpha = dmd["dmd"]
    out["dmd" + CV_SUFFIX] = Fitted(
        "dmd" + CV_SUFFIX,
        dmd_predictor(dmd_fit(rollouts, alpha)),
        {"alpha": float(alpha), "folds": folds},
        score,
        time.perf_counter() - t0,
    )
    return out


def run_cv_case(
    data: Mapping[str, Sequence[Any]],
    *,
    folds: int = 4,
    quick: bool = False,
    n_jobs: int = 1,
    fold_check: bool = True,
) -> dict[str, Any]:
    """The cross-validated methods of one case, scored on ``data["test"]`` as
    :func:`koopman_pendulum.bench.pykoop_compare.run_case` scores the others: ``{"folds",
    "methods": {name: record}, "ratio_cv", "ratio_dmd_cv"}``."""
    from koopman_pendulum.bench.pykoop_compare import data_box, method_record, ratios_to_references

    train, val = list(data["train"]), list(data["validation"])
    fitted = fit_cv_methods(
        train, val, folds=folds, quick=quick, n_jobs=n_jobs, fold_check=fold_check
    )
    box = data_box(train + val)
    methods = {name: method_record(fitted[name], data, box) for name in CV_METHODS}
    ratio, ratio_dmd = ratios_to_references(methods, CV_SUFFIX)
    return {
        "folds": folds,
        "fold_check": fold_check,
        "methods": methods,
        "ratio_cv": ratio,
        "ratio_dmd_cv": ratio_dmd,
    }
