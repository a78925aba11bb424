"""Model factory, held-out scoring, the per-family sweeps and both selections of the reproduction.

This is the reproduction's copy of the selection engine, kept in one module on purpose:
``model_from_config`` mirrors ``koopman_models.basis_sweep``'s estimator factory, ``run_sweep``
runs one sweep per family (so that the held-out scoring is parallel too) and ``honest_among``
restates the sweep's rule (stable only, smallest validation ε) over all families. A later step
replaces it with koopman_models' ``make_model`` and ``sweep(extra_scores=...)``; nothing else of
the job depends on how it works inside.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_pendulum.reproduce.context import Context

__all__ = [
    "SweepOutcome",
    "fit_and_score",
    "flatten_scores",
    "honest_among",
    "model_from_config",
    "paper_style_among",
    "run_sweep",
    "score_model",
    "score_rollouts",
    "sweep_chunk",
]


def score_rollouts(model: Any, trajs: list[tuple[Any, Any, float]]) -> dict[str, Any]:
    """ε, ε_M and the largest predicted |state| from one open-loop rollout per trajectory.

    The same errors as ``PQEDMD.score`` (``koopman_models.metrics.trajectory_errors`` over all
    states and samples, ``x_0`` included), computed from a single prediction so that the peak of
    the prediction comes for free. A diverging model gives inf, without a warning.
    """
    from koopman_models.metrics import trajectory_errors

    with np.errstate(all="ignore"):
        preds = [model.predict(t[0][0], t[1]) for t in trajs]
        true = np.concatenate([np.asarray(t[0]) for t in trajs])
        pred = np.concatenate(preds)
        e = trajectory_errors(true, pred)
        peak = float(np.max(np.abs(pred)))
    return {
        "mean_abs": float(e["mean_abs"]),
        "max_abs": float(e["max_abs"]),
        "finite": bool(e["finite"]),
        "max_abs_prediction": peak if math.isfinite(peak) else math.inf,
    }


def model_from_config(cfg: dict[str, Any]) -> Any:
    """An unfitted ``PQEDMD`` from a sweep row's configuration (q None means 1)."""
    from koopman_models import PQEDMD

    return PQEDMD(
        cfg["family"],
        cfg["p"],
        1.0 if cfg.get("q") is None else cfg["q"],
        family_params=cfg.get("family_params"),
        full_tensor=bool(cfg.get("full_tensor", False)),
        trig=cfg.get("trig"),
        trig_mode=cfg.get("trig_mode", "append"),
        alpha=float(cfg.get("alpha", 0.0)),
        prune=cfg.get("prune"),
        stabilize=cfg.get("stabilize"),
    )


def fit_and_score(
    cfg: dict[str, Any], train: list[Any], evalsets: dict[str, list[Any]]
) -> dict[str, Any]:
    """Fit one configuration and score it on every evaluation set (picklable, for joblib)."""
    out: dict[str, Any] = {"error": ""}
    try:
        with np.errstate(all="ignore"):
            model = model_from_config(cfg).fit(train)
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


def sweep_chunk(
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    sweep_kw: dict[str, Any],
    progress: bool = False,
) -> dict[str, Any]:
    """One ``koopman_models.basis_sweep`` (in this process), every distinct basis scored held-out.

    Returns plain data (picklable): one row per distinct basis (the sweep's table row, the
    configuration to refit it, and the held-out scores), the number of grid points and the
    sweep's warnings. The held-out scores never enter the sweep's selection.
    """
    from koopman_models.basis_sweep import sweep

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        res = sweep(train, val, n_jobs=1, progress=progress, keep_models=True, **sweep_kw)
    first: dict[int, dict[str, Any]] = {}
    for r in res.rows:
        first.setdefault(r["id"], r)
    rows = []
    for row in res.table:
        g = first[row["id"]]
        merged = dict(row)
        merged["config"] = {
            "family": row["family"],
            "p": g["p"],
            "q": g["q"],
            "family_params": row["family_params"],
            "full_tensor": bool(sweep_kw.get("full_tensor", False)),
            "trig": row["trig"],
            "trig_mode": row["trig_mode"],
            "alpha": row["alpha"],
            "prune": row["prune"],
            "stabilize": row["stabilize"],
        }
        model = res.models.get(row["id"])
        if row["status"] != "error" and model is not None:
            for key, val_ in score_model(model, evalsets).items():
                if isinstance(val_, dict):
                    for k2, v2 in val_.items():
                        merged[f"{key}_{k2}"] = v2
                else:
                    merged[key] = val_
        rows.append(merged)
    return {
        "rows": rows,
        "n_grid_points": len(res.rows),
        "warnings": [str(w.message) for w in caught if issubclass(w.category, UserWarning)],
    }


def run_sweep(
    ctx: Context,
    name: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    **sweep_kw: Any,
) -> SweepOutcome:
    """``koopman_models.basis_sweep`` on (train, val) with held-out scores and both selections.

    With ``n_jobs == 1`` one sweep runs here with its own progress bar. With more jobs, the
    families are swept in parallel, one sweep per family in a joblib worker (bar: one tick per
    family). Why not the sweep's own ``n_jobs``: every distinct basis must also be scored on the
    held-out sets, and per-family workers do that scoring in parallel too, returning plain rows
    instead of every fitted model. Splitting by family changes nothing else: equal bases are only
    merged within a family, and the selection (stable models only, smallest validation ε, first
    in grid order on ties) is the sweep's own rule, applied here over all families.
    """
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    families = list(sweep_kw.pop("families"))
    fparams = sweep_kw.pop("family_params", None) or {}
    if ctx.n_jobs == 1 or len(families) == 1:
        kw = {**sweep_kw, "families": families, "family_params": fparams or None}
        chunks = [sweep_chunk(train, val, evalsets, kw, progress=ctx.progress)]
    else:
        jobs = []
        for fam in families:
            fp = {fam: fparams[fam]} if fam in fparams else None
            kw = {**sweep_kw, "families": [fam], "family_params": fp}
            jobs.append(delayed(sweep_chunk)(train, val, evalsets, kw))
        gen = Parallel(n_jobs=ctx.n_jobs, return_as="generator")(jobs)
        chunks = list(
            tqdm(gen, total=len(jobs), disable=not ctx.progress, desc=name, unit="family")
        )
    rows = []
    for chunk in chunks:
        for r in chunk["rows"]:
            r["id"] = len(rows)
            r["selected"] = False
            rows.append(r)
    honest = honest_among(rows)
    msg = ""
    if honest is not None and honest.get("stable"):
        honest["selected"] = True
    else:
        msg = (
            f"no stable candidate among {len(rows)} bases; the honest row is the smallest "
            "validation error among the unstable ones"
        )
        ctx.warnings.append(f"{name}: {msg}")
    return SweepOutcome(
        name=name,
        rows=rows,
        honest=honest,
        paper_style=paper_style_among(rows),
        elapsed=time.perf_counter() - t0,
        n_grid_points=sum(c["n_grid_points"] for c in chunks),
        warning=msg,
    )


def paper_style_among(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The row with the smallest finite test ε (the paper's test-set selection)."""
    finite = [r for r in rows if math.isfinite(r.get("test_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["test_mean_abs"]) if finite else None


def honest_among(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The sweep's rule restricted to ``rows``: stable only, smallest validation ε."""
    stable = [r for r in rows if r.get("stable") and math.isfinite(r["val_mean_abs"])]
    if stable:
        return min(stable, key=lambda r: r["val_mean_abs"])
    finite = [r for r in rows if math.isfinite(r.get("val_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["val_mean_abs"]) if finite else None
