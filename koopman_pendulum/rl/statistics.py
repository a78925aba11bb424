r"""Statistics of the RL comparison over seeds: IQM with stratified-bootstrap intervals, sample
efficiency, performance profiles, and the Koopman-route / model-free step ratio.

Estimators (those of rliable, Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice")
    * **IQM**: the interquartile (25 %-trimmed) mean over runs,
      ``scipy.stats.trim_mean(x, 0.25)`` (= :func:`rliable.metrics.aggregate_iqm`).
    * **Interval**: 95 % percentile interval of the *stratified* bootstrap over runs
      (runs resampled with replacement within each task; here one task per row, so over the
      seeds) (= :func:`rliable.library.get_interval_estimates` with ``method="percentile"``,
      ``task_bootstrap=False``).
    * **Performance profile**: fraction of runs with score > τ, with the same bootstrap
      (= :func:`rliable.library.create_performance_profile`).

    They are computed here in vectorized numpy (all replicates at once) rather than by calling
    rliable's bootstrap: rliable draws from numpy's *global* random state (``np.random.choice``)
    whatever ``random_state`` it is given, loops over the replicates in Python (through the
    ``arch`` package), and ``rliable.library`` does not import with pandas ≥ 3 (``arch`` 7.2
    fails on ``pandas.util._decorators.deprecate_kwarg``). Here a ``seed`` makes every interval
    reproducible; ``tests/test_rl_statistics.py`` checks the estimators against rliable's where
    rliable imports.

Sample efficiency
    ``steps_to_95``: real env steps at which a run's learning curve first reaches 95 % of the
    task's best return (the best mean evaluation return of any unit of the task, any method).
    A run's curve is its checkpoint evaluations (``curve`` of a unit: ``real_steps``,
    ``mean_return``); a unit without a curve (classical controllers) counts its ``final`` return
    at its ``real_steps``. A run that never reaches the target is *censored*: its steps are
    ``inf`` (``null`` in JSON), and so is the IQM when more than a quarter of the runs are
    censored. Steps are per checkpoint (the resolution is the evaluation interval). Intervals on
    steps use the ``"inverted_cdf"`` quantile (an observed replicate, never an interpolation
    between a finite and an infinite value); an upper bound of ``inf`` reads "not reached in a
    resample".

Levelling off
    ``late_gain``: how much a run's best return rose in the last quarter of its training steps
    (best over the checkpoints past 75 % of the budget minus the best up to there). A run has
    *levelled off* when that gain is at most 5 % of the task's best return: the budget let it
    converge, in the sense that its last quarter added little. A run that is still climbing, or
    one that first finds the task late, is not levelled off. The criterion is on training steps
    (surrogate agents train on model steps at a fixed real-data budget).

Units and rows are those of :mod:`koopman_pendulum.rl.units` and
:func:`koopman_pendulum.rl.report.summarize`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopman_pendulum.rl.config import (
    REFERENCE_METHODS,
    SURROGATE_METHODS,
    SWING_METHODS,
    TASK_METHODS,
)

__all__ = [
    "DEFAULT_REPS",
    "KOOPMAN_ROUTES",
    "MODEL_FREE_METHODS",
    "add_statistics",
    "bootstrap_interval",
    "group_units",
    "iqm",
    "iqm_interval",
    "performance_profiles",
    "reference_return",
    "route_ratios",
    "steps_ratio",
    "steps_to_target",
    "task_best_return",
    "unit_late_gain",
    "unit_steps_to",
]

#: Bootstrap replicates (rliable's default is 50 000; 10 000 gives the 2.5 % / 97.5 % quantiles
#: to about ±0.5 % of the spread, and takes milliseconds vectorized).
DEFAULT_REPS = 10_000
#: Last fraction of the training steps over which :func:`unit_late_gain` measures the gain, and
#: the gain (fraction of the task's best return) up to which a run has levelled off.
LATE_FRACTION = 0.25
LEVELLED_OFF_GAIN = 0.05
#: Methods trained on the real env (the denominators of :func:`steps_ratio`).
MODEL_FREE_METHODS: tuple[str, ...] = ("ppo", "sac")
#: The Koopman routes of :func:`route_ratios`: agents trained on the surrogate of an excitation
#: model or of the learned swing-up's model, the Koopman LQR (the swing-up's energy pumping with
#: its catch) and the Koopman MPC (the swing-up: the learned swing-up).
KOOPMAN_ROUTES: dict[str, tuple[str, ...]] = {
    "koopman_rl": tuple(m for m in SURROGATE_METHODS if m not in SWING_METHODS),
    # the agents on the surrogate of the learned swing-up's model: its data come from the
    # learned swing-up's MPC episodes, a route of its own
    "koopman_swing_rl": SWING_METHODS,
    "koopman_lqr": ("koopman_lqr", "energy_koopman_lqr"),
    "koopman_mpc": ("koopman_mpc",),
}


# -- estimators ---------------------------------------------------------------------------------
def iqm(scores: ArrayLike, axis: int | None = None) -> NDArray[np.float64] | float:
    """Interquartile mean: the mean after cutting ``int(0.25 n)`` values from each end.

    The definition of ``scipy.stats.trim_mean(·, 0.25)`` (rliable's ``aggregate_iqm``), without
    importing scipy.stats. ``axis=None`` pools everything. ``inf`` values sort last, so a censored
    run outside the middle half does not change the result; inside it, the IQM is ``inf``.
    """
    x = np.asarray(scores, dtype=np.float64)
    if axis is None:
        x, axis = x.ravel(), 0
    n = x.shape[axis]
    if n == 0:
        return math.nan
    cut = int(0.25 * n)
    middle = np.take(np.sort(x, axis=axis), np.arange(cut, n - cut), axis=axis)
    out = middle.mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _check_runs(scores: ArrayLike) -> NDArray[np.float64]:
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"scores must be (runs,) or (runs, tasks) with runs >= 1, got {x.shape}")
    if np.isnan(x).any():
        raise ValueError("scores contain NaN (a failed run should be dropped or scored)")
    return x


def bootstrap_interval(
    scores: ArrayLike,
    statistic: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    *,
    reps: int = DEFAULT_REPS,
    confidence: float = 0.95,
    seed: int = 0,
    quantile_method: str = "linear",
) -> tuple[Any, NDArray[np.float64]]:
    """Point estimate and percentile interval of a stratified bootstrap over runs.

    Parameters
    ----------
    scores : array (runs,) or (runs, tasks)
        One score per run (and task); runs are resampled with replacement within each task.
    statistic : callable
        ``(reps, runs, tasks) -> (reps, ...)``: the statistic of each replicate (vectorized; it
        is also called on ``scores[None]`` for the point estimate).
    reps : int
        Bootstrap replicates.
    confidence : float
        Interval coverage (0.95: the 2.5 % and 97.5 % quantiles).
    seed : int
        Seed of the resampling (the same seed gives the same interval).
    quantile_method : str
        ``numpy.quantile`` method (``"inverted_cdf"`` for statistics that can be ``inf``).

    Returns
    -------
    point, interval
        ``statistic(scores)`` and ``[low, high]`` (shape ``(2, ...)``).
    """
    x = _check_runs(scores)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if int(reps) < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    n, m = x.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(reps), n, m))  # per task (stratum): its own run draws
    resampled = np.take_along_axis(np.broadcast_to(x, (int(reps), n, m)), idx, axis=1)
    values = statistic(resampled)
    alpha = (1.0 - confidence) / 2.0
    with np.errstate(invalid="ignore"):
        interval = np.quantile(values, [alpha, 1.0 - alpha], axis=0, method=quantile_method)
    point = statistic(x[None])[0]
    return point, interval


def _iqm_per_replicate(resampled: NDArray[np.float64]) -> NDArray[np.float64]:
    flat = resampled.reshape(len(resampled), -1)
    return np.asarray(iqm(flat, axis=1))


def iqm_interval(
    scores: ArrayLike, *, reps: int = DEFAULT_REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[float, list[float]]:
    """IQM over runs (pooled over tasks) and its stratified-bootstrap percentile interval.

    Returns
    -------
    iqm, [low, high]
        ``inf`` entries (censored runs) propagate; the interval quantiles are then taken with
        ``"inverted_cdf"`` so that they stay observed replicate values.
    """
    x = _check_runs(scores)
    method = "inverted_cdf" if np.isinf(x).any() else "linear"
    point, ci = bootstrap_interval(
        x, _iqm_per_replicate, reps=reps, confidence=confidence, seed=seed, quantile_method=method
    )
    return float(point), [float(ci[0]), float(ci[1])]


def performance_profiles(
    score_dict: dict[str, ArrayLike],
    taus: ArrayLike,
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, dict[str, list[float]]]:
    """Score distributions ``P(score > τ)`` per method, with bootstrap bands (rliable's profile).

    Parameters
    ----------
    score_dict : {label: scores (runs,) or (runs, tasks)}
    taus : array (T,)
        Thresholds (e.g. returns 0-1000).

    Returns
    -------
    dict
        ``{label: {"tau": [...], "profile": [...], "low": [...], "high": [...]}}``.
    """
    t = np.asarray(taus, dtype=np.float64).ravel()

    def profile(resampled: NDArray[np.float64]) -> NDArray[np.float64]:
        flat = resampled.reshape(len(resampled), -1)
        return (flat[:, :, None] > t).mean(axis=1)

    out = {}
    for k, (label, scores) in enumerate(score_dict.items()):
        point, ci = bootstrap_interval(
            scores, profile, reps=reps, confidence=confidence, seed=seed + k
        )
        out[label] = {
            "tau": t.tolist(),
            "profile": point.tolist(),
            "low": ci[0].tolist(),
            "high": ci[1].tolist(),
        }
    return out


# -- sample efficiency --------------------------------------------------------------------------
def _checkpoints(unit: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(real steps, mean return) of a unit's evaluations in order (the final one if no curve)."""
    curve = unit.get("curve") or []
    if curve:
        steps = [r.get("real_steps", r.get("train_steps")) for r in curve]
        rets = [r.get("mean_return") for r in curve]
    elif unit.get("final"):
        steps, rets = [unit.get("real_steps") or 0], [unit["final"].get("mean_return")]
    else:
        return np.empty(0), np.empty(0)
    s = np.array([math.nan if v is None else v for v in steps], dtype=np.float64)
    r = np.array([math.nan if v is None else v for v in rets], dtype=np.float64)
    return s, r


def unit_steps_to(unit: dict[str, Any], target: float) -> float:
    """Real steps at the first evaluation of ``unit`` with mean return ≥ ``target`` (else inf)."""
    steps, rets = _checkpoints(unit)
    hit = np.flatnonzero(np.nan_to_num(rets, nan=-np.inf) >= target)
    return float(steps[hit[0]]) if hit.size else math.inf


def unit_late_gain(unit: dict[str, Any], tail: float = LATE_FRACTION) -> float:
    """Best return over the checkpoints in the last ``tail`` of the training steps minus the best
    before them (NaN for a unit with fewer than one checkpoint on each side, e.g. a controller).
    """
    if not 0.0 < tail < 1.0:
        raise ValueError(f"tail must be in (0, 1), got {tail}")
    curve = unit.get("curve") or []
    steps = np.array([r.get("train_steps", math.nan) for r in curve], dtype=np.float64)
    rets = np.array([r.get("mean_return", math.nan) for r in curve], dtype=np.float64)
    ok = np.isfinite(steps) & np.isfinite(rets)
    steps, rets = steps[ok], rets[ok]
    if steps.size < 2:
        return math.nan
    late = steps > (1.0 - tail) * steps.max()
    if late.all() or not late.any():
        return math.nan
    return float(rets[late].max() - rets[~late].max())


def task_best_return(units: Iterable[dict[str, Any]], task: str) -> float:
    """Best mean evaluation return of any unit of ``task`` (checkpoints and finals; NaN if none)."""
    best = -math.inf
    for u in units:
        if u.get("task") != task:
            continue
        _, rets = _checkpoints(u)
        if rets.size and np.isfinite(rets).any():
            best = max(best, float(np.nanmax(rets)))
    return best if math.isfinite(best) else math.nan


def steps_to_target(
    units: Sequence[dict[str, Any]],
    target: float,
    *,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> tuple[float, list[float], list[float]]:
    """IQM over runs of the real steps to ``target`` with its bootstrap interval.

    Returns
    -------
    iqm, [low, high], per-run steps
        ``inf`` for censored runs (see the module docstring).
    """
    per_run = [unit_steps_to(u, target) for u in units]
    if not per_run:
        return math.nan, [math.nan, math.nan], []
    point, ci = iqm_interval(per_run, reps=reps, seed=seed)
    return point, ci, per_run


# -- the summary rows ---------------------------------------------------------------------------
def group_units(
    units: Iterable[dict[str, Any]],
) -> dict[tuple[str, str, int | None], list[dict[str, Any]]]:
    """Units with a result (``final``), by ``(task, method, n_real)`` (the summary rows' key)."""
    groups: dict[tuple[str, str, int | None], list[dict[str, Any]]] = {}
    for u in units:
        if u.get("final"):
            groups.setdefault((u["task"], u["method"], u.get("n_real")), []).append(u)
    return groups


def add_statistics(
    rows: list[dict[str, Any]],
    units: Sequence[dict[str, Any]],
    *,
    fraction: float = 0.95,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Add the rliable statistics to the summary rows (in place; the rows are also returned).

    Each row (``task``, ``method``, ``n_real``) gains, over its seeds' units:

    ``iqm``, ``iqm_ci``
        IQM of the final real-env mean returns and its 95 % stratified-bootstrap ``[low, high]``.
    ``steps_target``
        ``fraction`` × the task's best return (:func:`task_best_return`).
    ``steps_to_95``, ``steps_to_95_ci``
        IQM of the real steps to ``steps_target`` and its interval (``inf`` → ``null`` in JSON:
        not reached).
    ``late_gain``, ``levelled_off``
        Per run, :func:`unit_late_gain` (in seed order; ``None`` for a run without a curve), and
        ``[k, n]``: k of the n runs with a curve gained at most ``LEVELLED_OFF_GAIN`` × the task's
        best return in their last quarter.
    ``n_runs``
        Runs behind the numbers.

    The bootstrap seed is ``seed`` for every row, so a row's numbers do not depend on the others.
    """
    groups = group_units(units)
    best = {r["task"]: task_best_return(units, r["task"]) for r in rows}
    for row in rows:
        us = groups.get((row["task"], row["method"], row.get("n_real")), [])
        target = fraction * best[row["task"]]
        row["n_runs"] = len(us)
        row["steps_target"] = target
        if not us:
            row.update(iqm=math.nan, iqm_ci=[math.nan, math.nan])
            row.update(steps_to_95=math.nan, steps_to_95_ci=[math.nan, math.nan])
            row.update(late_gain=[], levelled_off=[0, 0])
            continue
        row["iqm"], row["iqm_ci"] = iqm_interval(
            [u["final"]["mean_return"] for u in us], reps=reps, seed=seed
        )
        steps, ci, _ = steps_to_target(us, target, reps=reps, seed=seed)
        row["steps_to_95"], row["steps_to_95_ci"] = steps, ci
        ordered = sorted(us, key=lambda u: -1 if u.get("seed") is None else u["seed"])
        gains = [unit_late_gain(u) for u in ordered]
        measured = [g for g in gains if math.isfinite(g)]
        bar = LEVELLED_OFF_GAIN * abs(best[row["task"]])
        row["late_gain"] = [g if math.isfinite(g) else None for g in gains]
        row["levelled_off"] = [sum(g <= bar for g in measured), len(measured)]
    return rows


# -- the Koopman-route / model-free step ratio ---------------------------------------------
def _route_steps(units: Sequence[dict[str, Any]], method: str, target: float) -> dict[Any, float]:
    """Per seed: the fewest real steps at which ``method`` reaches ``target`` over its units
    (for a Koopman method, over its data budgets N; inf if none does)."""
    out: dict[Any, float] = {}
    for u in units:
        if u.get("method") == method and u.get("final"):
            out[u["seed"]] = min(out.get(u["seed"], math.inf), unit_steps_to(u, target))
    return out


def steps_ratio(
    units: Sequence[dict[str, Any]],
    task: str,
    koopman_methods: Sequence[str],
    *,
    model_free: Sequence[str] = MODEL_FREE_METHODS,
    target: float | None = None,
    fraction: float = 0.95,
    reps: int = DEFAULT_REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, Any]:
    """Koopman-route real steps / best model-free real steps to the same return, with an interval.

    For each method, a run's steps are the real steps at which it first reaches ``target``
    (Koopman methods: the smallest data budget N whose policy reaches it; model-free: the first
    checkpoint). The route's value is the IQM over seeds; the best Koopman method and the best
    model-free method are the ones with the lowest IQM (ties: the first listed). The interval
    resamples the seeds of the two chosen methods independently and takes the percentiles of
    the ratio of their IQMs (``inverted_cdf``: ``inf`` and ``0`` stay possible). A ratio below 1
    with an upper bound below 1 means the Koopman route needs fewer real steps.

    Parameters
    ----------
    units : the rl job's units (every method and N of the task)
    task : str
    koopman_methods : methods of the Koopman route to consider (e.g. ``["koopman_relift_sac"]``)
    model_free : model-free methods (default ``("ppo", "sac")``)
    target : float, optional
        Return to reach; default ``fraction`` × :func:`task_best_return`.

    Returns
    -------
    dict
        ``{"task", "target", "ratio", "ratio_ci", "ratio_upper_bound", "koopman": {"method",
        "steps", "steps_ci", "per_seed", "censored", "max_real_steps"}, "model_free": {...}}``:
        ``inf`` where a route does not reach the target, ``censored`` the fraction of its seeds
        that do not; when the model-free IQM is ``inf`` the ratio reads 0 and
        ``ratio_upper_bound`` (Koopman steps / the model-free runs' real steps) is what is known.
    """
    units = [u for u in units if u.get("task") == task]
    if target is None:
        target = fraction * task_best_return(units, task)
    if not math.isfinite(target):
        raise ValueError(f"no finite target return for task {task!r} (no evaluated units)")

    def best_of(methods: Sequence[str]) -> dict[str, Any]:
        best: dict[str, Any] | None = None
        for m in methods:
            per_seed = _route_steps(units, m, target)
            if not per_seed:
                continue
            steps = np.array(list(per_seed.values()))
            point, ci = iqm_interval(steps, reps=reps, confidence=confidence, seed=seed)
            cand = {
                "method": m,
                "steps": point,
                "steps_ci": ci,
                "per_seed": per_seed,
                "censored": float(np.mean(np.isinf(steps))),
                "max_real_steps": max(
                    float(u.get("real_steps") or 0) for u in units if u.get("method") == m
                ),
            }
            # Among methods that all never reach the target, the one trained on the fewest real
            # steps: its budget is the only lower bound known for every model-free method.
            tie_unreached = (
                best is not None
                and math.isinf(point)
                and math.isinf(best["steps"])
                and cand["max_real_steps"] < best["max_real_steps"]
            )
            if best is None or point < best["steps"] or tie_unreached:
                best = cand
        if best is None:
            raise ValueError(f"no evaluated units of {list(methods)} for task {task!r}")
        return best

    koop, free = best_of(koopman_methods), best_of(model_free)
    rng = np.random.default_rng(seed)

    def replicates(per_seed: dict[Any, float]) -> NDArray[np.float64]:
        x = np.array(list(per_seed.values()), dtype=np.float64)
        idx = rng.integers(0, len(x), size=(int(reps), len(x)))
        return np.asarray(iqm(x[idx], axis=1))

    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = replicates(koop["per_seed"]) / replicates(free["per_seed"])
        point = koop["steps"] / free["steps"] if free["steps"] else math.inf
    ratios = ratios[~np.isnan(ratios)]  # inf/inf: both censored in a replicate, no information
    alpha = (1.0 - confidence) / 2.0
    ci = (
        np.quantile(ratios, [alpha, 1.0 - alpha], method="inverted_cdf")
        if ratios.size
        else np.array([math.nan, math.nan])
    )
    # Model-free runs that never reach the target make the ratio 0 (k / inf): then all that is
    # known is ratio < Koopman steps / the real steps the model-free runs trained.
    upper = koop["steps"] / free["max_real_steps"] if free["max_real_steps"] else math.inf
    return {
        "task": task,
        "target": float(target),
        "ratio": float(point),
        "ratio_ci": [float(ci[0]), float(ci[1])],
        "ratio_upper_bound": float(upper) if math.isinf(free["steps"]) else None,
        "koopman": koop,
        "model_free": free,
    }


def reference_return(units: Iterable[dict[str, Any]], task: str) -> float:
    """The final mean return of the task's classical reference unit
    (:data:`~koopman_pendulum.rl.config.REFERENCE_METHODS`; NaN if it was not run)."""
    for u in units:
        if u.get("task") == task and u.get("method") == REFERENCE_METHODS.get(task):
            if u.get("final"):
                return float(u["final"]["mean_return"])
    return math.nan


def route_ratios(
    units: Sequence[dict[str, Any]],
    tasks: Iterable[str],
    *,
    to_reference: bool = False,
    **kwargs: Any,
) -> dict[str, dict[str, dict[str, Any]]]:
    """:func:`steps_ratio` of every task and Koopman route (:data:`KOOPMAN_ROUTES`), for
    ``results.json``: ``{task: {route: result}}``; a route without units gives
    ``{"error": message}`` instead, a route none of whose methods the task has is left out
    (keywords: :func:`steps_ratio`'s).

    ``to_reference=True`` measures the steps to the return of the task's classical reference
    (:func:`reference_return`: as good as the textbook controller) instead of 95 % of the best;
    a task whose reference was not run gives ``{}``.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for task in tasks:
        out[task] = {}
        kw = dict(kwargs)
        if to_reference:
            kw["target"] = reference_return(units, task)
            if not math.isfinite(kw["target"]):
                continue
        for route, methods in KOOPMAN_ROUTES.items():
            if not set(methods) & set(TASK_METHODS.get(task, methods)):
                continue  # a route of another task (the learned swing-up's models)
            try:
                out[task][route] = steps_ratio(units, task, methods, **kw)
            except ValueError as exc:
                out[task][route] = {"error": str(exc)}
    return out
