r"""Sweep of bases (families × p × q × options) with deduplication and stability-aware selection.

For every family, every option combination (``trig_mode``, ``alpha``, ``prune``, ``stabilize``)
and every ``(p, q)`` the index set is generated first; grid points that give the same index set
(the same multi-indices for the same family and options, e.g. several ``q`` for one ``p``) are
fitted once, as the paper does. Every distinct basis is fitted on ``train`` and judged on
``validation`` only; the test set is never an argument.

Instability criterion (documented, applied to every candidate)
--------------------------------------------------------------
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

Among the stable models the one with the smallest validation ``criterion`` (``"mean_abs"``, the
paper's ε, or ``"max_abs"``, ε_M) wins; ties keep the first in grid order. If no model is stable
``best`` is ``None`` (with a warning suggesting ``stabilize="clip"``).

Parallelism and determinism
---------------------------
The distinct fits run through :class:`joblib.Parallel` (``n_jobs``, loky processes), in grid
order (``return_as="generator"``, ordered), with a ``tqdm`` bar. Every evaluation runs with one
BLAS thread (:mod:`koopman_models.blas_threads`): the fits are small, extra threads only oversubscribe
the cores, and the ill-conditioned fits would otherwise amplify the rounding of another thread
count (~1e-5 in ``ρ``); so the table does not depend on ``n_jobs`` (apart from ``fit_time``).
The winner is refitted in the calling process (one extra fit) unless ``keep_models=True``.
"""

from __future__ import annotations

import csv
import itertools
import math
import numbers
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.blas_threads import single_blas_thread
from koopman_models.data import as_trajectories
from koopman_models.polynomials import FAMILIES, get_family

__all__ = [
    "CRITERIA",
    "DEFAULT_P",
    "DEFAULT_Q",
    "FAMILIES",
    "TABLE_COLUMNS",
    "SweepResult",
    "sweep",
]

DEFAULT_P: tuple[int, ...] = (2, 3, 4, 5)
DEFAULT_Q: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
CRITERIA: tuple[str, ...] = ("mean_abs", "max_abs")

#: Columns of :attr:`SweepResult.table` (one row per distinct basis), in CSV/markdown order.
TABLE_COLUMNS: tuple[str, ...] = (
    "id",
    "family",
    "family_params",
    "trig",
    "trig_mode",
    "alpha",
    "prune",
    "stabilize",
    "p",
    "q",
    "n_grid_points",
    "n_initial",
    "n_independent",
    "n_final",
    "n_dependent",
    "n_pruned",
    "val_mean_abs",
    "val_max_abs",
    "long_max_dev",
    "spectral_radius",
    "stable",
    "status",
    "selected",
    "fit_time",
    "error",
)


def _as_tuple(value: Any) -> tuple[Any, ...]:
    """A grid dimension: a scalar (or None, or a string) is a single value."""
    if value is None or isinstance(value, (str, bytes, numbers.Number)):
        return (value,)
    return tuple(value)


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    if isinstance(value, Mapping):
        return ";".join(f"{k}={v}" for k, v in sorted(value.items()))
    if isinstance(value, (list, tuple)):
        return ";".join(_fmt(v) for v in value)
    return str(value)


@dataclass
class SweepResult:
    """Outcome of :func:`sweep`.

    Attributes
    ----------
    best : PQEDMD or None
        The selected model (fitted on ``train``), ``None`` if no candidate was stable.
    best_row : dict or None
        Its row of :attr:`table`.
    table : list of dict
        One row per distinct basis (keys :data:`TABLE_COLUMNS`): family and options, the
        ``p`` and ``q`` values that give this basis (``";"``-joined when several), the basis size
        initially / after dropping dependent columns / after pruning, validation ε and ε_M,
        ``long_max_dev`` (largest deviation of the extended rollout in units of the state widths),
        spectral radius, ``stable``, ``status`` (``"ok"``, ``"unstable"``, ``"diverged"`` or
        ``"error"``), ``selected``, ``fit_time`` [s] and the error message of a failed fit.
    rows : list of dict
        One row per grid point (family, options, p, q) with the ``id`` of its basis in ``table``.
    models : dict of int to PQEDMD
        Every fitted model by table ``id`` (only with ``keep_models=True``; else just the best).
    criterion : str
    settings : dict
        The sweep's arguments (without the data).
    elapsed : float
        Wall seconds of the whole sweep.
    """

    best: Any
    best_row: dict[str, Any] | None
    table: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    models: dict[int, Any] = field(default_factory=dict)
    criterion: str = "mean_abs"
    settings: dict[str, Any] = field(default_factory=dict)
    elapsed: float = 0.0

    @property
    def n_fits(self) -> int:
        """Number of distinct bases fitted (= ``len(table)``)."""
        return len(self.table)

    def to_csv(self, path: str | Path) -> Path:
        """Write :attr:`table` as CSV (header :data:`TABLE_COLUMNS`) and return the path."""
        path = Path(path)
        with path.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(TABLE_COLUMNS)
            for row in self.table:
                writer.writerow([_fmt(row.get(c)) for c in TABLE_COLUMNS])
        return path

    def to_markdown(self, columns: Sequence[str] | None = None) -> str:
        """:attr:`table` as a GitHub markdown table (``columns`` default: all but ``error``)."""
        cols = list(columns) if columns is not None else [c for c in TABLE_COLUMNS if c != "error"]
        lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
        for row in self.table:
            cells = [_fmt(row.get(c)).replace("|", "\\|") for c in cols]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def __repr__(self) -> str:
        best = None if self.best_row is None else (self.best_row["family"], self.best_row["p"])
        return (
            f"SweepResult(n_fits={self.n_fits}, n_grid_points={len(self.rows)}, "
            f"criterion={self.criterion!r}, best={best}, elapsed={self.elapsed:.2f}s)"
        )


# ----------------------------------------------------------------------------------------------
# one candidate
# ----------------------------------------------------------------------------------------------


def _make_model(cfg: dict[str, Any], model_kw: dict[str, Any]) -> Any:
    """The (unfitted) estimator of one distinct basis of the grid."""
    from koopman_models.edmd import PQEDMD

    keys = ("family_params", "full_tensor", "trig", "trig_mode", "alpha", "prune", "stabilize")
    return PQEDMD(cfg["family"], cfg["p"], cfg["q"], **{k: cfg[k] for k in keys}, **model_kw)


@single_blas_thread
def _evaluate(
    cfg: dict[str, Any],
    train: list[Any],
    validation: list[Any],
    model_kw: dict[str, Any],
    long_horizon: int,
    center: np.ndarray,
    width: np.ndarray,
    divergence_factor: float,
    radius_tol: float,
    keep_model: bool,
) -> tuple[dict[str, Any], Any]:
    """Fit one distinct basis and judge it on the validation rollouts."""
    out: dict[str, Any] = {
        "n_initial": cfg["n_initial"],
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
    t0 = time.perf_counter()
    try:
        model = _make_model(cfg, model_kw).fit(train)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        out["fit_time"] = time.perf_counter() - t0
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out, None
    out["fit_time"] = time.perf_counter() - t0
    sizes = model.basis_size_
    out["n_independent"] = int(sizes["independent"])
    out["n_final"] = int(sizes["final"])
    out["n_dependent"] = len(model.dropped_["dependent"])
    out["n_pruned"] = len(model.dropped_["pruned"])
    score = model.score(validation)
    out["val_mean_abs"] = float(score["mean_abs"])
    out["val_max_abs"] = float(score["max_abs"])
    radius = float(model.spectral_radius())
    out["spectral_radius"] = radius
    if radius > 1.0 + radius_tol:
        # Unstable by its spectrum already: the extended rollout is not needed (NaN = not run).
        out["long_max_dev"] = math.nan
        out["status"] = "unstable"
        return out, (model if keep_model else None)
    # Extended horizon: each validation input sequence repeated long_horizon times, all
    # trajectories in one batched rollout (cut to a common length, the shortest one's).
    n_long = long_horizon * min(t.n_steps for t in validation)
    x0 = np.stack([t.states[0] for t in validation])
    u_long = np.stack([np.tile(t.inputs, (long_horizon, 1))[:n_long] for t in validation])
    x_hat = model.predict(x0, u_long)
    if np.all(np.isfinite(x_hat)):
        dev = float(np.max(np.abs(x_hat - center) / width))
    else:
        dev = math.inf
    out["long_max_dev"] = dev
    finite = bool(np.isfinite(out["val_mean_abs"]) and np.isfinite(out["val_max_abs"]))
    if not finite or dev > divergence_factor:
        out["status"] = "diverged"
    else:
        out["status"] = "ok"
    out["stable"] = out["status"] == "ok"
    return out, (model if keep_model else None)


# ----------------------------------------------------------------------------------------------
# the sweep
# ----------------------------------------------------------------------------------------------


def _index_key(m: int, p: Any, q: Any, full_tensor: bool, index_tol: float) -> tuple[bytes, int]:
    from koopman_models import indices

    if full_tensor:
        alpha = indices.full_tensor_indices(m, int(p))
    else:
        alpha = indices.pq_indices(m, p, q, tol=index_tol)
    alpha = np.ascontiguousarray(np.asarray(alpha, dtype=np.int64))
    return alpha.tobytes() + bytes(str(alpha.shape), "ascii"), int(alpha.shape[0])


def sweep(
    train: Any,
    validation: Any,
    families: Sequence[str] | str = FAMILIES,
    p: Sequence[int] | int = DEFAULT_P,
    q: Sequence[float] | float = DEFAULT_Q,
    trig: Sequence[int] | None = None,
    *,
    trig_mode: Sequence[str] | str = ("append",),
    alpha: Sequence[float] | float = (0.0,),
    prune: Sequence[str | None] | str | None = (None,),
    stabilize: Sequence[str | None] | str | None = (None,),
    family_params: Mapping[str, Mapping[str, float]] | None = None,
    full_tensor: bool = False,
    criterion: str = "mean_abs",
    long_horizon: int = 10,
    divergence_factor: float = 10.0,
    radius_tol: float = 1e-3,
    max_observables: int | None = None,
    n_jobs: int = 1,
    progress: bool = True,
    keep_models: bool = False,
    model_kw: Mapping[str, Any] | None = None,
) -> SweepResult:
    r"""Fit every distinct basis of a grid and select on validation rollouts.

    Parameters
    ----------
    train, validation : trajectories
        Anything :func:`koopman_models.data.as_trajectories` accepts (same ``n``, ``r``, ``dt``).
        Selection uses ``validation`` only.
    families : sequence of str, default all seven
    p : sequence of int, default (2, 3, 4, 5)
    q : sequence of float, default (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
        Ignored with ``full_tensor=True``.
    trig : sequence of int, optional
        Angle states for the trigonometric embedding (e.g. ``[2]``), one option for the whole grid.
    trig_mode, alpha, prune, stabilize : value or sequence of values
        Further grid dimensions passed to :class:`koopman_models.edmd.PQEDMD` (``prune``: None,
        "robust", "paper"; ``stabilize``: None or a method of
        :mod:`koopman_models.stability`).
    family_params : dict of family name to dict, optional
        E.g. ``{"jacobi": {"a": 5, "b": 3}}``; families not listed use their defaults.
    full_tensor : bool, default False
        Traditional-EDMD index sets ``α_j ≤ p`` instead of p-q sets.
    criterion : {"mean_abs", "max_abs"}, default "mean_abs"
        Validation error minimised by the selection (ε or ε_M).
    long_horizon : int, default 10
        Extended rollout length as a multiple of each validation trajectory (inputs repeated).
    divergence_factor : float, default 10
        Extended rollouts must stay within this many state widths of the data's centre.
    radius_tol : float, default 1e-3
        Spectral radii up to ``1 + radius_tol`` count as stable.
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

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        Missing or invalid ``train``/``validation`` (or different ``n``/``r``), an empty grid, an
        unknown criterion, invalid ``long_horizon``/``n_jobs``.

    Examples
    --------
    >>> res = sweep(train, validation, families=["laguerre"], p=[2, 3], trig=[2])  # doctest: +SKIP
    >>> print(res.best_row["family"], res.to_markdown())  # doctest: +SKIP
    """
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    from koopman_models import embeddings

    t_start = time.perf_counter()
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
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; choose one of {CRITERIA}")
    if isinstance(long_horizon, bool) or int(long_horizon) != long_horizon or long_horizon < 1:
        raise ValueError(f"long_horizon must be an integer >= 1, got {long_horizon!r}")
    if not divergence_factor > 0 or not radius_tol >= 0:
        raise ValueError("divergence_factor must be > 0 and radius_tol >= 0")
    if isinstance(n_jobs, bool) or int(n_jobs) != n_jobs or n_jobs == 0:
        raise ValueError(f"n_jobs must be a non-zero integer, got {n_jobs!r}")

    fams = _as_tuple(families)
    ps = _as_tuple(p)
    qs = (None,) if full_tensor else _as_tuple(q)
    modes = _as_tuple(trig_mode)
    alphas = _as_tuple(alpha)
    prunes = _as_tuple(prune)
    stabs = _as_tuple(stabilize)
    dims = {
        "families": fams,
        "p": ps,
        "q": qs,
        "trig_mode": modes,
        "alpha": alphas,
        "prune": prunes,
        "stabilize": stabs,
    }
    empty = [name for name, vals in dims.items() if len(vals) == 0]
    if empty:
        raise ValueError(f"empty sweep grid: no values for {', '.join(empty)}")
    fparams = {k: dict(v) for k, v in (family_params or {}).items()}
    unknown = set(fparams) - set(fams)
    if unknown:
        raise ValueError(f"family_params for families not in the sweep: {sorted(unknown)}")
    for fam in fams:  # an unknown family or a bad parameter fails the sweep, not a row of it
        get_family(fam, **fparams.get(fam, {}))
    mkw = dict(model_kw or {})
    if max_observables is not None:
        mkw["max_observables"] = int(max_observables)
    index_tol = float(mkw.get("index_tol", 1e-9))
    trig_list = None if trig is None else [int(i) for i in _as_tuple(trig)]
    n = tr[0].n_states

    # Grid points, grouped by (family, options, index set).
    rows: list[dict[str, Any]] = []
    configs: list[dict[str, Any]] = []
    key_to_id: dict[tuple[Any, ...], int] = {}
    n_emb: dict[str, int] = {}
    index_keys: dict[tuple[Any, ...], tuple[bytes, int]] = {}  # one index set per (m, p, q)
    for fam, mode, alp, prn, stb in itertools.product(fams, modes, alphas, prunes, stabs):
        if mode not in n_emb:
            emb = embeddings.build_embedding(
                n,
                trig=trig_list or None,
                trig_mode=mode,
                functions=mkw.get("functions"),
            )
            n_emb[mode] = len(emb.names)
        m = n_emb[mode]
        for pp, qq in itertools.product(ps, qs):
            opts = (fam, _fmt(fparams.get(fam)), mode, float(alp), prn, stb)
            if (m, pp, qq) not in index_keys:
                try:
                    index_keys[m, pp, qq] = _index_key(m, pp, qq, full_tensor, index_tol)
                except ValueError as exc:  # invalid p or q: a clear error for the whole sweep
                    raise ValueError(f"invalid grid point p={pp!r}, q={qq!r}: {exc}") from exc
            ikey, size = index_keys[m, pp, qq]
            key = (*opts, ikey)
            if key not in key_to_id:
                key_to_id[key] = len(configs)
                configs.append(
                    {
                        "family": fam,
                        "family_params": fparams.get(fam),
                        "trig": trig_list,
                        "trig_mode": mode,
                        "alpha": float(alp),
                        "prune": prn,
                        "stabilize": stb,
                        "full_tensor": bool(full_tensor),
                        "p": pp,
                        "q": qq,
                        "n_initial": size,
                        "pq": [],
                    }
                )
            cid = key_to_id[key]
            configs[cid]["pq"].append((pp, qq))
            rows.append(
                {
                    "family": fam,
                    "trig_mode": mode,
                    "alpha": float(alp),
                    "prune": prn,
                    "stabilize": stb,
                    "p": pp,
                    "q": qq,
                    "id": cid,
                    "n_initial": size,
                }
            )

    # Box of the data for the divergence test.
    all_states = np.concatenate([t.states for t in tr + va], axis=0)
    lo, hi = all_states.min(axis=0), all_states.max(axis=0)
    center = 0.5 * (lo + hi)
    width = np.maximum(hi - lo, 1e-12 * np.maximum(1.0, np.abs(center)))

    args = (tr, va, mkw, int(long_horizon), center, width, float(divergence_factor))
    jobs = (delayed(_evaluate)(cfg, *args, float(radius_tol), bool(keep_models)) for cfg in configs)
    bar = tqdm(total=len(configs), disable=not progress, desc="sweep", unit="fit")
    if int(n_jobs) == 1:
        results = []
        for fn, a, kw in jobs:
            results.append(fn(*a, **kw))
            bar.update()
    else:
        gen = Parallel(n_jobs=int(n_jobs), return_as="generator")(jobs)
        results = []
        for res in gen:
            results.append(res)
            bar.update()
    bar.close()

    table: list[dict[str, Any]] = []
    models: dict[int, Any] = {}
    for cid, (cfg, (res, model)) in enumerate(zip(configs, results, strict=True)):
        ps_here = sorted({pp for pp, _ in cfg["pq"]})
        qs_here = sorted({qq for _, qq in cfg["pq"] if qq is not None})
        row = {
            "id": cid,
            "family": cfg["family"],
            "family_params": cfg["family_params"],
            "trig": cfg["trig"],
            "trig_mode": cfg["trig_mode"],
            "alpha": cfg["alpha"],
            "prune": cfg["prune"],
            "stabilize": cfg["stabilize"],
            "p": ps_here[0] if len(ps_here) == 1 else ps_here,
            "q": (qs_here[0] if len(qs_here) == 1 else qs_here) if qs_here else None,
            "n_grid_points": len(cfg["pq"]),
            **res,
            "selected": False,
        }
        table.append(row)
        if model is not None:
            models[cid] = model

    # Selection: stable candidates only, smallest validation criterion, first in grid order.
    key_col = "val_" + criterion
    candidates = [r for r in table if r["stable"] and np.isfinite(r[key_col])]
    best = None
    best_row = None
    if candidates:
        best_row = min(candidates, key=lambda r: r[key_col])
        best_row["selected"] = True
        cid = best_row["id"]
        if cid in models:
            best = models[cid]
        else:
            best = _make_model(configs[cid], mkw).fit(tr)
            models[cid] = best
    else:
        n_bad = sum(1 for r in table if r["status"] in ("unstable", "diverged"))
        warnings.warn(
            f"no stable candidate among {len(table)} bases ({n_bad} unstable or diverged, "
            f"{len(table) - n_bad} failed); best is None. Try stabilize='clip' or alpha > 0.",
            UserWarning,
            stacklevel=2,
        )

    settings = {
        "families": fams,
        "p": ps,
        "q": qs,
        "trig": trig_list,
        "trig_mode": modes,
        "alpha": alphas,
        "prune": prunes,
        "stabilize": stabs,
        "family_params": fparams,
        "full_tensor": bool(full_tensor),
        "criterion": criterion,
        "long_horizon": int(long_horizon),
        "divergence_factor": float(divergence_factor),
        "radius_tol": float(radius_tol),
        "n_jobs": int(n_jobs),
        "model_kw": mkw,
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
    )
