"""The benchmark's cross-validated protocol: every method selected by K-fold cross-validation
over the training + validation rollouts (folds by rollout), then refitted on all of them.

The same folds (:func:`koopman_models.selection.cv.fold_splits`, round robin) for every method:

* ours: :func:`koopman_models.selection.cv.cross_validated_sweep` on the default grid (with its
  ``fold_check``: every fold's model must pass that fold's stability rule, then the refit);
* pykoop: each (lifting, order, α) of
  :data:`~koopman_pendulum.bench.pykoop_pipelines.PIPELINE_ORDERS` ×
  :data:`~koopman_pendulum.bench.methods.PYKOOP_ALPHAS` fitted on K-1 folds and scored on the
  held-out one, per predictor (re-lifted, lifted); per lifting and predictor
  (:data:`~koopman_pendulum.bench.methods.PYKOOP_METHODS`) the best mean refitted on all
  rollouts —
  ``GridSearchCV`` with ``GroupKFold`` and ``refit=True``, as scikit-learn (and so pykoop, whose
  estimators are scikit-learn estimators) does it;
* DMD: α of :data:`~koopman_pendulum.bench.methods.DMD_ALPHAS` the same way.

The fold errors of every option are combined by the same ``aggregate`` for every method
(:func:`koopman_models.selection.cv.aggregate_fold_errors`; "mean" is scikit-learn's).

The test rollouts enter nothing but the scores (:func:`run_cv_case`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.selection.cv import aggregate_fold_errors, cross_validated_sweep, fold_splits
from koopman_pendulum.bench.methods import (
    DMD_ALPHAS,
    OURS_KEYS,
    PYKOOP_ALPHAS,
    PYKOOP_METHODS,
    Fitted,
    dmd_fit,
    dmd_predictor,
    ours_model_kw,
    pykoop_fit,
    pykoop_method,
    pykoop_predictor,
    rollout_errors,
)
from koopman_pendulum.bench.pykoop_pipelines import LIFTINGS, PIPELINE_ORDERS

__all__ = [
    "CV_METHODS",
    "CV_SUFFIX",
    "baseline_fold_errors",
    "fit_cv_methods",
    "fold_errors",
    "run_cv_case",
]

#: Name of a method's cross-validated version: ``<method>_cv``.
CV_SUFFIX = "_cv"
CV_METHODS: tuple[str, ...] = tuple(m + CV_SUFFIX for m in ("ours", *PYKOOP_METHODS, "dmd"))


def fold_errors(
    options: Sequence[Any],
    fit: Callable[[Sequence[Any], Any], Any],
    predictors: Mapping[str, Callable[[Any], Any]],
    splits: Sequence[tuple[list[Any], list[Any]]],
) -> dict[str, np.ndarray]:
    """Per predictor name: held-out ε of every option on every fold, shape (K, n_options)."""
    errors = {name: np.full((len(splits), len(options)), np.inf) for name in predictors}
    for j, opt in enumerate(options):
        for k, (train, held) in enumerate(splits):
            model = fit(train, opt)
            for name, make in predictors.items():
                errors[name][k, j] = rollout_errors(make(model), held)["mean_abs"]
    return errors


def _cv_best(errors: np.ndarray, options: Sequence[Any], aggregate: str) -> tuple[float, Any]:
    """(score, option) of the best option by ``aggregate`` of its fold errors; ties: the first.
    An option that failed a fold (non-finite ε) never wins unless all did."""
    score = aggregate_fold_errors(np.asarray(errors, dtype=float), aggregate)
    j = int(np.argmin(score))
    return float(score[j]), options[j]


def _reusable(rec: Mapping[str, Any] | None, options: Sequence[Any], n_folds: int) -> bool:
    """Whether ``rec`` holds fold errors for exactly these options and ``n_folds`` folds."""
    if not rec or rec.get("options") != _stored(options):
        return False
    return all(np.shape(v) == (n_folds, len(options)) for v in rec["errors"].values())


def _stored(options: Sequence[Any]) -> list[Any]:
    return [list(o) if isinstance(o, (list, tuple)) else o for o in options]


def _baseline_options(quick: bool) -> dict[str, list[Any]]:
    """The baselines' options: pykoop (lifting, order, α) and DMD α (``quick``: pykoop orders
    1-2)."""
    pykoop = [
        (lifting, o, a)
        for lifting in LIFTINGS
        for o in ((1, 2) if quick else PIPELINE_ORDERS[lifting])
        for a in PYKOOP_ALPHAS
    ]
    return {"pykoop": pykoop, "dmd": list(DMD_ALPHAS)}


_PYKOOP_PREDICTORS: dict[str, Callable[[Any], Any]] = {
    "pykoop_relifted": lambda kp: pykoop_predictor(kp, True),
    "pykoop_lifted": lambda kp: pykoop_predictor(kp, False),
}


def baseline_fold_errors(
    rollouts: Sequence[Any],
    folds: int,
    *,
    quick: bool = False,
    reuse: Mapping[str, Any] | None = None,
    symmetry: Any = None,
) -> dict[str, dict[str, Any]]:
    """The baselines' held-out ε of every option on every fold: ``{"pykoop" | "dmd":
    {"options", "errors": {predictor: (K, n_options) as lists}, "seconds"}}`` (each fold's
    training rollouts with their mirror images under ``symmetry``, never the held-out ones').
    They depend on neither the aggregate nor ours: a ``reuse``d record of the same options and
    folds is taken as it is (the costly part of the baselines' cross-validation, 36 pykoop fits
    per fold); the caller keeps records of another ``symmetry`` apart."""
    splits = fold_splits(list(rollouts), folds)
    fits = {
        "pykoop": lambda r, loa: pykoop_fit(r, loa[1], loa[2], symmetry, loa[0]),
        "dmd": lambda r, a: dmd_fit(r, a, symmetry),
    }
    preds = {"pykoop": _PYKOOP_PREDICTORS, "dmd": {"dmd": dmd_predictor}}
    out = {}
    for name, options in _baseline_options(quick).items():
        old = (reuse or {}).get(name)
        if _reusable(old, options, len(splits)):
            out[name] = dict(old)
            continue
        t0 = time.perf_counter()
        errs = fold_errors(options, fits[name], preds[name], splits)
        out[name] = {
            "options": _stored(options),
            "errors": {k: v.tolist() for k, v in errs.items()},
            "seconds": time.perf_counter() - t0,
        }
    return out


def fit_cv_methods(
    train: Sequence[Any],
    validation: Sequence[Any],
    *,
    folds: int = 4,
    quick: bool = False,
    n_jobs: int = 1,
    fold_check: bool = True,
    aggregate: str = "mean",
    reuse: Mapping[str, Any] | None = None,
    symmetry: Any = None,
) -> tuple[dict[str, Fitted], dict[str, Any]]:
    """Every method of :data:`CV_METHODS`, selected by ``folds``-fold cross-validation over
    ``train + validation`` (the fold errors combined by ``aggregate``, see
    :func:`koopman_models.selection.cv.aggregate_fold_errors`) and refitted on all of it (module
    docstring), every fit with the mirror images of its rollouts under ``symmetry``; and the
    baselines' fold errors (:func:`baseline_fold_errors`, which takes ``reuse``)."""
    rollouts = list(train) + list(validation)
    out: dict[str, Fitted] = {}

    t0 = time.perf_counter()
    kw: dict[str, Any] = {"p": [2, 3], "q": [1.0]} if quick else {}
    kw["model_kw"] = ours_model_kw(symmetry)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cross_validated_sweep(
            rollouts,
            folds,
            trig=[2],
            n_jobs=n_jobs,
            fold_check=fold_check,
            aggregate=aggregate,
            **kw,
        )
    row = res.best_row
    config = {k: row.get(k) for k in OURS_KEYS if k in row}
    config.update(
        folds=folds,
        fold_check=fold_check,
        aggregate=aggregate,
        rank=row["rank"],
        n_checked=res.n_checked,
    )
    model = res.best
    out["ours" + CV_SUFFIX] = Fitted(
        "ours" + CV_SUFFIX,
        lambda x0, u: model.predict(x0, u),
        config,
        float(row["cv_mean_abs"]),
        time.perf_counter() - t0,
    )

    record = baseline_fold_errors(rollouts, folds, quick=quick, reuse=reuse, symmetry=symmetry)
    options = _baseline_options(quick)
    for predictor_name, predictor in _PYKOOP_PREDICTORS.items():
        errors = np.array(record["pykoop"]["errors"][predictor_name], dtype=float)
        relift = predictor_name == "pykoop_relifted"
        for lifting in LIFTINGS:
            cols = [j for j, o in enumerate(options["pykoop"]) if o[0] == lifting]
            opts = [options["pykoop"][j] for j in cols]
            score, (_, order, alpha) = _cv_best(errors[:, cols], opts, aggregate)
            t1 = time.perf_counter()
            kp = pykoop_fit(rollouts, order, alpha, symmetry, lifting)
            cfg = {"lifting": lifting, "order": order, "alpha": alpha, "relift_state": relift}
            name = pykoop_method(lifting, relift) + CV_SUFFIX
            out[name] = Fitted(
                name,
                predictor(kp),
                {**cfg, "folds": folds, "aggregate": aggregate},
                score,
                record["pykoop"]["seconds"] + time.perf_counter() - t1,
            )
    errors = np.array(record["dmd"]["errors"]["dmd"], dtype=float)
    score, alpha = _cv_best(errors, options["dmd"], aggregate)
    t1 = time.perf_counter()
    out["dmd" + CV_SUFFIX] = Fitted(
        "dmd" + CV_SUFFIX,
        dmd_predictor(dmd_fit(rollouts, alpha, symmetry)),
        {"alpha": float(alpha), "folds": folds, "aggregate": aggregate},
        score,
        record["dmd"]["seconds"] + time.perf_counter() - t1,
    )
    return out, record


def run_cv_case(
    data: Mapping[str, Sequence[Any]],
    *,
    folds: int = 4,
    fold_check: bool = True,
    aggregate: str = "mean",
    **fit_options: Any,
) -> dict[str, Any]:
    """The cross-validated methods of one case, scored on ``data["test"]`` as
    :func:`koopman_pendulum.bench.pykoop_compare.run_case` scores the others: ``{"folds",
    "fold_check", "aggregate", "methods": {name: record}, "ratio_cv", "ratio_dmd_cv",
    "fold_errors"}``. ``fit_options`` (``quick``, ``n_jobs``, ``reuse``: the ``fold_errors`` of
    an earlier case of the same data and folds, taken instead of being computed again,
    ``symmetry``) go to :func:`fit_cv_methods` with the rest."""
    from koopman_pendulum.bench.pykoop_compare import data_box, method_record, ratios_to_references

    train, val = list(data["train"]), list(data["validation"])
    fitted, record = fit_cv_methods(
        train, val, folds=folds, fold_check=fold_check, aggregate=aggregate, **fit_options
    )
    box = data_box(train + val)
    methods = {name: method_record(fitted[name], data, box) for name in CV_METHODS}
    ratio, ratio_dmd = ratios_to_references(methods, CV_SUFFIX)
    return {
        "folds": folds,
        "fold_check": fold_check,
        "aggregate": aggregate,
        "methods": methods,
        "ratio_cv": ratio,
        "ratio_dmd_cv": ratio_dmd,
        "fold_errors": record,
    }
