r"""K-fold cross-validation of the sweep over rollouts: every rollout held out once, refit on all.

:func:`~koopman_models.selection.sweep.sweep` selects on one held-out set. With a handful of
rollouts that set may not reach the range the model will later see, and a basis that
extrapolates badly wins. :func:`cross_validated_sweep` is scikit-learn's ``GridSearchCV`` with
``GroupKFold`` (a group = a rollout) and ``refit=True`` for the sweep's grid:

1. The rollouts are split into ``folds`` folds, round robin (fold ``k`` holds rollouts
   ``k, k + K, k + 2K, …``; :func:`rollout_folds`), so each fold mixes the order they came in.
2. For each fold the sweep fits every candidate of the grid on the other folds and scores it
   on this one (validation ε, or ε_M with ``criterion="max_abs"``); the score of a candidate
   is the mean over the folds (or another ``aggregate``, :func:`aggregate_fold_errors`;
   infinite if it failed on any).
3. In the order of that score every candidate is judged by the sweep's stability rule
   (:mod:`koopman_models.selection.candidate`): with ``fold_check=True`` (default) first its model
   of
   every fold on that fold's data (the fold sweeps' verdicts where they ran, else the model is
   refitted on the fold), then refitted on *all* rollouts (stress rollouts of all rollouts and
   their mirror, angles on the circle). The first that passes all is returned. If none passes,
   the least diverging refit is, with a warning (as the sweep does; when no candidate passed
   every fold, all are refitted for that).

Cost: ``folds`` sweeps (each on ``(K-1)/K`` of the data) plus one refit and stress check per
candidate tried. :func:`reselect` ranks the kept fold sweeps another way (criterion,
aggregate, fold check) at the cost of the checks and refits alone.

Measured (``scripts/bench_vs_pykoop.py --cv 4``, resonant protocol seed 11, where one test
rollout swings to 2.60 rad from hanging against ≤ 1.44 rad in the training and ≤ 2.13 rad in the
validation rollouts): the plain sweep (train / validation) selects a model at test ε 0.272 and
pykoop's best selected the same way is at 0.266; with 4 folds over training + validation the
selection is at 0.042 (pykoop cross-validated the same way: 0.279). The folds that hold out the
widest validation rollout reward the bases that extrapolate, and the refit sees that rollout.
Without ``fold_check`` the top-ranked candidate's refit passed the rule on the training inputs
and was selected, at 0.237 and unbounded over 10× the test inputs. Over the benchmark's 20 cells
(4 protocols × seeds 7-11) ours / pykoop, both cross-validated: median 0.40 / 0.085 / 0.084 /
0.098 per protocol, ≤ 0.8 in 19 (paper seed 10: 0.83, where the single split gives 0.09).
"""

from __future__ import annotations

import hashlib
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from koopman_models.checks import is_integer
from koopman_models.data import Trajectory, as_trajectories
from koopman_models.model_factory import make_model
from koopman_models.selection.candidate import StabilityRule
from koopman_models.selection.rule import CRITERIA
from koopman_models.selection.sweep import sweep

__all__ = [
    "AGGREGATES",
    "CrossValidatedSweep",
    "aggregate_fold_errors",
    "cross_validated_sweep",
    "fold_splits",
    "reselect",
    "rollout_folds",
]

#: How a candidate's K fold errors become its score (lower is better), see
#: :func:`aggregate_fold_errors`.
AGGREGATES = ("mean", "log_mean", "median", "mean_rank")

#: Keys of a candidate's configuration copied into its :attr:`CrossValidatedSweep.table` row.
_CONFIG_KEYS = (
    "family", "trig_mode", "inputs", "predictor", "relift_margin", "alpha", "prune", "stabilize",
)  # fmt: skip


def rollout_folds(n_rollouts: int, folds: int) -> list[list[int]]:
    """Rollout indices of each fold, round robin: fold ``k`` = ``k, k + folds, …``.

    Raises
    ------
    ValueError
        Unless ``2 <= folds <= n_rollouts`` (an integer).

    >>> rollout_folds(5, 2)
    [[0, 2, 4], [1, 3]]
    """
    if not is_integer(folds) or not 2 <= int(folds) <= int(n_rollouts):
        raise ValueError(
            f"folds must be an integer in [2, {n_rollouts}] (one rollout at least per fold), "
            f"got {folds!r}"
        )
    k = int(folds)
    return [list(range(i, int(n_rollouts), k)) for i in range(k)]


def fold_splits(rollouts: Sequence[Any], folds: int) -> list[tuple[list[Any], list[Any]]]:
    """``(training, held_out)`` rollouts of each fold of :func:`rollout_folds`.

    >>> [(len(tr), len(ho)) for tr, ho in fold_splits(list("abcde"), 2)]
    [(2, 3), (3, 2)]
    """
    out = []
    for held in rollout_folds(len(rollouts), folds):
        keep = set(held)
        train = [r for i, r in enumerate(rollouts) if i not in keep]
        out.append((train, [rollouts[i] for i in held]))
    return out


def aggregate_fold_errors(errors: np.ndarray, aggregate: str = "mean") -> np.ndarray:
    """Score per candidate from its fold errors ``errors`` (K, n_candidates); inf where a
    candidate failed (an infinite or non-finite error) on any fold.

    ``"mean"``
        The arithmetic mean (scikit-learn's ``GridSearchCV``). The hardest fold dominates: with
        fold errors a decade apart it ranks the candidates by that fold alone.
    ``"log_mean"``
        The mean of ``log ε`` (the geometric mean): a candidate's relative change on every fold
        counts the same, whatever that fold's scale.
    ``"median"``
        The median over the folds.
    ``"mean_rank"``
        The mean over the folds of the candidate's rank among the candidates finite on every
        fold (ties share their mean rank), as Demšar (JMLR 2006) compares methods across data
        sets: scale-free like ``"log_mean"``, and a fold where all are close weighs as much as
        one where they are far apart.

    Measured (``scripts/bench_cv_selection.py``: the default grid on the pendulum benchmark's four
    protocols, development seeds 1-3, test ε relative to ``"mean"``'s, geometric mean over the
    12 cells [95 % paired bootstrap]): ``"log_mean"`` 0.93 [0.70, 1.17], ``"median"`` 1.01
    [0.68, 1.43], ``"mean_rank"`` 1.08 [0.94, 1.28]. None is measurably better, so the default
    stays ``"mean"``. On the same cells the validation-split selection of
    :func:`~koopman_models.selection.sweep.sweep` is 2.39 [1.06, 5.31] times the cross-validated
    one.

    Raises
    ------
    ValueError
        For an unknown ``aggregate`` or ``errors`` that is not 2-D.

    >>> aggregate_fold_errors(np.array([[1.0, 2.0], [0.01, 0.001]]), "log_mean").round(4)
    array([0.1   , 0.0447])
    """
    if aggregate not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {aggregate!r}")
    e = np.asarray(errors, dtype=float)
    if e.ndim != 2:
        raise ValueError(f"errors must have shape (folds, candidates), got {e.shape}")
    ok = np.all(np.isfinite(e), axis=0)
    out = np.full(e.shape[1], math.inf)
    if not ok.any():
        return out
    good = e[:, ok]
    if aggregate == "mean":
        out[ok] = good.mean(axis=0)
    elif aggregate == "log_mean":
        # a zero error (exact fit) stays the best: floor at the smallest positive double
        out[ok] = np.exp(np.log(np.maximum(good, np.finfo(float).tiny)).mean(axis=0))
    elif aggregate == "median":
        out[ok] = np.median(good, axis=0)
    else:
        from scipy.stats import rankdata

        out[ok] = rankdata(good, axis=1).mean(axis=0)
    return out


@dataclass
class CrossValidatedSweep:
    """Outcome of :func:`cross_validated_sweep`.

    Attributes
    ----------
    best : PQEDMD
        The selected configuration refitted on all rollouts.
    best_row : dict
        Its row of :attr:`table`, with ``long_max_dev``, ``status``, ``selected_as``
        (``"stable"`` or ``"least_diverging"``) and ``rank`` (its place in the score order).
    table : list of dict
        One row per candidate (by ``id``, as in the fold sweeps): configuration, ``p``, ``q``,
        ``fold_<criterion>`` (the K validation errors), ``cv_mean_abs`` / ``cv_max_abs`` (means
        over the folds), ``cv_score`` (the ranking score, :func:`aggregate_fold_errors`); for
        the candidates visited in score order their ``rank``, with
        ``fold_check`` ``folds_ok`` (whether every fold's model passed), and for those refitted
        on all rollouts ``long_max_dev`` and ``status``.
    folds : list of list of int
        Rollout indices held out in each fold.
    fold_results : list of SweepResult
        The K sweeps (train = the other folds, validation = this fold).
    configs : list of dict
        Model configuration of every candidate: ``make_model(configs[i]).fit(rollouts)``.
    criterion, aggregate : str
    fold_check : bool
    n_checked : int
        Candidates refitted on all rollouts and judged before one passed.
    elapsed : float
        Wall seconds.
    data_digest : str
        SHA-256 of the rollouts (states, inputs, dt), which :func:`reselect` checks.
    """

    best: Any
    best_row: dict[str, Any]
    table: list[dict[str, Any]]
    folds: list[list[int]]
    fold_results: list[Any] = field(repr=False)
    configs: list[dict[str, Any]] = field(repr=False)
    criterion: str = "mean_abs"
    aggregate: str = "mean"
    fold_check: bool = True
    n_checked: int = 0
    elapsed: float = 0.0
    data_digest: str = ""


def _fold_sweeps(
    splits: list[tuple[list[Trajectory], list[Trajectory]]], kw: dict[str, Any]
) -> list[Any]:
    results = []
    for k, (train, held) in enumerate(splits):
        with warnings.catch_warnings():
            # A fold's own selection (e.g. "no stable candidate") is not this function's: the
            # candidates are judged again after the refit on all rollouts.
            warnings.simplefilter("ignore", UserWarning)
            res = sweep(train, held, **kw)
        if results and res.configs != results[0].configs:
            raise RuntimeError(f"fold {k} expanded a different grid than fold 0")
        results.append(res)
    return results


def _scores(results: list[Any], criterion: str) -> tuple[np.ndarray, np.ndarray]:
    """Per fold and candidate validation ε and ε_M, shape (K, n_candidates); inf on failure."""
    n = len(results[0].table)
    out = {c: np.full((len(results), n), math.inf) for c in CRITERIA}
    for k, res in enumerate(results):
        for row in res.table:
            for c in CRITERIA:
                v = row.get("val_" + c)
                if row.get("status") != "error" and v is not None and math.isfinite(v):
                    out[c][k, row["id"]] = float(v)
    return out["mean_abs"], out["max_abs"]


def _passes_folds(
    i: int,
    configs: list[dict[str, Any]],
    rows: list[dict[int, dict[str, Any]]],
    rules: list[StabilityRule],
    splits: list[tuple[list[Trajectory], list[Trajectory]]],
) -> bool:
    """Whether candidate ``i``'s model of every fold passes that fold's rule (the fold sweep's
    verdict where it has one; else refitted and judged here)."""
    for k, (train, _) in enumerate(splits):
        row = rows[k][i]
        if row["status"] == "ok":
            continue
        if row["status"] != "unchecked":  # unstable, diverged or error
            return False
        out = {"val_mean_abs": row["val_mean_abs"], "val_max_abs": row["val_max_abs"]}
        rules[k].judge(make_model(configs[i]).fit(train), out)
        if not out["stable"]:
            return False
    return True


def cross_validated_sweep(
    rollouts: Any,
    folds: int = 4,
    *,
    criterion: str = "mean_abs",
    aggregate: str = "mean",
    fold_check: bool = True,
    progress: bool = False,
    **sweep_kw: Any,
) -> CrossValidatedSweep:
    """Select a configuration of the sweep's grid by K-fold cross-validation over rollouts and
    refit it on all of them (module docstring).

    Parameters
    ----------
    rollouts : trajectories
        All the data for fitting and selection (anything
        :func:`koopman_models.data.as_trajectories` accepts), at least ``folds`` rollouts.
    folds : int, default 4
        Number of folds (2 … number of rollouts).
    criterion : {"mean_abs", "max_abs"}, default "mean_abs"
        The validation error aggregated over the folds.
    aggregate : {"mean", "log_mean", "median", "mean_rank"}, default "mean"
        How the K fold errors of a candidate become its score (:func:`aggregate_fold_errors`).
    fold_check : bool, default True
        Also require every fold's model to pass that fold's stability rule (step 3); False:
        only the refit on all rollouts is judged (fewer fits).
    progress : bool, default False
        The fold sweeps' progress bars.
    **sweep_kw
        The grid and rule of :func:`koopman_models.selection.sweep.sweep` (``families``, ``p``,
        ``q``, ``trig``, …, ``n_jobs``), the same for every fold.

    Raises
    ------
    ValueError
        For an invalid ``folds``, ``criterion`` or ``aggregate``, a keyword the folds set themselves
        (``validation``, ``keep_models``, ``check_all``), and what :func:`sweep` refuses.
    """
    t0 = time.perf_counter()
    _check_rule_options(criterion, aggregate)
    fixed = sorted({"validation", "keep_models", "check_all"} & set(sweep_kw))
    if fixed:
        raise ValueError(f"cross_validated_sweep sets {fixed} itself; remove them")
    trajs = as_trajectories(rollouts)
    splits = fold_splits(trajs, folds)
    kw = {**sweep_kw, "criterion": criterion, "progress": progress}
    results = _fold_sweeps(splits, kw)
    return _select(trajs, splits, results, criterion, aggregate, fold_check, t0)


def reselect(
    cv: CrossValidatedSweep,
    rollouts: Any,
    *,
    criterion: str | None = None,
    aggregate: str | None = None,
    fold_check: bool | None = None,
) -> CrossValidatedSweep:
    """The selection of ``cv``'s fold sweeps under another ``criterion``, ``aggregate`` or
    ``fold_check`` (None: as in ``cv``), without sweeping again: the ranking, the checks and
    the refit of :func:`cross_validated_sweep` on the same ``rollouts``.

    Raises
    ------
    ValueError
        If ``rollouts`` are not the data ``cv`` was computed on (their digest differs), or for
        an invalid ``criterion`` or ``aggregate``.

    Usage: ``res = cross_validated_sweep(rollouts, 4, trig=[2])``, then
    ``reselect(res, rollouts, aggregate="mean_rank")``.
    """
    t0 = time.perf_counter()
    criterion = cv.criterion if criterion is None else criterion
    aggregate = cv.aggregate if aggregate is None else aggregate
    fold_check = cv.fold_check if fold_check is None else bool(fold_check)
    _check_rule_options(criterion, aggregate)
    trajs = as_trajectories(rollouts)
    if _digest(trajs) != cv.data_digest:
        raise ValueError(
            "rollouts differ from the data of this cross-validated sweep (digest mismatch): "
            "pass the same rollouts, in the same order"
        )
    splits = fold_splits(trajs, len(cv.folds))
    return _select(trajs, splits, cv.fold_results, criterion, aggregate, fold_check, t0)


def _check_rule_options(criterion: str, aggregate: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if aggregate not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {aggregate!r}")


def _digest(trajs: Sequence[Trajectory]) -> str:
    h = hashlib.sha256()
    for t in trajs:
        for a in (t.states, t.inputs, np.float64(t.dt)):
            arr = np.ascontiguousarray(a, dtype=np.float64)
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
    return h.hexdigest()


def _select(
    trajs: list[Trajectory],
    splits: list[tuple[list[Trajectory], list[Trajectory]]],
    results: list[Any],
    criterion: str,
    aggregate: str,
    fold_check: bool,
    t0: float,
) -> CrossValidatedSweep:
    """Steps 2-3 of the module docstring on the fold sweeps ``results``."""
    mean_abs, max_abs = _scores(results, criterion)
    cv = {c: s.mean(axis=0) for c, s in (("mean_abs", mean_abs), ("max_abs", max_abs))}
    fold_scores = mean_abs if criterion == "mean_abs" else max_abs
    score = aggregate_fold_errors(fold_scores, aggregate)
    configs = results[0].configs
    by_id: dict[int, dict[str, Any]] = {}
    for row in results[0].table:
        i = row["id"]
        by_id[i] = {
            "id": i,
            **{key: configs[i].get(key) for key in _CONFIG_KEYS},
            "p": row["p"],
            "q": row["q"],
            f"fold_{criterion}": [float(v) for v in fold_scores[:, i]],
            "cv_mean_abs": float(cv["mean_abs"][i]),
            "cv_max_abs": float(cv["max_abs"][i]),
            "cv_score": float(score[i]),
        }
    table = [by_id[i] for i in sorted(by_id)]
    settings = results[0].settings
    # every rollout in the training role: stress on all of them (and mirrored, as the sweep's)
    stress = ("train", "mirrored") if "mirrored" in settings["stress"] else ("train",)
    rule = StabilityRule.for_sweep(settings, trajs, [], stress=stress)
    order = [int(i) for i in np.argsort(score, kind="stable") if np.isfinite(score[i])]
    if not order:
        raise ValueError("every candidate failed on some fold; see fold_results for the errors")
    fold_rows = [{r["id"]: r for r in res.table} for res in results]
    fold_rules = (
        [StabilityRule.for_sweep(settings, tr, ho) for tr, ho in splits] if fold_check else []
    )
    tried: list[tuple[dict[str, Any], Any]] = []

    def refit_and_judge(rank: int, i: int) -> bool:
        model = make_model(configs[i]).fit(trajs)
        verdict = {"val_mean_abs": cv["mean_abs"][i], "val_max_abs": cv["max_abs"][i]}
        rule.judge(model, verdict)
        row = by_id[i]
        row.update(long_max_dev=verdict["long_max_dev"], status=verdict["status"], rank=rank)
        tried.append((row, model))
        return bool(verdict["stable"])

    chosen = None
    for rank, i in enumerate(order):
        by_id[i]["rank"] = rank
        if fold_check:
            by_id[i]["folds_ok"] = _passes_folds(i, configs, fold_rows, fold_rules, splits)
            if not by_id[i]["folds_ok"]:
                continue
        if refit_and_judge(rank, i):
            chosen = (tried[-1][0], tried[-1][1], "stable")
            break
    if chosen is None and not tried:  # no candidate passed every fold: judge the refits alone
        for rank, i in enumerate(order):
            refit_and_judge(rank, i)
    if chosen is None:
        row, model = min(tried, key=lambda rm: (rm[0]["long_max_dev"], rm[0]["cv_score"]))
        warnings.warn(
            f"no candidate refitted on all rollouts passed the stability rule; returning the "
            f"least diverging one (id {row['id']}, {row['long_max_dev']:.3g} state widths)",
            UserWarning,
            stacklevel=2,
        )
        chosen = (row, model, "least_diverging")
    row, model, how = chosen
    row["selected_as"] = how
    return CrossValidatedSweep(
        best=model,
        best_row=row,
        table=table,
        folds=rollout_folds(len(trajs), len(splits)),
        fold_results=results,
        configs=configs,
        criterion=criterion,
        aggregate=aggregate,
        fold_check=fold_check,
        n_checked=len(tried),
        elapsed=time.perf_counter() - t0,
        data_digest=_digest(trajs),
    )
