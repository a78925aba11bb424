r"""Sweep of bases (families × p × q × options) with deduplication and stability-aware selection.

The one selection engine of the project, in small modules:

- :mod:`koopman_models.sweep_grid`: grid expansion; grid points with the same index set (for the
  same family and options) are one candidate, fitted once, as the paper does;
- :mod:`koopman_models.candidate`: evaluation of one candidate (fit on ``train``, validation
  errors, the instability criterion, the optional ``extra_scores`` hook);
- :mod:`koopman_models.selection`: the rule "smallest validation ``criterion`` among the stable
  candidates, first in grid order on ties" (:func:`~koopman_models.selection.select_best`, usable
  on any table rows); if no model is stable, the least diverging one
  (:func:`~koopman_models.selection.select_least_diverging`) with a warning;
- :mod:`koopman_models.model_factory`: :func:`~koopman_models.model_factory.make_model`, the
  estimator of a grid configuration;
- :mod:`koopman_models.sweep_result`: :class:`SweepResult` and its CSV / markdown export.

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
The plain fits (``inputs="linear"``, lifted predictor) are no longer in it: in the 20 cells of
the benchmark below they were selected in none, the sweep without them selects the same model
in all 20, and they made up most of the stability checks (their lifted 10× rollouts diverge
slowly); dropped, the default grid took 20-22 s against 112 s back to back on a loaded machine.
An explicit ``inputs`` / ``predictor`` grid (e.g. ``inputs=["linear"]``) still fits them.

Measured by ``scripts/bench_vs_pykoop.py`` (5 seeds 7-11 per protocol, every method selected on
validation rollouts only, test ε over all states with θ wrapped; median [range]; 2026-12-20,
angles measured on the circle in the stability rule):

=========  ========================  ============================  ==========================
protocol   default grid (ours)       pykoop best                   ours / pykoop
=========  ========================  ============================  ==========================
paper      0.0032 [0.00024-0.021]    0.0066 [0.0034-0.035]         0.32 [0.07-0.59]
resonant   0.0059 [0.0026-0.27]      0.051 [0.022-0.27]            0.21 [0.05-1.02]
large      0.034 [0.0053-0.076]      0.11 [0.039-0.14]             0.46 [0.14-0.60]
upright    1.3e-05 [7.4e-06-2.1e-05] 4.4e-05 [2.7e-05-0.00022]     0.30 [0.08-0.41]
=========  ========================  ============================  ==========================

With the margin 0.25 only (an earlier default), the paper seeds 7 and 11 gave 0.0128 and
0.095 (ours / pykoop 1.95 and 2.7): their validation rollouts swing beyond the training range
(seed 11: training ≤ 0.52 rad, validation 1.2 rad from hanging) and the tight clipping cut them
off. The plain grid alone (before the bilinear variants) returned no stable model on most of
these data sets. Cost of the default grid (``n_jobs=1``, four jobs on the 2 cores): 9-39 s per
data set, pykoop's grid 7-28 s beside it. CPU time on one core (``scripts/bench_koopman.py
--n-jobs 1``, the paper's data): the plain paper trig grid 3.6 s, the default grid 12.3 s.
Re-lifted candidates whose bilinear regressors outnumber the snapshot pairs (large ``d``) are
error rows ("too few snapshot pairs"), refused before any allocation.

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

import itertools
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from koopman_models.candidate import DEFAULT_STRESS, ExtraScores, StabilityRule
from koopman_models.checks import check_choice, is_integer
from koopman_models.data import as_trajectories
from koopman_models.model_factory import make_model
from koopman_models.params import (
    INPUT_MODELS,
    PRUNE_VARIANTS,
    STABILIZE_METHODS,
    STABLE_FIT_METHODS,
    TRIG_MODES,
    check_predictor,
    check_relift_margin,
)
from koopman_models.polynomials import FAMILIES, get_family
from koopman_models.selection import CRITERIA, select_best, select_least_diverging
from koopman_models.sweep_grid import Grid, grid_values, table_row
from koopman_models.sweep_result import TABLE_COLUMNS, SweepResult
from koopman_models.sweep_run import check_in_order, evaluate_all

__all__ = [
    "CRITERIA",
    "DEFAULT_FAMILIES",
    "DEFAULT_P",
    "DEFAULT_Q",
    "DEFAULT_RELIFT_MARGINS",
    "DEFAULT_STRESS",
    "DEFAULT_VARIANTS",
    "FAMILIES",
    "TABLE_COLUMNS",
    "SweepResult",
    "make_model",
    "select_best",
    "sweep",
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
) -> SweepResult:
    r"""Fit every distinct basis of a grid and select on validation rollouts.

    Parameters
    ----------
    train, validation : trajectories
        Anything :func:`koopman_models.data.as_trajectories` accepts (same ``n``, ``r``, ``dt``).
        Selection uses ``validation`` only.
    families : sequence of str, default all seven (:data:`DEFAULT_FAMILIES`)
    p : sequence of int, default (2, 3, 4, 5)
    q : sequence of float, default (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
        Ignored with ``full_tensor=True``.
    trig : sequence of int, optional
        Angle states for the trigonometric embedding (e.g. ``[2]``), one option for the whole grid.
    trig_mode, inputs, predictor : value or sequence of values, optional
        Grid dimensions of :class:`koopman_models.edmd.PQEDMD` (``"append"`` / ``"replace"``,
        ``"linear"`` / ``"bilinear"``, ``"lifted"`` / ``"relifted"``). When none of the option
        dimensions ``trig_mode``, ``inputs``, ``predictor``, ``prune``, ``stabilize`` is given
        (all None, the default), the grid is the recommended one: the :data:`DEFAULT_VARIANTS`
        (bilinear re-lifted fits in append and replace mode), without pruning or stabilisation.
        A caller who gives any of them gets exactly the product of the given dimensions, the
        others at the plain values ``"append"``, ``"linear"``, ``"lifted"``, no pruning, no
        stabilisation (so ``stabilize=[None, "clip"]`` sweeps plain lifted fits only, as before;
        add ``inputs=["linear", "bilinear"]`` etc. to widen it).
    relift_margin : value or sequence of values, default (0.25, 1.0, 3.0)
        Clipping margins of the re-lifted candidates (None: no clipping); lifted candidates do
        not depend on it (fitted once). Both defaults bound every rollout; the validation rule
        chooses (:data:`DEFAULT_RELIFT_MARGINS`).
    alpha : value or sequence of values, default (0.0,)
    prune, stabilize : value or sequence of values, optional
        Further grid dimensions passed to :class:`koopman_models.edmd.PQEDMD` (``prune``: None,
        "robust", "paper"; ``stabilize``: None or a method of
        :mod:`koopman_models.stability`); None: not given (no pruning / stabilisation), a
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
        (:mod:`koopman_models.candidate`).
    radius_tol : float, default 1e-3
        Spectral radii up to ``1 + radius_tol`` count as stable.
    stress : str or sequence of str, optional
        Sources of the stress rollouts of the stability rule
        (:data:`koopman_models.candidate.STRESS_SOURCES`): the validation and training
        trajectories' first states with their inputs repeated ``long_horizon`` times, and both
        with the inputs' sign flipped. Training and validation data only. None (default): all
        three for the recommended grid (no option dimension given, see ``trig_mode``), the
        validation trajectories alone for an explicit grid (the rule as it was, e.g. for data of
        an open-loop unstable plant, whose faithful models leave the box under the training
        inputs repeated).
    check_all : bool, optional
        True: every candidate gets the stability verdict (``status`` ``"ok"`` / ``"diverged"``
        / ``"unstable"``). False: the stress rollouts run in the order of the validation error
        until a candidate passes, the others keep ``status="unchecked"`` (same selection, a
        fraction of the cost; :mod:`koopman_models.sweep_run`). None (default): True when
        ``extra_scores`` is given (per-candidate analyses want every verdict), else False.
    max_observables : int, optional
        Passed to the model (larger bases are refused before allocation and get an error row).
    n_jobs : int, default 1
        joblib workers (``-1``: all cores).
    progress : bool, default True
        Show a tqdm progress bar.
    keep_models : bool, default False
        Keep every fitted model in ``result.models`` (otherwise only the best, refitted).
    model_kw : dict, optional
        Further keyword arguments of :class:`~koopman_models.edmd.PQEDMD` (e.g. ``scaling``).
    extra_scores : callable, optional
        ``extra_scores(model, row) -> Mapping[str, Any]``, run in the worker on every fitted
        model (unstable ones too; not on failed fits) right after its evaluation; ``row`` is the
        candidate's model configuration and evaluation columns. Its items are added to that
        candidate's table row (after :data:`TABLE_COLUMNS`; they never enter the selection),
        e.g. held-out test scores computed in parallel with the fits. It must be picklable for
        ``n_jobs != 1`` (a module-level function or a :func:`functools.partial` of one), must not
        return a key of :data:`TABLE_COLUMNS` (ValueError), and its exceptions fail the sweep.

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
    t_start = time.perf_counter()
    tr, va = _checked_data(train, validation)
    check_choice(criterion, CRITERIA, "criterion")
    if not is_integer(long_horizon) or long_horizon < 1:
        raise ValueError(f"long_horizon must be an integer >= 1, got {long_horizon!r}")
    if not divergence_factor > 0 or not radius_tol >= 0:
        raise ValueError("divergence_factor must be > 0 and radius_tol >= 0")
    if not is_integer(n_jobs) or n_jobs == 0:
        raise ValueError(f"n_jobs must be a non-zero integer, got {n_jobs!r}")
    if extra_scores is not None and not callable(extra_scores):
        raise ValueError(
            f"extra_scores must be a callable (model, row) -> dict, got {extra_scores!r}"
        )
    if check_all is None:
        check_all = extra_scores is not None

    recommended = all(v is None for v in (trig_mode, inputs, predictor, prune, stabilize))
    fams = grid_values(families)
    if stress is None:
        stress = DEFAULT_STRESS if recommended else ("validation",)
    stress_sources = grid_values(stress)
    variants = _variants(trig_mode, inputs, predictor, relift_margin, recommended)
    grid = Grid(
        families=fams,
        p=grid_values(p),
        q=(None,) if full_tensor else grid_values(q),
        variants=variants,
        alpha=grid_values(alpha),
        prune=grid_values(prune),
        stabilize=grid_values(stabilize),
        trig=None if trig is None else [int(i) for i in grid_values(trig)],
        family_params={k: dict(v) for k, v in (family_params or {}).items()},
        full_tensor=bool(full_tensor),
    )
    empty = grid.empty_dimensions()
    if empty:
        raise ValueError(f"empty sweep grid: no values for {', '.join(empty)}")
    unknown = set(grid.family_params) - set(fams)
    if unknown:
        raise ValueError(f"family_params for families not in the sweep: {sorted(unknown)}")
    for fam in fams:  # an unknown family or a bad parameter fails the sweep, not a row of it
        get_family(fam, **grid.family_params.get(fam, {}))
    # likewise an unknown option value (it would fail every fit of the grid, one by one)
    for name, values, allowed in (
        ("prune", grid.prune, PRUNE_VARIANTS),
        ("stabilize", grid.stabilize, STABLE_FIT_METHODS + STABILIZE_METHODS),
    ):
        bad = [v for v in values if v is not None and v not in allowed]
        if bad:
            raise ValueError(f"{name} must be None or one of {allowed}, got {bad[0]!r}")
    mkw = dict(model_kw or {})
    if max_observables is not None:
        mkw["max_observables"] = int(max_observables)
    index_tol = float(mkw.get("index_tol", 1e-9))
    candidates, rows = grid.expand(tr[0].n_states, mkw.get("functions"), index_tol)
    configs = [{**c.config, **mkw} for c in candidates]

    rule = StabilityRule.for_data(
        tr,
        va,
        stress=stress_sources,
        long_horizon=int(long_horizon),
        divergence_factor=float(divergence_factor),
        radius_tol=float(radius_tol),
        angles=tuple(grid.trig or ()),  # the trig states are angles: deviations on the circle
    )
    results = evaluate_all(
        configs, [c.n_initial for c in candidates], tr, va, rule, keep_models=bool(keep_models),
        extra_scores=extra_scores, reserved=TABLE_COLUMNS, judge=bool(check_all),
        n_jobs=int(n_jobs), progress=progress,
    )  # fmt: skip

    table: list[dict[str, Any]] = []
    models: dict[int, Any] = {}
    for cid, (cand, (res, extra, model)) in enumerate(zip(candidates, results, strict=True)):
        row = table_row(cid, cand, res)
        row.update(extra)
        table.append(row)
        if model is not None:
            models[cid] = model
    checked: dict[int, Any] = {}
    if not check_all:  # the stress rollouts of the candidates in the selection's order only
        checked = check_in_order(table, configs, tr, rule, models, criterion, int(n_jobs))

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
            stacklevel=2,
        )
    best_row["selected"] = True
    cid = best_row["id"]
    if cid not in models:
        models[cid] = checked[cid] if cid in checked else make_model(configs[cid]).fit(tr)
    best = models[cid]

    settings = {
        "families": fams,
        "p": grid.p,
        "q": grid.q,
        "trig": grid.trig,
        "trig_mode": tuple(dict.fromkeys(v["trig_mode"] for v in grid.variants)),
        "variants": grid.variants,
        "alpha": grid.alpha,
        "prune": grid.prune,
        "stabilize": grid.stabilize,
        "family_params": grid.family_params,
        "full_tensor": bool(full_tensor),
        "criterion": criterion,
        "long_horizon": int(long_horizon),
        "divergence_factor": float(divergence_factor),
        "radius_tol": float(radius_tol),
        "stress": stress_sources,
        "angles": rule.angles,
        "check_all": bool(check_all),
        "n_jobs": int(n_jobs),
        "model_kw": mkw,
        "extra_scores": extra_scores,
    }
    return SweepResult(
        best=best,
        best_row=best_row,
        table=table,
        rows=rows,
        models=models,
        criterion=criterion,
        settings=settings,
        elapsed=time.perf_counter() - t_start,
        configs=configs,
    )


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
    tr = as_trajectories(train)
    va = as_trajectories(validation)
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
