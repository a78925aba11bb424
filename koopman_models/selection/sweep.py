r"""Sweep of bases (families × p × q × options) with deduplication and stability-aware selection.

The one selection engine of the project, in small modules:

- :mod:`koopman_models.selection.grid`: grid expansion; grid points with the same index set
  (for the same family and options) are one candidate, fitted once, as the paper does;
- :mod:`koopman_models.selection.candidate`: evaluation of one candidate (fit on ``train``,
  validation errors, the instability criterion, the optional ``extra_scores`` hook);
- :mod:`koopman_models.selection.rule`: the rule "smallest validation ``criterion`` among the
  stable candidates, first in grid order on ties"
  (:func:`~koopman_models.selection.rule.select_best`, usable on any table rows); if no model is
  stable, the least diverging one (:func:`~koopman_models.selection.rule.select_least_diverging`)
  with a warning;
- :mod:`koopman_models.model_factory`: :func:`~koopman_models.model_factory.make_model`, the
  estimator of a grid configuration;
- :mod:`koopman_models.selection.result`: :class:`SweepResult` and its CSV / markdown export.

:func:`sweep` is :func:`sweep_plan` (the grid built and every argument checked, nothing fitted)
followed by :func:`run_sweep` (the fits and the selection).

Every distinct basis is fitted on ``train`` and judged on ``validation`` only; the test set is
never an argument (held-out scores can be added to the rows with ``extra_scores``).

The default grid (:data:`DEFAULT_VARIANTS`)
-------------------------------------------
The default grid holds bilinear fits with the re-lifted predictor in append and replace mode, each
with the clipping margins :data:`DEFAULT_RELIFT_MARGINS` (0.25, 1.0, 3.0): the cart's force enters
:math:`\dot\omega` through :math:`\cos\theta`, which only the bilinear terms represent, and
re-lifting with clipping bounds every rollout (the lifted rollouts of the bilinear fits diverge,
:math:`\rho(A) \approx 1.4`); the larger margins let rollouts that leave the training range be
predicted there, and the 10× rule rejects those whose bound lies outside the box. 6 variants,
119 distinct bases each with ``trig=[2]`` over the seven families (:data:`DEFAULT_FAMILIES`):
714 candidates, 238 fits (the margins share one fit).
The plain fits (``inputs="linear"``, lifted predictor) are not in it: they were selected in
none of the benchmark's cells and made up most of the stability checks; an explicit ``inputs`` /
``predictor`` grid (e.g. ``inputs=["linear"]``) still fits them. Re-lifted candidates whose
bilinear regressors outnumber the snapshot pairs (large ``d``) are error rows ("too few snapshot
pairs"), refused before any allocation. Measurements of the grid (accuracy against pykoop, cost,
the margins): ``docs/benchmarks.md``, "The default sweep grid".

Parallelism and determinism
---------------------------
The distinct fits run through :class:`joblib.Parallel` (``n_jobs``, loky processes), in grid
order (``return_as="generator"``, ordered), with a ``tqdm`` bar. Every evaluation runs with one
BLAS thread (:mod:`koopman_models.blas_threads`): the fits are small, extra threads only
oversubscribe the cores, and the ill-conditioned fits would otherwise amplify the rounding of
another thread count (~1e-5 in ``ρ``); so the table does not depend on ``n_jobs`` (apart from
``fit_time``). The winner is refitted in the calling process (one extra fit) unless
``keep_models=True``.
"""

from __future__ import annotations

import inspect
import itertools
import math
import time
import warnings
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from koopman_models.bases.polynomials import FAMILIES, get_family
from koopman_models.checks import check_choice, is_integer
from koopman_models.data import Trajectory
from koopman_models.io.store import trajectory_set
from koopman_models.model_factory import make_model
from koopman_models.params import (
    INPUT_MODELS,
    PRUNE_VARIANTS,
    RENAMED_STABILIZE,
    STABILIZE_METHODS,
    STABLE_FIT_METHODS,
    TRIG_MODES,
    check_predictor,
    check_relift_margin,
)
from koopman_models.selection.candidate import (
    DEFAULT_STRESS,
    Candidate,
    ExtraScores,
    StabilityRule,
    check_group,
    evaluate_group,
)
from koopman_models.selection.grid import Grid, grid_values, table_row
from koopman_models.selection.result import TABLE_COLUMNS, SweepResult
from koopman_models.selection.rule import CRITERIA, select_best, select_least_diverging

__all__ = [
    "CRITERIA",
    "DEFAULT_FAMILIES",
    "DEFAULT_P",
    "DEFAULT_Q",
    "DEFAULT_RELIFT_MARGINS",
    "DEFAULT_STRESS",
    "DEFAULT_VARIANTS",
    "FAMILIES",
    "SWEEP_FIT_KEYWORDS",
    "TABLE_COLUMNS",
    "SweepPlan",
    "SweepResult",
    "check_in_order",
    "evaluate_all",
    "fit_key",
    "make_model",
    "run_sweep",
    "score_value",
    "select_best",
    "sweep",
    "sweep_plan",
]

#: Families of a sweep: all seven. Without pruning (the default grid) they span the same
#: functions (a p-q set is downward closed), yet their fits differ where the embedding is nearly
#: collinear (append mode on small swings: θ, sin θ, cos θ), through the dependent-column
#: detection and the conditioning of each basis. Measured on the paper protocol, seed 10:
#: Hermite and Laguerre p = 4, q = 0.9, append mode reach validation ε 0.0064 where the other
#: five give 0.0152 (test 0.0006 against 0.0014), and Legendre alone selects a model with test
#: ε 0.0075 (1.23x pykoop) against 0.0006 for the seven.
DEFAULT_FAMILIES: tuple[str, ...] = FAMILIES
DEFAULT_P: tuple[int, ...] = (2, 3, 4, 5)
DEFAULT_Q: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
#: Clipping margins of the re-lifted candidates (in units of the scaled training range, which is
#: [-1, 1]): 0.25 keeps the 10× rollouts close to the data; 1.0 and 3.0 let rollouts that swing
#: beyond the training range be predicted there. Measured (bilinear Legendre p = 4 q = 1, replace
#: mode, validation ε): paper protocol seed 7, 0.0029 / 0.00023 / 0.00023 at 0.25 / 1 / 2; seed
#: 11 (training swings ≤ 0.52 rad, validation 1.2 rad), 0.155 / 0.088 / 0.016 at 0.25 / 1 / 3.
#: On data inside the training range the margin changes nothing but the 10× deviation, which
#: the rule checks (resonant seed 7: 0.76 / 155 widths at 0.25 / 1, so 0.25 is kept there).
DEFAULT_RELIFT_MARGINS: tuple[float, ...] = (0.25, 1.0, 3.0)
#: ``(trig_mode, inputs, predictor)`` of the default grid (``trig_mode``, ``inputs`` and
#: ``predictor`` all left None): the bilinear re-lifted fits in both trig modes (measurements in
#: the module docstring; the plain fits are left out there).
DEFAULT_VARIANTS: tuple[tuple[str, str, str], ...] = (
    ("append", "bilinear", "relifted"),
    ("replace", "bilinear", "relifted"),
)


def sweep(
    train: Any,
    validation: Any,
    families: Sequence[str] | str = DEFAULT_FAMILIES,
    p: Sequence[int] | int = DEFAULT_P,
    q: Sequence[float] | float = DEFAULT_Q,
    trig: Sequence[int] | None = None,
    *,
    trig_mode: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    predictor: Sequence[str] | str | None = None,
    relift_margin: Sequence[float | None] | float | None = DEFAULT_RELIFT_MARGINS,
    alpha: Sequence[float] | float = (0.0,),
    prune: Sequence[str | None] | str | None = None,
    stabilize: Sequence[str | None] | str | None = None,
    family_params: Mapping[str, Mapping[str, float]] | None = None,
    full_tensor: bool = False,
    criterion: str = "mean_abs",
    long_horizon: int = 10,
    divergence_factor: float = 10.0,
    radius_tol: float = 1e-3,
    stress: Sequence[str] | str | None = None,
    check_all: bool | None = None,
    max_observables: int | None = None,
    n_jobs: int = 1,
    progress: bool = True,
    keep_models: bool = False,
    model_kw: Mapping[str, Any] | None = None,
    extra_scores: ExtraScores | None = None,
    fit_kw: Mapping[str, Any] | None = None,
) -> SweepResult:
    r"""Fit every distinct basis of a grid and select on validation rollouts.

    Parameters
    ----------
    train, validation : trajectories
        Anything :func:`koopman_models.data.as_trajectories` accepts (same ``n``, ``r``, ``dt``),
        or a :class:`koopman_models.io.store.TrajectoryStore` (read a window at a time by the
        blocked fits of ``fit_kw={"block_rows": ...}``, the stability rule and the validation
        scores). Selection uses ``validation`` only.
    families : sequence of str, default all seven (:data:`DEFAULT_FAMILIES`)
    p : sequence of int, default (2, 3, 4, 5)
    q : sequence of float, default (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
        Ignored with ``full_tensor=True``.
    trig : sequence of int, optional
        Angle states for the trigonometric embedding (e.g. ``[2]``), one option for the whole grid.
    trig_mode, inputs, predictor : value or sequence of values, optional
        Grid dimensions of :class:`koopman_models.pq_edmd.PQEDMD` (``"append"`` / ``"replace"``,
        ``"linear"`` / ``"bilinear"``, ``"lifted"`` / ``"relifted"``). When none of the option
        dimensions ``trig_mode``, ``inputs``, ``predictor``, ``prune``, ``stabilize`` is given
        (all None, the default), the grid is the recommended one: the :data:`DEFAULT_VARIANTS`
        (bilinear re-lifted fits in append and replace mode), without pruning or stabilisation.
        A caller who gives any of them gets exactly the product of the given dimensions, the
        others at the plain values ``"append"``, ``"linear"``, ``"lifted"``, no pruning, no
        stabilisation (so ``stabilize=[None, "clip"]`` sweeps plain lifted fits only;
        add ``inputs=["linear", "bilinear"]`` etc. to widen it).
    relift_margin : value or sequence of values, default (0.25, 1.0, 3.0)
        Clipping margins of the re-lifted candidates (None: no clipping); lifted candidates do
        not depend on it (fitted once). Both defaults bound every rollout; the validation rule
        chooses (:data:`DEFAULT_RELIFT_MARGINS`).
    alpha : value or sequence of values, default (0.0,)
    prune, stabilize : value or sequence of values, optional
        Further grid dimensions passed to :class:`koopman_models.pq_edmd.PQEDMD` (``prune``: None,
        "robust", "paper"; ``stabilize``: None or a method of
        :mod:`koopman_models.fit.stability`); None: not given (no pruning / stabilisation), a
        sequence such as ``[None]`` is an explicit grid (see ``trig_mode``).
    family_params : dict of family name to dict, optional
        E.g. ``{"jacobi": {"a": 5, "b": 3}}``; families not listed use their defaults.
    full_tensor : bool, default False
        Traditional-EDMD index sets ``α_j ≤ p`` instead of p-q sets.
    criterion : {"mean_abs", "max_abs"}, default "mean_abs"
        Validation error minimised by the selection (ε or ε_M).
    long_horizon : int, default 10
        Stress rollout length as a multiple of its trajectory's length (inputs repeated).
    divergence_factor : float, default 10
        Stress rollouts must stay within this many state widths of the data's centre; the
        ``trig`` states count as angles, their distance taken on the circle
        (:mod:`koopman_models.selection.candidate`).
    radius_tol : float, default 1e-3
        Spectral radii up to ``1 + radius_tol`` count as stable.
    stress : str or sequence of str, optional
        Sources of the stress rollouts of the stability rule
        (:data:`koopman_models.selection.candidate.STRESS_SOURCES`): the validation and training
        trajectories' first states with their inputs repeated ``long_horizon`` times, and both
        with the inputs' sign flipped. Training and validation data only. None (default): all
        three for the recommended grid (no option dimension given, see ``trig_mode``), the
        validation trajectories alone for an explicit grid (e.g. for data of
        an open-loop unstable plant, whose faithful models leave the box under the training
        inputs repeated).
    check_all : bool, optional
        True: every candidate gets the stability verdict (``status`` ``"ok"`` / ``"diverged"``
        / ``"unstable"``). False: the stress rollouts run in the order of the validation error
        until a candidate passes, the others keep ``status="unchecked"`` (same selection, a
        fraction of the cost; :mod:`koopman_models.selection.sweep`). None (default): True when
        ``extra_scores`` is given (per-candidate analyses want every verdict), else False.
    max_observables : int, optional
        Passed to the model (larger bases are refused before allocation and get an error row).
    n_jobs : int, default 1
        joblib workers (``-1``: all cores).
    progress : bool, default True
        Show a tqdm progress bar (on a terminal only: none when stderr is redirected).
    keep_models : bool, default False
        Keep every fitted model in ``result.models`` (otherwise only the best, refitted).
    model_kw : dict, optional
        Further keyword arguments of :class:`~koopman_models.pq_edmd.PQEDMD` (e.g. ``scaling``).
    extra_scores : callable, optional
        ``extra_scores(model, row) -> Mapping[str, Any]``, run in the worker on every fitted
        model (unstable ones too; not on failed fits) right after its evaluation; ``row`` is the
        candidate's model configuration and evaluation columns. Its items are added to that
        candidate's table row (after :data:`TABLE_COLUMNS`; they never enter the selection),
        e.g. held-out test scores computed in parallel with the fits. It must be picklable for
        ``n_jobs != 1`` (a module-level function or a :func:`functools.partial` of one), must not
        return a key of :data:`TABLE_COLUMNS` (ValueError), and its exceptions fail the sweep.
    fit_kw : dict, optional
        Keywords of :meth:`~koopman_models.pq_edmd.PQEDMD.fit` for every fit
        (:data:`SWEEP_FIT_KEYWORDS`: ``block_rows``, the blocked fit in memory independent of
        the number of pairs; with ``n_jobs=1`` the fits of a basis that differ only after the
        reduction share one lifted block stream).

    Returns
    -------
    SweepResult
        ``best`` is never None: without a stable candidate it is the least diverging one
        (smallest 10× deviation, then validation error; ``best_row["selected_as"] ==
        "least_diverging"``, ``best_row["status"]`` its own status), with a warning.

    Raises
    ------
    ValueError
        Missing or invalid ``train``/``validation`` (or different ``n``/``r``/``dt``), an empty
        grid, an unknown criterion, ``inputs``, ``predictor`` or ``trig_mode``, a negative or
        non-finite ``relift_margin``, invalid ``long_horizon``/``n_jobs``; when every fit failed
        (the message lists the errors).

    Examples
    --------
    >>> res = sweep(train, validation, families=["laguerre"], p=[2, 3], trig=[2])  # doctest: +SKIP
    >>> print(res.best_row["family"], res.to_markdown())  # doctest: +SKIP
    """
    options = dict(locals())  # the grid and rule arguments: sweep's signature is their one list
    t_start = time.perf_counter()
    for name in ("train", "validation", "progress", "keep_models"):
        del options[name]
    tr, va = _checked_data(train, validation)
    plan = _plan(tr[0].n_states, options)
    return run_sweep(plan, tr, va, progress=progress, keep_models=keep_models, t_start=t_start)


@dataclass(frozen=True)
class SweepPlan:
    """A checked sweep before any fit: its grid, the distinct candidates and the rule's options.

    Built by :func:`sweep_plan` (the arguments of :func:`sweep`, checked), run by
    :func:`run_sweep`.
    """

    n_states: int
    grid: Grid
    candidates: list[Candidate]
    rows: list[dict[str, Any]]
    configs: list[dict[str, Any]]
    model_kw: dict[str, Any]
    fit_kw: dict[str, Any]
    criterion: str
    long_horizon: int
    divergence_factor: float
    radius_tol: float
    stress: tuple[str, ...]
    check_all: bool
    n_jobs: int
    extra_scores: ExtraScores | None

    def settings(self) -> dict[str, Any]:
        """The sweep's settings as :attr:`SweepResult.settings` records them."""
        grid = self.grid
        return {
            "families": grid.families,
            "p": grid.p,
            "q": grid.q,
            "trig": grid.trig,
            "trig_mode": tuple(dict.fromkeys(v["trig_mode"] for v in grid.variants)),
            "variants": grid.variants,
            "alpha": grid.alpha,
            "prune": grid.prune,
            "stabilize": grid.stabilize,
            "family_params": grid.family_params,
            "full_tensor": grid.full_tensor,
            "criterion": self.criterion,
            "long_horizon": self.long_horizon,
            "divergence_factor": self.divergence_factor,
            "radius_tol": self.radius_tol,
            "stress": self.stress,
            "angles": tuple(grid.trig or ()),
            "check_all": self.check_all,
            "n_jobs": self.n_jobs,
            "model_kw": self.model_kw,
            "fit_kw": self.fit_kw,
            "extra_scores": self.extra_scores,
        }


def sweep_plan(n_states: int, **options: Any) -> SweepPlan:
    """The grid of :func:`sweep` for data of ``n_states`` states, checked and expanded into its
    distinct candidates; nothing is fitted.

    ``options`` are :func:`sweep`'s grid and rule keywords (``families``, ``p``, ``q``, ``trig``,
    ``inputs``, ..., ``extra_scores``; its defaults for the others). ValueError as :func:`sweep`,
    and for a keyword :func:`sweep` does not take.
    """
    try:
        bound = inspect.signature(sweep).bind(None, None, **options)
    except TypeError as exc:
        raise ValueError(f"sweep_plan: {exc}") from None
    bound.apply_defaults()
    args = dict(bound.arguments)
    for name in ("train", "validation", "progress", "keep_models"):
        del args[name]
    return _plan(n_states, args)


def _plan(n_states: int, a: Mapping[str, Any]) -> SweepPlan:
    """:func:`sweep_plan` on the complete arguments ``a`` of :func:`sweep`."""
    criterion, long_horizon, n_jobs = a["criterion"], a["long_horizon"], a["n_jobs"]
    divergence_factor, radius_tol = a["divergence_factor"], a["radius_tol"]
    extra_scores, stress, full_tensor = a["extra_scores"], a["stress"], a["full_tensor"]
    trig, check_all, model_kw = a["trig"], a["check_all"], a["model_kw"]
    trig_mode, inputs, predictor = a["trig_mode"], a["inputs"], a["predictor"]
    prune, stabilize, family_params = a["prune"], a["stabilize"], a["family_params"]
    max_observables = a["max_observables"]
    _check_run_options(criterion, long_horizon, divergence_factor, radius_tol, n_jobs)
    if extra_scores is not None and not callable(extra_scores):
        raise ValueError(
            f"extra_scores must be a callable (model, row) -> dict, got {extra_scores!r}"
        )
    recommended = all(v is None for v in (trig_mode, inputs, predictor, prune, stabilize))
    if stress is None:
        stress = DEFAULT_STRESS if recommended else ("validation",)
    grid = Grid(
        families=grid_values(a["families"]),
        p=grid_values(a["p"]),
        q=(None,) if full_tensor else grid_values(a["q"]),
        variants=_variants(trig_mode, inputs, predictor, a["relift_margin"], recommended),
        alpha=grid_values(a["alpha"]),
        prune=grid_values(prune),
        stabilize=grid_values(stabilize),
        trig=None if trig is None else [int(i) for i in grid_values(trig)],
        family_params={k: dict(v) for k, v in (family_params or {}).items()},
        full_tensor=bool(full_tensor),
    )
    _check_grid(grid)
    mkw = dict(model_kw or {})
    if max_observables is not None:
        mkw["max_observables"] = int(max_observables)
    index_tol = float(mkw.get("index_tol", 1e-9))
    linear = mkw.get("linear_states")
    candidates, rows = grid.expand(n_states, mkw.get("functions"), index_tol, linear)
    return SweepPlan(
        n_states=int(n_states),
        grid=grid,
        candidates=candidates,
        rows=rows,
        configs=[{**c.config, **mkw} for c in candidates],
        model_kw=mkw,
        fit_kw=_checked_fit_kw(a["fit_kw"]),
        criterion=criterion,
        long_horizon=int(long_horizon),
        divergence_factor=float(divergence_factor),
        radius_tol=float(radius_tol),
        stress=grid_values(stress),
        check_all=extra_scores is not None if check_all is None else bool(check_all),
        n_jobs=int(n_jobs),
        extra_scores=extra_scores,
    )


#: Keywords of ``PQEDMD.fit`` a sweep passes on (``fit_kw``): ``client`` (a
#: ``distributed.Client``) reduces the blocked fits' blocks on its cluster.
SWEEP_FIT_KEYWORDS: tuple[str, ...] = ("block_rows", "client")


def _checked_fit_kw(fit_kw: Mapping[str, Any] | None) -> dict[str, Any]:
    kw = dict(fit_kw or {})
    unknown = sorted(set(kw) - set(SWEEP_FIT_KEYWORDS))
    if unknown:
        raise ValueError(f"fit_kw: unknown {unknown}; a sweep passes {SWEEP_FIT_KEYWORDS}")
    rows = kw.get("block_rows")
    if rows is not None and (not is_integer(rows) or rows < 1):
        raise ValueError(f"fit_kw: block_rows must be a positive integer, got {rows!r}")
    return kw


def _run_fit_kw(plan: SweepPlan) -> dict[str, Any]:
    """The plan's ``fit_kw`` for this run: blocked fits in this process share their
    reductions (one lifted block stream per basis across margins and variants)."""
    kw = dict(plan.fit_kw)
    if kw.get("block_rows") is not None and plan.n_jobs == 1:
        kw["reductions"] = {}
    return kw


def _check_run_options(
    criterion: str, long_horizon: Any, divergence_factor: Any, radius_tol: Any, n_jobs: Any
) -> None:
    check_choice(criterion, CRITERIA, "criterion")
    if not is_integer(long_horizon) or long_horizon < 1:
        raise ValueError(f"long_horizon must be an integer >= 1, got {long_horizon!r}")
    if not divergence_factor > 0 or not radius_tol >= 0:
        raise ValueError("divergence_factor must be > 0 and radius_tol >= 0")
    if not is_integer(n_jobs) or n_jobs == 0:
        raise ValueError(f"n_jobs must be a non-zero integer, got {n_jobs!r}")


def _check_grid(grid: Grid) -> None:
    """An empty dimension, an unknown family, family parameter or option value fails the sweep
    at once, not every fit of it one by one."""
    empty = grid.empty_dimensions()
    if empty:
        raise ValueError(f"empty sweep grid: no values for {', '.join(empty)}")
    unknown = set(grid.family_params) - set(grid.families)
    if unknown:
        raise ValueError(f"family_params for families not in the sweep: {sorted(unknown)}")
    for fam in grid.families:
        get_family(fam, **grid.family_params.get(fam, {}))
    for name, values, allowed in (
        ("prune", grid.prune, PRUNE_VARIANTS),
        (
            "stabilize",
            grid.stabilize,
            (*STABLE_FIT_METHODS, *STABILIZE_METHODS, *RENAMED_STABILIZE),
        ),
    ):
        bad = [v for v in values if v is not None and v not in allowed]
        if bad:
            raise ValueError(f"{name} must be None or one of {allowed}, got {bad[0]!r}")


def run_sweep(
    plan: SweepPlan,
    train: Any,
    validation: Any,
    *,
    progress: bool = True,
    keep_models: bool = False,
    t_start: float | None = None,
) -> SweepResult:
    """Fit every candidate of ``plan`` on ``train``, judge it on ``validation`` (anything
    :func:`koopman_models.data.as_trajectories` accepts, or a store) and select: :func:`sweep`'s
    run."""
    t_start = time.perf_counter() if t_start is None else t_start
    tr, va = _checked_data(train, validation)
    if tr[0].n_states != plan.n_states:
        raise ValueError(f"the plan is for {plan.n_states} states, the data have {tr[0].n_states}")
    rule = StabilityRule.for_data(
        tr,
        va,
        stress=plan.stress,
        long_horizon=plan.long_horizon,
        divergence_factor=plan.divergence_factor,
        radius_tol=plan.radius_tol,
        angles=tuple(plan.grid.trig or ()),  # the trig states are angles: deviations on the circle
    )
    configs = plan.configs
    fit_kw = _run_fit_kw(plan)
    results = evaluate_all(
        configs, [c.n_initial for c in plan.candidates], tr, va, rule,
        keep_models=bool(keep_models), extra_scores=plan.extra_scores, reserved=TABLE_COLUMNS,
        judge=plan.check_all, n_jobs=plan.n_jobs, progress=progress, fit_kw=fit_kw,
    )  # fmt: skip
    table: list[dict[str, Any]] = []
    models: dict[int, Any] = {}
    for cid, (cand, (res, extra, model)) in enumerate(zip(plan.candidates, results, strict=True)):
        row = table_row(cid, cand, res)
        row.update(extra)
        table.append(row)
        if model is not None:
            models[cid] = model
    checked: dict[int, Any] = {}
    if not plan.check_all:  # the stress rollouts of the candidates in the selection's order only
        checked = check_in_order(
            table, configs, tr, rule, models, plan.criterion, plan.n_jobs, fit_kw
        )
    best_row = _selected_row(table, plan.criterion)
    cid = best_row["id"]
    if cid not in models:
        models[cid] = checked[cid] if cid in checked else make_model(configs[cid]).fit(tr, **fit_kw)
    return SweepResult(
        best=models[cid],
        best_row=best_row,
        table=table,
        rows=plan.rows,
        models=models,
        criterion=plan.criterion,
        settings=plan.settings(),
        elapsed=time.perf_counter() - t_start,
        configs=configs,
    )


def _selected_row(table: list[dict[str, Any]], criterion: str) -> dict[str, Any]:
    """The selected row, marked: the best stable one, else the least diverging (with a warning);
    ValueError when every fit failed."""
    best_row = select_best(table, criterion)
    if best_row is not None:
        best_row["selected_as"] = "stable"
    else:
        best_row = select_least_diverging(table, criterion)
        if best_row is None:
            errors = sorted({r["error"] for r in table})
            raise ValueError(f"every fit of the sweep ({len(table)} bases) failed: {errors}")
        best_row["selected_as"] = "least_diverging"
        n_bad = sum(1 for r in table if r["status"] in ("unstable", "diverged"))
        warnings.warn(
            f"no stable candidate among {len(table)} bases ({n_bad} unstable or diverged, "
            f"{len(table) - n_bad} failed); best is the least diverging one (id "
            f"{best_row['id']}, status {best_row['status']!r}, 10x deviation "
            f"{best_row['long_max_dev']:.3g} state widths): use it with care",
            UserWarning,
            stacklevel=4,
        )
    best_row["selected"] = True
    return best_row


def _variants(
    trig_mode: Any, inputs: Any, predictor: Any, relift_margin: Any, recommended: bool
) -> tuple[dict[str, Any], ...]:
    """The variants of the grid: :data:`DEFAULT_VARIANTS` when ``recommended`` (no option
    dimension given), else the product of ``trig_mode``, ``inputs``, ``predictor`` (None:
    ``"append"``, ``"linear"``, ``"lifted"``); the re-lifted ones times every ``relift_margin``.
    ValueError on an unknown value."""
    margins = grid_values(relift_margin)
    for mu in margins:
        check_relift_margin(mu)
    if recommended:
        combos = list(DEFAULT_VARIANTS)
    else:
        modes = grid_values("append" if trig_mode is None else trig_mode)
        ins = grid_values("linear" if inputs is None else inputs)
        preds = grid_values("lifted" if predictor is None else predictor)
        for v in modes:
            if v not in TRIG_MODES:
                raise ValueError(f"trig_mode must be one of {TRIG_MODES}, got {v!r}")
        for v in ins:
            if v not in INPUT_MODELS:
                raise ValueError(f"inputs must be one of {INPUT_MODELS}, got {v!r}")
        for v in preds:
            check_predictor(v)
        combos = list(itertools.product(modes, ins, preds))
    return tuple(
        {"trig_mode": m, "inputs": i, "predictor": p, "relift_margin": mu}
        for m, i, p in combos
        for mu in (margins if p == "relifted" else margins[:1])
    )


def _checked_data(train: Any, validation: Any) -> tuple[list[Any], list[Any]]:
    """Training and validation trajectories with the same n, r and dt."""
    if train is None:
        raise ValueError("sweep needs training trajectories (train is None)")
    if validation is None:
        raise ValueError("sweep needs validation trajectories: selection is on validation only")
    tr = trajectory_set(train)  # a store is read a window at a time (koopman_models.io.store)
    va = trajectory_set(validation)
    if (tr[0].n_states, tr[0].n_inputs) != (va[0].n_states, va[0].n_inputs):
        raise ValueError(
            f"validation has {va[0].n_states} states and {va[0].n_inputs} inputs, train has "
            f"{tr[0].n_states} and {tr[0].n_inputs}"
        )
    if not math.isclose(va[0].dt, tr[0].dt, rel_tol=1e-9, abs_tol=0.0):
        raise ValueError(
            f"validation has dt={va[0].dt} s, train has dt={tr[0].dt} s: the model predicts at "
            "the training sampling time"
        )
    return tr, va


# -- Running a sweep's candidates: one fit per clipping-margin group, stability checks in order.


def fit_key(cid: int, config: Mapping[str, Any]) -> Hashable:
    """Configurations with the same key have the same fit: re-lifted ones without
    ``multistep`` that differ only in ``relift_margin``; any other has its own (``cid``)."""
    if config.get("predictor") != "relifted" or config.get("multistep") is not None:
        return ("own", cid)
    return tuple(sorted((k, repr(v)) for k, v in config.items() if k != "relift_margin"))


def _groups(configs: Sequence[Mapping[str, Any]], ids: Sequence[int]) -> list[list[int]]:
    """``ids`` grouped by :func:`fit_key`, groups in the order of their first id."""
    groups: dict[Hashable, list[int]] = {}
    for cid in ids:
        groups.setdefault(fit_key(cid, configs[cid]), []).append(cid)
    return list(groups.values())


def _parallel(jobs: list[Any], n_jobs: int) -> list[Any]:
    """Run ``(fn, args, kwargs)`` jobs in order, here or in joblib workers."""
    if n_jobs == 1 or len(jobs) <= 1:
        return [fn(*a, **kw) for fn, a, kw in jobs]
    from joblib import Parallel

    return list(Parallel(n_jobs=n_jobs)(jobs))


def evaluate_all(
    configs: list[dict[str, Any]],
    sizes: list[int],
    tr: list[Trajectory],
    va: list[Trajectory],
    rule: StabilityRule,
    *,
    keep_models: bool,
    extra_scores: ExtraScores | None,
    reserved: Sequence[str],
    judge: bool,
    n_jobs: int,
    progress: bool,
    fit_kw: Mapping[str, Any] | None = None,
) -> list[tuple[dict[str, Any], dict[str, Any], Any]]:
    """``(result, extra, model)`` of every candidate, in candidate order (one fit per group)."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    groups = _groups(configs, range(len(configs)))
    shared = (tr, va, rule, keep_models, extra_scores, reserved, judge, fit_kw)
    jobs = (
        delayed(evaluate_group)([configs[c] for c in g], [sizes[c] for c in g], *shared)
        for g in groups
    )
    # disable=None: a bar only on a terminal, so a log redirected to a file gets no \r lines
    bar = tqdm(total=len(configs), disable=None if progress else True, desc="sweep", unit="fit")
    results: list[Any] = [None] * len(configs)
    outputs = (
        (fn(*a, **kw) for fn, a, kw in jobs)
        if n_jobs == 1
        else Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
    )
    for g, out in zip(groups, outputs, strict=True):
        for cid, res in zip(g, out, strict=True):
            results[cid] = res
        bar.update(len(g))
    bar.close()
    return results


def score_value(row: Mapping[str, Any], column: str) -> float:
    """``row[column]`` as a float, ``inf`` when missing, not a number or not finite (a table
    cell read for ordering: a failed candidate sorts last)."""
    try:
        v = float(row.get(column, math.inf))
    except (TypeError, ValueError):
        return math.inf
    return v if math.isfinite(v) else math.inf


def check_in_order(
    table: list[dict[str, Any]],
    configs: list[dict[str, Any]],
    tr: list[Trajectory],
    rule: StabilityRule,
    models: Mapping[int, Any],
    criterion: str,
    n_jobs: int,
    fit_kw: Mapping[str, Any] | None = None,
) -> dict[int, Any]:
    """Apply the stability rule to the ``"unchecked"`` rows of ``table`` (updated in place) in
    the order of ``val_<criterion>`` (module doc) until one passes.

    ``models``: fitted models by id (used instead of a refit when present). Returns the
    fitted models of the rows checked and kept in the table, by id.
    """
    from joblib import effective_n_jobs

    column = "val_" + criterion
    pending = [r for r in table if r["status"] == "unchecked"]
    finite = sorted(
        (r for r in pending if score_value(r, column) < math.inf),
        key=lambda r: (score_value(r, column), r["id"]),
    )
    order = finite + [r for r in pending if score_value(r, column) == math.inf]
    width = 1 if n_jobs == 1 else max(1, int(effective_n_jobs(n_jobs)))
    checked: dict[int, Any] = {}
    cache: dict[Hashable, Any] = {}  # the last batch's fitted models, by fit key
    start = 0
    while start < len(order):
        # A batch: `width` fits, each with the following rows of the order that share it.
        batch: list[list[int]] = []
        keys: dict[Hashable, list[int]] = {}
        pos = start
        while pos < len(order):
            cid = order[pos]["id"]
            key = fit_key(cid, configs[cid])
            if key not in keys:
                if len(batch) == width:
                    break
                keys[key] = []
                batch.append(keys[key])
            keys[key].append(cid)
            pos += 1
        jobs = []
        for g in batch:
            key = fit_key(g[0], configs[g[0]])
            model = models.get(g[0], cache.get(key))
            jobs.append(
                (
                    check_group,
                    ([configs[c] for c in g], [table[c] for c in g], tr, rule, model),
                    {"fit_kw": fit_kw},
                )
            )
        outputs = _parallel(jobs, n_jobs)
        cache = {}
        updates: dict[int, tuple[dict[str, Any], Any]] = {}
        for g, out in zip(batch, outputs, strict=True):
            for cid, res in zip(g, out, strict=True):
                updates[cid] = res
            cache[fit_key(g[0], configs[g[0]])] = out[0][1]
        # Record in the selection order; stop at the first pass (later ones are discarded).
        for row in order[start:pos]:
            upd, model = updates[row["id"]]
            row.update(upd)
            checked[row["id"]] = model
            if row["stable"]:
                return checked
        start = pos
    return checked
