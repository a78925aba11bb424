"""Reproduce the paper's study end to end: data, EDMD, p-q-EDMD, trig p-q-EDMD, encoders, figures.

Run as ``koopman-pendulum reproduce`` or ``python -m scripts.reproduce_paper`` (``--help`` for
the options). Everything lands in ``--out`` (default ``results/paper``): ``results.md`` and
``results.csv`` (every table, the paper's numbers beside ours), ``results.json`` (machine-readable
figures and timings), ``sweeps/`` (one CSV per sweep, one row per distinct basis), ``models/``
(the selected models, :meth:`koopman_models.PQEDMD.save` files) and the PNG figures.

Protocols
---------
``paper``
    section 2 of the paper: from hanging at rest, ``u = A sin(ωt + φ)``, ``A ∈ (0.1, 1)``,
    ``ω ∈ (π, 3π)``, ``φ ∈ (0, 2π)``; 5 training rollouts of 222 samples (1110), 2 test rollouts
    of 245 (490), a long test rollout 3× longer (735) and a stability rollout 10× longer (2450),
    plus 3 validation rollouts of 245 drawn the same way. Also run through the simulated encoders
    and Kalman filters (section 4) with the same excitations.
``resonant`` (ours, harder)
    ω near the hanging pendulum's natural frequency ``√(g/l) ≈ 5.18 rad/s`` (4.5 … 6.0 rad/s),
    ``A ∈ (0.3, 0.8)``, rollouts of 500 samples (5 s), the other splits in proportion. Chosen
    (before fitting any model) so that the rod swings beyond horizontal without turning over and
    the cart stays on the track: over 12 draws of seed 11, median swing 1.4 rad, largest 2.6 rad
    from hanging, largest |x| 0.33 m (A up to 1 made some rollouts turn over).

Selection
---------
Every selection uses the validation rollouts only (the sweep's rule: stable models only, smallest
validation ε). The *paper-style* numbers pick, among the same bases, the one with the smallest
*test* ε, as the paper does (it has no validation split); they are labelled as such and are not an
honest estimate of the error on new data.

The stages are small functions of this module; the data collection itself is
:func:`pendulum_env.datasets.collect_excitation_rollouts` and the models are
:mod:`koopman_models`'s public API.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from koopman_models.polynomials import FAMILIES

PAPER_Q: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
ENCODER_Q: tuple[float, ...] = (0.1, *PAPER_Q)
#: The paper's Jacobi parameters (a, b) = (5, 3), used wherever Jacobi appears.
JACOBI_PARAMS: dict[str, float] = {"a": 5.0, "b": 3.0}
THETA = 2  # index of θ in [x, v, θ, ω]

#: Columns of results.csv (one row per model × selection × evaluation set).
CSV_COLUMNS: tuple[str, ...] = (
    "protocol",
    "table",
    "model",
    "selection",
    "family",
    "p",
    "q",
    "basis",
    "basis_with_input",
    "eval",
    "mean_abs",
    "max_abs",
    "val_mean_abs",
    "spectral_radius",
    "status",
    "paper_basis",
    "paper_mean_abs",
    "paper_max_abs",
    "note",
)

HONEST = "validation (honest)"
PAPER_STYLE = "test (paper-style)"
NO_SELECTION = "none (fixed basis)"


def _n_jobs(text: str) -> int:
    value = int(text)
    if value == 0:
        raise argparse.ArgumentTypeError("must be a positive number of workers or -1 (all cores)")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``reproduce`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="root seed of all the data")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smaller grids and fewer families (same code path), for a smoke test",
    )
    parser.add_argument(
        "--n-jobs", type=_n_jobs, default=2, help="joblib workers for the sweeps (-1: all cores)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Protocol:
    """A data protocol: excitation ranges and the number and length of the rollouts."""

    name: str
    title: str
    n_train: int = 5
    train_samples: int = 222
    n_val: int = 3
    val_samples: int = 245
    n_test: int = 2
    test_samples: int = 245
    long_factor: int = 3
    stability_factor: int = 10
    amplitude: tuple[float, float] = (0.1, 1.0)
    omega: tuple[float, float] = (math.pi, 3.0 * math.pi)
    phase: tuple[float, float] = (0.0, 2.0 * math.pi)


PAPER = Protocol("paper", "Paper protocol (section 2)")
RESONANT = Protocol(
    "resonant",
    "Resonant protocol (ours): ω near √(g/l), longer rollouts",
    train_samples=500,
    val_samples=500,
    test_samples=500,
    amplitude=(0.3, 0.8),
    omega=(4.5, 6.0),
)


@dataclass(frozen=True)
class TrigGrid:
    """One trig p-q-EDMD sweep: families × p × q × fit options."""

    families: tuple[str, ...] = FAMILIES
    p: tuple[int, ...] = (2, 3, 4, 5)
    q: tuple[float, ...] = PAPER_Q
    # The paper's plain least squares (None) and koopman_models' stability-constrained fit in
    # whitened coordinates ("clip"): trig bases are nearly rank-deficient (cos² + sin² = 1, and
    # sin θ ≈ π − θ near hanging), so the plain fit often has spurious eigenvalues > 1 (DESIGN.md).
    # The validation set (with the sweep's 10× stability test) chooses between them.
    stabilize: tuple[str | None, ...] = (None, "clip")
    prune: tuple[str | None, ...] = (None,)
    # Optional cap on the basis size (larger bases get an error row, refused before allocation);
    # None: the model's default. The paper's grid goes up to 903 observables for n = 6.
    max_observables: int | None = None


@dataclass(frozen=True)
class Grids:
    """Sweep grids (the paper's by default; ``--quick`` shrinks them, same code path)."""

    pq_p: tuple[int, ...] = (2, 3, 5)
    pq_q: tuple[float, ...] = PAPER_Q
    trig: TrigGrid = TrigGrid()
    encoder: TrigGrid = TrigGrid(p=(2, 3, 4), q=ENCODER_Q)
    # The resonant protocol has 2.25× more data per fit; p ≤ 4 halves the run (p = 5 added
    # about 40 s on 2 cores in a trial run).
    resonant: TrigGrid = TrigGrid(p=(2, 3, 4))
    quick: bool = False


QUICK = Grids(
    pq_p=(2, 3),
    pq_q=(0.5, 0.9, 1.3),
    trig=TrigGrid(families=("laguerre", "chebyshev_t"), p=(2, 3), q=(0.5, 0.9, 1.3)),
    encoder=TrigGrid(families=("chebyshev_t",), p=(2, 3), q=(0.1, 0.7, 1.3)),
    resonant=TrigGrid(families=("laguerre",), p=(2, 3), q=(0.5, 1.3)),
    quick=True,
)


@dataclass
class Context:
    """Run-wide settings and collected outputs."""

    out: Path
    seed: int
    grids: Grids
    n_jobs: int
    progress: bool
    csv_rows: list[dict[str, Any]] = field(default_factory=list)
    md: list[str] = field(default_factory=list)
    json: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    figures: list[str] = field(default_factory=list)
    models: dict[str, str] = field(default_factory=dict)
    summary: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


@contextlib.contextmanager
def _timed(ctx: Context, name: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        ctx.timings[name] = round(time.perf_counter() - t0, 3)


# ----------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------


def _split_seed(seed: int, protocol: str, split: str) -> int:
    """A seed per (root seed, protocol, split), independent of everything else."""
    import numpy as np

    words = [seed & 0xFFFFFFFF, *(ord(c) for c in protocol), 0, *(ord(c) for c in split)]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def collect_protocol(
    protocol: Protocol, seed: int, measurement: str | None = None
) -> dict[str, list[Any]]:
    """Rollouts of every split of ``protocol``: train, val, test, long (3×), stability (10×)."""
    from pendulum_env.datasets import collect_excitation_rollouts

    splits = {
        "train": (protocol.n_train, protocol.train_samples),
        "val": (protocol.n_val, protocol.val_samples),
        "test": (protocol.n_test, protocol.test_samples),
        "long": (1, protocol.long_factor * protocol.test_samples),
        "stability": (1, protocol.stability_factor * protocol.test_samples),
    }
    return {
        split: collect_excitation_rollouts(
            n,
            samples,
            seed=_split_seed(seed, protocol.name, split),
            measurement=measurement,
            amplitude=protocol.amplitude,
            omega=protocol.omega,
            phase=protocol.phase,
        )
        for split, (n, samples) in splits.items()
    }


def _data_summary(data: dict[str, list[Any]]) -> dict[str, Any]:
    import numpy as np

    out: dict[str, Any] = {}
    for split, rolls in data.items():
        states = np.concatenate([r.true_states for r in rolls])
        out[split] = {
            "n_rollouts": len(rolls),
            "samples": int(sum(r.n_samples for r in rolls)),
            "samples_each": [r.n_samples for r in rolls],
            "rejected_draws": int(sum(r.rejected for r in rolls)),
            "max_abs_x": float(np.abs(states[:, 0]).max()),
            "max_abs_theta_from_hanging": float(np.abs(states[:, THETA] - np.pi).max()),
            "excitations": [r.excitation for r in rolls],
        }
    return out


# ----------------------------------------------------------------------------------------------
# models and scores
# ----------------------------------------------------------------------------------------------


def _score(model: Any, trajs: list[tuple[Any, Any, float]]) -> dict[str, Any]:
    """ε, ε_M and the largest predicted |state| from one open-loop rollout per trajectory.

    The same errors as ``PQEDMD.score`` (``koopman_models.metrics.trajectory_errors`` over all
    states and samples, ``x_0`` included), computed from a single prediction so that the peak of
    the prediction comes for free. A diverging model gives inf, without a warning.
    """
    import numpy as np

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


def _model_from_config(cfg: dict[str, Any]) -> Any:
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
    import numpy as np

    out: dict[str, Any] = {"error": ""}
    try:
        with np.errstate(all="ignore"):
            model = _model_from_config(cfg).fit(train)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    return {**out, **score_model(model, evalsets)}


def _flat(result: dict[str, Any]) -> dict[str, Any]:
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
        out[name] = _score(model, trajs)
    return out


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return ";".join(_fmt(v) for v in value)
    return str(value)


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return "–"
    if math.isinf(v):
        return "inf"
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.2e}"
    return f"{v:.{digits}f}"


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
    honest = _honest_among(rows)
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
        paper_style=_test_selected(rows),
        elapsed=time.perf_counter() - t0,
        n_grid_points=sum(c["n_grid_points"] for c in chunks),
        warning=msg,
    )


def _test_selected(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    finite = [r for r in rows if math.isfinite(r.get("test_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["test_mean_abs"]) if finite else None


def _honest_among(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The sweep's rule restricted to ``rows``: stable only, smallest validation ε."""
    stable = [r for r in rows if r.get("stable") and math.isfinite(r["val_mean_abs"])]
    if stable:
        return min(stable, key=lambda r: r["val_mean_abs"])
    finite = [r for r in rows if math.isfinite(r.get("val_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["val_mean_abs"]) if finite else None


def _write_sweep_csv(ctx: Context, protocol: str, outcome: SweepOutcome) -> Path:
    from koopman_models.basis_sweep import TABLE_COLUMNS

    extra = sorted(
        {
            k
            for r in outcome.rows
            for k in r
            if k not in TABLE_COLUMNS and k != "config" and not k.endswith("_finite")
        }
    )
    cols = [c for c in TABLE_COLUMNS if c != "error"] + extra + ["error"]
    path = ctx.out / "sweeps" / f"{protocol}_{outcome.name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in outcome.rows:
            w.writerow([_fmt(r.get(c)) for c in cols])
    return path


def _csv_row(ctx: Context, **kw: Any) -> None:
    row = {c: "" for c in CSV_COLUMNS}
    for k, v in kw.items():
        if k not in row:
            raise KeyError(k)
        row[k] = _fmt(v) if not isinstance(v, float) else repr(v)
    ctx.csv_rows.append(row)


def _add_model_rows(
    ctx: Context,
    protocol: str,
    table: str,
    model: str,
    selection: str,
    r: dict[str, Any],
    evals: tuple[str, ...],
    paper: Any = None,
    paper_eval: str = "test",
    note: str = "",
) -> None:
    """One results.csv row per evaluation set of a selected sweep row ``r``."""
    basis = r.get("n_observables", r.get("n_final"))
    for ev in evals:
        if f"{ev}_mean_abs" not in r:
            continue
        is_paper = paper is not None and ev == paper_eval
        _csv_row(
            ctx,
            protocol=protocol,
            table=table,
            model=model,
            selection=selection,
            family=r["family"],
            p=r["p"],
            q=r.get("q"),
            basis=basis,
            basis_with_input=None if basis is None else basis + 1,
            eval=ev,
            mean_abs=float(r[f"{ev}_mean_abs"]),
            max_abs=float(r[f"{ev}_max_abs"]),
            val_mean_abs=float(r.get("val_mean_abs", math.nan)),
            spectral_radius=float(r.get("spectral_radius", math.nan)),
            status=r.get("status", ""),
            paper_basis=paper.basis if is_paper else None,
            paper_mean_abs=paper.mean_abs if is_paper else None,
            paper_max_abs=paper.max_abs if is_paper else None,
            note=note,
        )


def _brief(r: dict[str, Any] | None, evals: tuple[str, ...] = ("test", "long")) -> dict[str, Any]:
    """JSON-ready summary of a selected row."""
    if r is None:
        return {}
    out = {
        "family": r["family"],
        "p": r["p"],
        "q": r.get("q"),
        "stabilize": r.get("stabilize"),
        "prune": r.get("prune"),
        "basis_initial": r.get("n_initial"),
        "basis": r.get("n_observables", r.get("n_final")),
        "val_mean_abs": r.get("val_mean_abs"),
        "val_max_abs": r.get("val_max_abs"),
        "spectral_radius": r.get("spectral_radius"),
        "status": r.get("status"),
    }
    for ev in evals:
        for k in ("mean_abs", "max_abs", "max_abs_prediction"):
            if f"{ev}_{k}" in r:
                out[f"{ev}_{k}"] = r[f"{ev}_{k}"]
    return _jsonable(out)


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _opts(r: dict[str, Any] | None) -> str:
    if r is None:
        return ""
    parts = []
    if r.get("stabilize"):
        parts.append(f"stabilize={r['stabilize']}")
    if r.get("prune"):
        parts.append(f"prune={r['prune']}")
    return ", ".join(parts) or "plain LS"


def _save_model(ctx: Context, name: str, cfg: dict[str, Any], train: list[Any]) -> Any:
    """Refit a configuration on ``train`` and save it in models/ (returns the model)."""
    import numpy as np

    with np.errstate(all="ignore"):
        model = _model_from_config(cfg).fit(train)
    path = ctx.out / "models" / f"{name}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    ctx.models[name] = str(path.relative_to(ctx.out))
    return model


def _predict(model: Any, trajs: list[Any]) -> list[Any]:
    import numpy as np

    with np.errstate(all="ignore"):
        return [model.predict(t[0][0], t[1]) for t in trajs]


# ----------------------------------------------------------------------------------------------
# stages
# ----------------------------------------------------------------------------------------------


def stage_edmd(
    ctx: Context, protocol: str, train: list[Any], evalsets: dict[str, list[Any]]
) -> dict[int, dict[str, Any]]:
    """Traditional EDMD: Jacobi(5, 3) full tensor, p = 1 and p = 2 (no selection)."""
    from scripts import paper_reference as ref

    out = {}
    for p, paper in zip((1, 2), ref.EDMD, strict=True):
        cfg = {"family": "jacobi", "p": p, "family_params": JACOBI_PARAMS, "full_tensor": True}
        r = _flat(fit_and_score(cfg, train, evalsets))
        r.update(family="jacobi", p=p, q=None, config=cfg, status="fixed")
        out[p] = r
        if r.get("error"):
            ctx.warnings.append(f"{protocol} EDMD p={p}: {r['error']}")
            continue
        _add_model_rows(
            ctx,
            protocol,
            "edmd",
            f"EDMD Jacobi(5,3) full tensor p={p}",
            NO_SELECTION,
            r,
            tuple(evalsets),
            paper=paper if protocol == "paper" else None,
        )
    return out


def stage_pq(
    ctx: Context, protocol: str, train: list[Any], val: list[Any], evalsets: dict[str, list[Any]]
) -> SweepOutcome:
    """p-q-EDMD, Jacobi(5, 3), p ∈ {2, 3, 5}, q ∈ {0.3 … 1.3}, with (robust) pruning."""
    from scripts import paper_reference as ref

    g = ctx.grids
    oc = run_sweep(
        ctx,
        "pq_jacobi",
        train,
        val,
        evalsets,
        families=["jacobi"],
        p=list(g.pq_p),
        q=list(g.pq_q),
        prune=["robust"],
        family_params={"jacobi": JACOBI_PARAMS},
    )
    _write_sweep_csv(ctx, protocol, oc)
    paper = ref.PQ_EDMD if protocol == "paper" else None
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        if r is not None:
            _add_model_rows(
                ctx, protocol, "pq_edmd", "p-q-EDMD Jacobi(5,3)", sel, r, tuple(evalsets), paper
            )
    return oc


def _trig_sweep(
    ctx: Context,
    name: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    grid: TrigGrid,
) -> SweepOutcome:
    fams = list(grid.families)
    return run_sweep(
        ctx,
        name,
        train,
        val,
        evalsets,
        families=fams,
        p=list(grid.p),
        q=list(grid.q),
        trig=[THETA],
        prune=list(grid.prune),
        stabilize=list(grid.stabilize),
        family_params={"jacobi": JACOBI_PARAMS} if "jacobi" in fams else None,
        max_observables=grid.max_observables,
    )


def stage_trig(
    ctx: Context,
    protocol: str,
    train: list[Any],
    val: list[Any],
    evalsets: dict[str, list[Any]],
    grid: TrigGrid,
    *,
    name: str = "trig",
    table: str = "trig_table3",
) -> tuple[SweepOutcome, dict[str, dict[str, Any]]]:
    """Trig p-q-EDMD on θ over families × p × q × fit options; the Table 3 analogue."""
    from scripts import paper_reference as ref

    fams = list(grid.families)
    oc = _trig_sweep(ctx, name, train, val, evalsets, grid)
    _write_sweep_csv(ctx, protocol, oc)
    per_family: dict[str, dict[str, Any]] = {}
    for fam in fams:
        rows = [r for r in oc.rows if r["family"] == fam]
        honest, paper_style = _honest_among(rows), _test_selected(rows)
        per_family[fam] = {"honest": honest, "paper_style": paper_style}
        pref = None
        if protocol == "paper" and table == "trig_table3":
            mean, mx = ref.TRIG_TABLE3[fam]
            pref = ref.PaperResult("trig", fam, None, None, None, mean, mx)
        for sel, r in ((HONEST, honest), (PAPER_STYLE, paper_style)):
            if r is not None:
                _add_model_rows(
                    ctx,
                    protocol,
                    table,
                    f"trig p-q-EDMD {fam}",
                    sel,
                    r,
                    tuple(evalsets),
                    pref,
                    note=_opts(r),
                )
    return oc, per_family


def stage_long_term(
    ctx: Context,
    protocol: str,
    label: str,
    selections: dict[str, dict[str, Any] | None],
    paper: Any = None,
) -> None:
    """Rows for the long (3×) and stability (10×) rollouts of the selected models."""
    for sel, r in selections.items():
        if r is None:
            continue
        _add_model_rows(
            ctx,
            protocol,
            "long_term",
            label,
            sel,
            r,
            ("long", "stability"),
            paper,
            paper_eval="long",
            note=_opts(r),
        )


# ----------------------------------------------------------------------------------------------
# markdown
# ----------------------------------------------------------------------------------------------


def _md_table(header: list[str], rows: list[list[Any]]) -> str:
    cells = [h.replace("|", "\\|") for h in header]
    lines = ["| " + " | ".join(cells) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for row in rows:
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |")
    return "\n".join(lines)


def _pq(r: dict[str, Any] | None) -> tuple[str, str]:
    if r is None:
        return "–", "–"
    return _fmt(r["p"]), (_fmt(r.get("q")) or "–")


def _basis(r: dict[str, Any] | None) -> str:
    if r is None:
        return "–"
    b = r.get("n_observables", r.get("n_final"))
    if b is None:
        return "–"
    n0 = r.get("n_initial")
    return f"{b} (+1)" if n0 in (None, b) else f"{b} (+1) of {n0}"


def _sel_cells(r: dict[str, Any] | None, ev: str = "test") -> list[str]:
    if r is None:
        return ["–"] * 6
    p, q = _pq(r)
    return [
        p,
        q,
        _basis(r),
        _num(r.get(f"{ev}_mean_abs")),
        _num(r.get(f"{ev}_max_abs")),
        f"{r.get('status', '')}; {_opts(r)}",
    ]


def _md_sweep_header(oc: SweepOutcome) -> str:
    sizes = sorted({int(r["n_initial"]) for r in oc.rows})
    n_stable = sum(1 for r in oc.rows if r.get("stable"))
    n_err = sum(1 for r in oc.rows if r.get("status") == "error")
    refused = f", {n_err} refused or failed (see `error` in sweeps/)" if n_err else ""
    return (
        f"{oc.n_grid_points} grid points, **{len(oc.rows)} distinct bases** "
        f"(initial sizes {sizes[0]} … {sizes[-1]}){refused}; {n_stable} pass the sweep's "
        f"stability test; {oc.elapsed:.1f} s (sweep + held-out scoring)."
    )


# ----------------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------------


def _run_protocol(
    ctx: Context, protocol: Protocol, data: dict[str, list[Any]], grid: TrigGrid
) -> dict[str, Any]:
    """EDMD, p-q-EDMD, trig p-q-EDMD and long-term rollouts on one protocol's true-state data."""
    from pendulum_env.datasets import as_tuples
    from scripts import paper_reference as ref

    name = protocol.name
    train, val = as_tuples(data["train"]), as_tuples(data["val"])
    evalsets = {k: as_tuples(data[k]) for k in ("test", "long", "stability")}
    res: dict[str, Any] = {}
    with _timed(ctx, f"{name}.edmd"):
        res["edmd"] = stage_edmd(ctx, name, train, evalsets)
    with _timed(ctx, f"{name}.pq_edmd"):
        res["pq"] = stage_pq(ctx, name, train, val, evalsets)
    with _timed(ctx, f"{name}.trig"):
        res["trig"], res["trig_families"] = stage_trig(ctx, name, train, val, evalsets, grid)
    paper_long = ref.LONG_TERM["simulation"] if name == "paper" else None
    stage_long_term(
        ctx,
        name,
        "trig p-q-EDMD, selected (all families)",
        {HONEST: res["trig"].honest, PAPER_STYLE: res["trig"].paper_style},
        paper_long,
    )
    return res


def _figures_protocol(
    ctx: Context, protocol: Protocol, data: dict[str, list[Any]], res: dict[str, Any]
) -> dict[str, Any]:
    """Save the selected models and draw the test / long-term figures of a protocol."""
    from pendulum_env.datasets import as_tuples
    from scripts import paper_figures as pf

    name = protocol.name
    short = protocol.title.split(":")[0]
    train = as_tuples(data["train"])
    models: dict[str, Any] = {}
    if not res["edmd"][1].get("error"):
        models["EDMD p=1"] = _save_model(ctx, f"{name}_edmd_p1", res["edmd"][1]["config"], train)
    if res["pq"].honest is not None:
        models["p-q-EDMD"] = _save_model(ctx, f"{name}_pq_edmd", res["pq"].honest["config"], train)
    if res["trig"].honest is not None:
        models["trig p-q-EDMD"] = _save_model(
            ctx, f"{name}_trig_pq_edmd", res["trig"].honest["config"], train
        )
    if res["trig"].paper_style is not None:
        models["trig (test-selected)"] = _save_model(
            ctx, f"{name}_trig_pq_edmd_test_selected", res["trig"].paper_style["config"], train
        )
    dt = data["train"][0].dt
    prefix = "" if name == "paper" else f"{name}_"
    ctx.figures.append(
        pf.plot_rollouts(
            as_tuples(data["train"] + data["test"]),
            ctx.out / f"{prefix}fig2_excitation_rollouts.png",
            labels=[f"train {i}" for i in range(len(data["train"]))]
            + [f"test {i}" for i in range(len(data["test"]))],
            title=f"{short}: training and test rollouts with their inputs",
        ).name
    )
    test = as_tuples(data["test"])
    main = {k: v for k, v in models.items() if k != "trig (test-selected)"}
    ctx.figures.append(
        pf.plot_predictions(
            [t[0] for t in test],
            {k: _predict(m, test) for k, m in main.items()},
            dt,
            ctx.out / f"{prefix}fig3_4_5_test_predictions.png",
            title=f"{short}: test rollouts, true (solid) vs models (validation-selected)",
        ).name
    )
    for split, fig, factor in (
        ("long", "fig9_long_term", protocol.long_factor),
        ("stability", "stability_10x", protocol.stability_factor),
    ):
        trajs = as_tuples(data[split])
        sel = {k: models[k] for k in ("p-q-EDMD", "trig p-q-EDMD") if k in models}
        ctx.figures.append(
            pf.plot_predictions(
                [t[0] for t in trajs],
                {k: _predict(m, trajs) for k, m in sel.items()},
                dt,
                ctx.out / f"{prefix}{fig}.png",
                title=f"{short}: rollout {factor}× longer than the test rollouts",
            ).name
        )
    return models


def run_encoder(ctx: Context, sim: dict[str, list[Any]]) -> dict[str, Any]:
    """Section 4 on the simulated rig: encoders + Kalman filters, same excitations as ``sim``."""
    import numpy as np

    from pendulum_env.datasets import as_tuples
    from scripts import paper_figures as pf
    from scripts import paper_reference as ref

    g = ctx.grids
    with _timed(ctx, "encoder.data"):
        data = collect_protocol(PAPER, ctx.seed, measurement="encoder")
    # Same seeds, same excitations: the true states must be the simulated ones.
    same = all(
        (a.true_states == b.true_states).all()
        for split in sim
        for a, b in zip(sim[split], data[split], strict=True)
    )
    train, val = as_tuples(data["train"]), as_tuples(data["val"])
    evalsets = {
        "test": as_tuples(data["test"]),
        "test_true": as_tuples(data["test"], true=True),
        "long": as_tuples(data["long"]),
        "long_true": as_tuples(data["long"], true=True),
        "stability_true": as_tuples(data["stability"], true=True),
    }
    with _timed(ctx, "encoder.edmd"):
        cfg = {"family": "jacobi", "p": 1, "family_params": JACOBI_PARAMS, "full_tensor": True}
        edmd = _flat(fit_and_score(cfg, train, evalsets))
        edmd.update(family="jacobi", p=1, q=None, config=cfg, status="fixed")
    if not edmd.get("error"):
        _add_model_rows(
            ctx, "paper_encoder", "edmd", "EDMD Jacobi(5,3) p=1", NO_SELECTION, edmd, ("test",)
        )
    with _timed(ctx, "encoder.trig"):
        oc = _trig_sweep(ctx, "trig", train, val, evalsets, g.encoder)
    _write_sweep_csv(ctx, "paper_encoder", oc)
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        if r is None:
            continue
        _add_model_rows(
            ctx,
            "paper_encoder",
            "encoder",
            "trig p-q-EDMD on Kalman estimates",
            sel,
            r,
            ("test", "test_true"),
            ref.EXPERIMENT["selected"],
            note=_opts(r),
        )
        _add_model_rows(
            ctx,
            "paper_encoder",
            "long_term",
            "trig p-q-EDMD on Kalman estimates",
            sel,
            r,
            ("long", "long_true", "stability_true"),
            ref.LONG_TERM["experiment"],
            paper_eval="long",
            note=_opts(r),
        )
    # Figures 7 and 8 and the long-term figure of the measured data.
    dt = data["train"][0].dt
    # The test rollout that swings most, as the paper's Figure 7 shows a lively one.
    r0 = max(data["test"], key=lambda r: float(np.ptp(r.true_states[:, THETA])))
    ctx.figures.append(
        pf.plot_kalman(
            r0.true_states, r0.measurements, r0.states, dt, ctx.out / "fig7_kalman.png"
        ).name
    )
    models: dict[str, Any] = {}
    if not edmd.get("error"):
        models["EDMD p=1"] = _save_model(ctx, "paper_encoder_edmd_p1", cfg, train)
    if oc.honest is not None:
        models["trig p-q-EDMD"] = _save_model(
            ctx, "paper_encoder_trig_pq_edmd", oc.honest["config"], train
        )
    test = evalsets["test"]
    ctx.figures.append(
        pf.plot_predictions(
            [t[0] for t in test],
            {k: _predict(m, test) for k, m in models.items()},
            dt,
            ctx.out / "fig8_encoder_test_predictions.png",
            title="Simulated rig (encoders + Kalman): filtered test rollouts (solid) vs models",
            truth_label="Kalman estimate",
        ).name
    )
    long = evalsets["long"]
    if "trig p-q-EDMD" in models:
        ctx.figures.append(
            pf.plot_predictions(
                [t[0] for t in long],
                {"trig p-q-EDMD": _predict(models["trig p-q-EDMD"], long)},
                dt,
                ctx.out / "fig9_long_term_encoder.png",
                title="Simulated rig: 3× longer rollout, Kalman estimate (solid) vs model",
                truth_label="Kalman estimate",
            ).name
        )
    kal_err = {
        "v_rms": _rms([r.states[:, 1] - r.true_states[:, 1] for r in data["test"]]),
        "omega_rms": _rms([r.states[:, 3] - r.true_states[:, 3] for r in data["test"]]),
        "x_rms": _rms([r.states[:, 0] - r.true_states[:, 0] for r in data["test"]]),
        "theta_rms": _rms([r.states[:, 2] - r.true_states[:, 2] for r in data["test"]]),
    }
    return {
        "sweep": oc,
        "edmd": edmd,
        "models": models,
        "same_true_states": same,
        "kalman_test_rms": kal_err,
    }


def _rms(parts: list[Any]) -> float:
    import numpy as np

    d = np.concatenate(parts)
    return float(np.sqrt(np.mean(d**2)))


def run(args: argparse.Namespace) -> int:
    """Run the whole reproduction and write every output into ``args.out``."""
    import os
    import sys

    if "numpy" not in sys.modules:
        # One BLAS thread, as in the joblib workers (loky gives each cpu_count // n_jobs): the
        # numbers then do not depend on --n-jobs, and 2 workers do not oversubscribe 2 cores.
        # (Without effect when numpy is already imported, e.g. under pytest.)
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    import numpy as np

    from scripts import paper_figures as pf
    from scripts import paper_reference as ref

    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grids = QUICK if args.quick else Grids()
    ctx = Context(
        out=out,
        seed=int(args.seed),
        grids=grids,
        n_jobs=int(args.n_jobs),
        progress=not getattr(args, "no_progress", False),
    )
    print(f"reproduce: seed {ctx.seed}, {'quick' if grids.quick else 'full'} grids, out {out}")

    # --- data ---------------------------------------------------------------------------
    with _timed(ctx, "paper.data"):
        paper_data = collect_protocol(PAPER, ctx.seed)
    with _timed(ctx, "resonant.data"):
        res_data = collect_protocol(RESONANT, ctx.seed)

    # --- simulation, paper protocol -----------------------------------------------------
    paper_res = _run_protocol(ctx, PAPER, paper_data, grids.trig)
    with _timed(ctx, "paper.figures"):
        paper_models = _figures_protocol(ctx, PAPER, paper_data, paper_res)

    # --- simulated rig --------------------------------------------------------------------
    enc = run_encoder(ctx, paper_data)

    # --- harder protocol ------------------------------------------------------------------
    res_res = _run_protocol(ctx, RESONANT, res_data, grids.resonant)
    with _timed(ctx, "resonant.figures"):
        res_models = _figures_protocol(ctx, RESONANT, res_data, res_res)

    # --- eigenvalues ----------------------------------------------------------------------
    eig = {f"paper: {k}": m.eigenvalues() for k, m in paper_models.items()}
    eig.update({f"encoder: {k}": m.eigenvalues() for k, m in enc["models"].items() if "trig" in k})
    eig.update({f"resonant: {k}": m.eigenvalues() for k, m in res_models.items() if "trig" in k})
    ctx.figures.append(pf.plot_eigenvalues(eig, out / "eigenvalues.png").name)
    radii = {k: float(np.max(np.abs(v))) if len(v) else 0.0 for k, v in eig.items()}

    ctx.timings["total"] = round(time.perf_counter() - t_start, 3)

    # --- outputs --------------------------------------------------------------------------
    _write_csv(ctx)
    ctx.json = _build_json(ctx, paper_data, res_data, paper_res, enc, res_res, radii, ref)
    (out / "results.json").write_text(json.dumps(_jsonable(ctx.json), indent=2), encoding="utf-8")
    md = _build_markdown(ctx, paper_data, res_data, paper_res, enc, res_res, radii)
    (out / "results.md").write_text(md, encoding="utf-8")
    _print_summary(ctx, paper_res, enc, res_res)
    return 0


def _write_csv(ctx: Context) -> None:
    with (ctx.out / "results.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        w.writerows(ctx.csv_rows)


def _sweep_json(oc: SweepOutcome, evals: tuple[str, ...]) -> dict[str, Any]:
    return {
        "n_grid_points": oc.n_grid_points,
        "n_distinct_bases": len(oc.rows),
        "basis_sizes_initial": sorted({int(r["n_initial"]) for r in oc.rows}),
        "n_stable": sum(1 for r in oc.rows if r.get("stable")),
        "elapsed_s": round(oc.elapsed, 3),
        "honest": _brief(oc.honest, evals),
        "paper_style": _brief(oc.paper_style, evals),
        "warning": oc.warning,
    }


def _build_json(ctx, paper_data, res_data, paper_res, enc, res_res, radii, ref) -> dict[str, Any]:
    def proto(res: dict[str, Any], data: dict[str, Any], p: Protocol) -> dict[str, Any]:
        evals = ("test", "long", "stability")
        return {
            "protocol": asdict(p),
            "data": _data_summary(data),
            "edmd": {
                f"p{p_}": {
                    "basis": r.get("n_observables"),
                    "spectral_radius": r.get("spectral_radius"),
                    **{
                        f"{ev}_{k}": r.get(ev, {}).get(k)
                        for ev in evals
                        for k in ("mean_abs", "max_abs")
                    },
                    "error": r.get("error", ""),
                }
                for p_, r in res["edmd"].items()
            },
            "pq_edmd": _sweep_json(res["pq"], evals),
            "trig": _sweep_json(res["trig"], evals),
            "trig_per_family": {
                fam: {
                    "honest": _brief(v["honest"], evals),
                    "paper_style": _brief(v["paper_style"], evals),
                }
                for fam, v in res["trig_families"].items()
            },
        }

    return {
        "seed": ctx.seed,
        "quick": ctx.grids.quick,
        "n_jobs": ctx.n_jobs,
        "grids": asdict(ctx.grids),
        "timings_s": ctx.timings,
        "paper": proto(paper_res, paper_data, PAPER),
        "paper_encoder": {
            "same_true_states_as_simulation": enc["same_true_states"],
            "kalman_test_rms": enc["kalman_test_rms"],
            "edmd_p1": {k: enc["edmd"].get(k, {}) for k in ("test", "test_true")},
            "trig": _sweep_json(
                enc["sweep"], ("test", "test_true", "long", "long_true", "stability_true")
            ),
        },
        "resonant": proto(res_res, res_data, RESONANT),
        "eigenvalue_radius": radii,
        "models": ctx.models,
        "figures": ctx.figures,
        "warnings": ctx.warnings,
        "reference": ref.as_dict(),
    }


def _md_headline(paper_res: dict[str, Any], enc: dict[str, Any]) -> str:
    """One table with the paper's headline numbers beside ours (paper protocol)."""
    from scripts import paper_reference as ref

    def pair(r: dict[str, Any] | None, ev: str) -> str:
        if r is None or f"{ev}_mean_abs" not in r:
            return "–"
        return f"{_num(r[f'{ev}_mean_abs'])} / {_num(r[f'{ev}_max_abs'])}"

    def ppair(pr: Any) -> str:
        return f"{_num(pr.mean_abs)} / {_num(pr.max_abs)}"

    rows = []
    for (p, r), pr in zip(paper_res["edmd"].items(), ref.EDMD, strict=True):
        rows.append(
            [
                f"EDMD Jacobi(5,3) p = {p}",
                NO_SELECTION,
                _basis(r),
                pair(r, "test"),
                ppair(pr),
                pair(r, "long"),
                "–",
                pair(r, "stability"),
            ]
        )
    lt = ref.LONG_TERM["simulation"]
    for label, oc, pr, plong in (
        ("p-q-EDMD Jacobi(5,3)", paper_res["pq"], ref.PQ_EDMD, None),
        ("trig p-q-EDMD", paper_res["trig"], ref.TRIG_BEST, lt),
    ):
        for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
            name = f"{label}, {r['family']} p = {_pq(r)[0]}, q = {_pq(r)[1]}" if r else label
            rows.append(
                [
                    name,
                    sel,
                    _basis(r),
                    pair(r, "test"),
                    ppair(pr),
                    pair(r, "long"),
                    ppair(plong) if plong else "–",
                    pair(r, "stability"),
                ]
            )
    oc = enc["sweep"]
    pe, pl = ref.EXPERIMENT["selected"], ref.LONG_TERM["experiment"]
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        name = "simulated rig: trig p-q-EDMD" + (
            f", {r['family']} p = {_pq(r)[0]}, q = {_pq(r)[1]}" if r else ""
        )
        rows.append(
            [
                f"{name} (vs filtered; vs true)",
                sel,
                _basis(r),
                f"{pair(r, 'test')}; {pair(r, 'test_true')}",
                ppair(pe),
                f"{pair(r, 'long')}; {pair(r, 'long_true')}",
                ppair(pl),
                pair(r, "stability_true"),
            ]
        )
    return _md_table(
        [
            "model",
            "selection",
            "basis",
            "test ε / ε_M",
            "paper ε / ε_M",
            "3× ε / ε_M",
            "paper 3×",
            "10× ε / ε_M",
        ],
        rows,
    )


def _md_data(data: dict[str, list[Any]]) -> str:
    s = _data_summary(data)
    rows = [
        [
            split,
            v["n_rollouts"],
            f"{v['samples']} ({'/'.join(str(n) for n in sorted(set(v['samples_each'])))} each)",
            v["rejected_draws"],
            _num(v["max_abs_x"], 3),
            _num(v["max_abs_theta_from_hanging"], 3),
        ]
        for split, v in s.items()
    ]
    return _md_table(
        [
            "split",
            "rollouts",
            "samples (steps)",
            "draws rejected (track)",
            "max |x| [m]",
            "max |θ − π| [rad]",
        ],
        rows,
    )


def _md_edmd(res: dict[str, Any], paper: bool) -> str:
    from scripts import paper_reference as ref

    rows = []
    for (p, r), pr in zip(res["edmd"].items(), ref.EDMD, strict=True):
        if r.get("error"):
            rows.append([f"p = {p}", "error", r["error"], *[""] * 7])
            continue
        rows.append(
            [
                f"Jacobi(5,3) full tensor p = {p}",
                f"{r['n_observables']} (+1)",
                pr.basis if paper else "–",
                _num(r["test"]["mean_abs"]),
                _num(pr.mean_abs) if paper else "–",
                _num(r["test"]["max_abs"]),
                _num(pr.max_abs) if paper else "–",
                f"{_num(r['long']['mean_abs'])} / {_num(r['long']['max_abs'])}",
                f"{_num(r['stability']['mean_abs'])} / {_num(r['stability']['max_abs'])}",
                _num(r["spectral_radius"]),
            ]
        )
    return _md_table(
        [
            "model",
            "basis",
            "paper basis",
            "ε test",
            "paper ε",
            "ε_M test",
            "paper ε_M",
            "3× ε / ε_M",
            "10× ε / ε_M",
            "ρ(A)",
        ],
        rows,
    )


def _md_pq(oc: SweepOutcome, paper: bool) -> str:
    from scripts import paper_reference as ref

    pr = ref.PQ_EDMD
    rows = []
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        c = _sel_cells(r)
        rows.append(
            [
                sel,
                *c[:3],
                _num(r.get("val_mean_abs")) if r else "–",
                c[3],
                _num(pr.mean_abs) if paper else "–",
                c[4],
                _num(pr.max_abs) if paper else "–",
                f"{_num(r.get('long_mean_abs'))} / {_num(r.get('long_max_abs'))}" if r else "–",
                c[5],
            ]
        )
    head = _md_sweep_header(oc)
    if paper:
        head += (
            f" The paper: {ref.PQ_EDMD_DISTINCT_BASES} distinct bases (6 … 173 elements with the "
            f"input), selected basis {pr.basis} elements."
        )
    return (
        head
        + "\n\n"
        + _md_table(
            [
                "selection",
                "p",
                "q",
                "basis",
                "ε val",
                "ε test",
                "paper ε",
                "ε_M test",
                "paper ε_M",
                "3× ε / ε_M",
                "status; fit",
            ],
            rows,
        )
    )


def _md_trig(res: dict[str, Any], paper: bool) -> str:
    from scripts import paper_reference as ref

    rows = []
    for fam, v in res["trig_families"].items():
        h, t = v["honest"], v["paper_style"]
        ph = ref.TRIG_TABLE3.get(fam) if paper else None
        hc, tc = _sel_cells(h), _sel_cells(t)
        rows.append(
            [fam, *hc[:5], hc[5], *tc[:5], _num(ph[0]) if ph else "–", _num(ph[1]) if ph else "–"]
        )
    table = _md_table(
        [
            "family",
            "honest p",
            "q",
            "basis",
            "ε",
            "ε_M",
            "status; fit",
            "test-sel. p",
            "q",
            "basis",
            "ε",
            "ε_M",
            "paper ε",
            "paper ε_M",
        ],
        rows,
    )
    oc = res["trig"]
    best = ""
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        if r is not None:
            p, q = _pq(r)
            best += (
                f"\n- overall, {sel}: **{r['family']} p = {p}, q = {q}, {_basis(r)} observables**, "
                f"test ε = {_num(r.get('test_mean_abs'))}, ε_M = {_num(r.get('test_max_abs'))} "
                f"({r.get('status')}; {_opts(r)})"
            )
    if paper:
        b = ref.TRIG_BEST
        best += (
            f"\n- the paper: {b.family} p = {b.p}, q = {b.q}, {b.basis} observables, "
            f"ε = {b.mean_abs}, ε_M = {b.max_abs} (test-selected)"
        )
    return _md_sweep_header(oc) + "\n\n" + table + "\n" + best


def _md_long(oc: SweepOutcome, paper: bool, factor_long: int, factor_stab: int) -> str:
    from scripts import paper_reference as ref

    pr = ref.LONG_TERM["simulation"]
    rows = []
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        if r is None:
            continue
        p, q = _pq(r)
        rows.append(
            [
                sel,
                f"{r['family']} p={p} q={q}",
                _basis(r),
                _num(r.get("long_mean_abs")),
                _num(r.get("long_max_abs")),
                _num(pr.mean_abs) if paper else "–",
                _num(pr.max_abs) if paper else "–",
                _num(r.get("stability_mean_abs")),
                _num(r.get("stability_max_abs")),
                _num(r.get("stability_max_abs_prediction")),
                _num(r.get("spectral_radius")),
            ]
        )
    return _md_table(
        [
            "selection",
            "model",
            "basis",
            f"{factor_long}× ε",
            f"{factor_long}× ε_M",
            "paper ε",
            "paper ε_M",
            f"{factor_stab}× ε",
            f"{factor_stab}× ε_M",
            f"{factor_stab}× max|x̂|",
            "ρ(A)",
        ],
        rows,
    )


def _md_encoder(enc: dict[str, Any]) -> str:
    from scripts import paper_reference as ref

    oc = enc["sweep"]
    ps, pl = ref.EXPERIMENT["selected"], ref.LONG_TERM["experiment"]
    k = enc["kalman_test_rms"]
    lines = [
        f"Same excitations and true states as the simulation: {enc['same_true_states']}. "
        f"Kalman RMS errors on the test rollouts: x {_num(k['x_rms'] * 1e3, 2)} mm, "
        f"v {_num(k['v_rms'], 4)} m/s, θ {_num(k['theta_rms'] * 1e3, 2)} mrad, "
        f"ω {_num(k['omega_rms'], 4)} rad/s.",
        "",
        _md_sweep_header(oc),
        "",
    ]
    rows = []
    e = enc["edmd"]
    if not e.get("error"):
        rows.append(
            [
                "EDMD p = 1 (fixed)",
                "–",
                "–",
                f"{e['n_observables']} (+1)",
                _num(e["test"]["mean_abs"]),
                _num(e["test"]["max_abs"]),
                _num(e["test_true"]["mean_abs"]),
                _num(e["test_true"]["max_abs"]),
                "–",
                "–",
                "–",
            ]
        )
    for sel, r in ((HONEST, oc.honest), (PAPER_STYLE, oc.paper_style)):
        if r is None:
            continue
        p, q = _pq(r)
        rows.append(
            [
                f"trig p-q-EDMD, {sel}",
                f"{r['family']} {p}",
                q,
                _basis(r),
                _num(r.get("test_mean_abs")),
                _num(r.get("test_max_abs")),
                _num(r.get("test_true_mean_abs")),
                _num(r.get("test_true_max_abs")),
                f"{_num(r.get('long_mean_abs'))} / {_num(r.get('long_max_abs'))}",
                f"{_num(r.get('long_true_mean_abs'))} / {_num(r.get('long_true_max_abs'))}",
                f"{r.get('status')}; {_opts(r)}",
            ]
        )
    lines.append(
        _md_table(
            [
                "model",
                "family p",
                "q",
                "basis",
                "ε vs filtered",
                "ε_M vs filtered",
                "ε vs true",
                "ε_M vs true",
                "3× ε / ε_M (filtered)",
                "3× ε / ε_M (true)",
                "status; fit",
            ],
            rows,
        )
    )
    lines.append(
        f"\nThe paper (real rig): {ps.family} p = {ps.p}, q = {ps.q}, {ps.basis} observables, "
        f"ε = {ps.mean_abs}, ε_M = {ps.max_abs} (selected on ε_M over the test set); best ε "
        f"{ref.EXPERIMENT['best_mean'].mean_abs} with p = 4, q = 0.9 (85 observables); "
        f"long-term (3×) ε = {pl.mean_abs}, ε_M = {pl.max_abs}."
    )
    return "\n".join(lines)


def _same_family_count(res: dict[str, Any]) -> int:
    """How many families share the most common test ε (4 digits) of their test-selected basis."""
    from collections import Counter

    vals = [
        _num(v["paper_style"].get("test_mean_abs"))
        for v in res["trig_families"].values()
        if v["paper_style"] is not None
    ]
    return max(Counter(vals).values()) if vals else 0


def _diverges(r: dict[str, Any]) -> bool:
    """Whether a fixed model's 10× rollout blew up (error above 10 in the mixed units)."""
    v = r.get("stability", {}).get("mean_abs", math.inf)
    return not (math.isfinite(v) and v < 10.0)


def _ratio(ours: Any, paper: float) -> str:
    try:
        v = float(ours)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(v) or v <= 0:
        return "–"
    return f"{paper / v:.1f}× smaller" if v < paper else f"{v / paper:.1f}× larger"


def _md_differences(
    paper_res: dict[str, Any], enc: dict[str, Any], data: dict[str, Any], quick: bool = False
) -> str:
    from scripts import paper_reference as ref

    e1 = paper_res["edmd"][1]
    e2 = paper_res["edmd"][2]
    pq = paper_res["pq"].honest
    tr = paper_res["trig"].honest
    trp = paper_res["trig"].paper_style
    s = _data_summary(data)
    swing = max(v["max_abs_theta_from_hanging"] for v in s.values())
    swing_test = s["test"]["max_abs_theta_from_hanging"]
    items = [
        "- **Physics.** We integrate the corrected Lagrangian equations of DESIGN.md, not the "
        "paper's eq. 2 (whose angular denominator is dimensionally inconsistent and whose cart "
        "equation lacks the `m g sin θ cos θ` coupling). With the paper's amplitudes and this "
        f"physics the rod swings at most {swing_test:.2f} rad from hanging on the test rollouts "
        f"({swing:.2f} rad over all splits): over 2.45 s "
        "every basis predicts well, so our errors are several times below the paper's and the "
        "bases barely differ on the short test; the 3× and 10× rollouts and the resonant protocol "
        "are where they do. The paper's larger errors may come from its eq. 2 (other dynamics), "
        "which we cannot check. We do not tune the protocol to match.",
    ]
    if not e1.get("error"):
        items.append(
            f"- **EDMD p = 1**: ε = {_num(e1['test']['mean_abs'])} vs the paper's 1.31 "
            f"({_ratio(e1['test']['mean_abs'], 1.31)}). **p = 2** (81 observables): ε = "
            f"{_num(e2.get('test', {}).get('mean_abs'))} vs 1.77; the paper also saw p = 2 get "
            "worse than p = 1 and blamed numerical issues; here the full tensor p = 2 fit has "
            f"ρ(A) = {_num(e2.get('spectral_radius'))} and its 10× open-loop rollout "
            f"{'diverges' if _diverges(e2) else 'stays bounded'} (p = 1: ρ = "
            f"{_num(e1.get('spectral_radius'))}, "
            f"{'diverges' if _diverges(e1) else 'stays bounded'})."
        )
    grid = "the reduced grid of --quick" if quick else "the paper's grid"
    if pq is not None:
        items.append(
            f"- **p-q-EDMD**: {len(paper_res['pq'].rows)} distinct bases over {grid} "
            f"(the paper: 12; the p-q rule `‖α‖_q < p` of DESIGN.md reproduces the paper's sizes). "
            f"Validation selects {_basis(pq)} observables (paper: 33); test ε "
            f"{_num(pq.get('test_mean_abs'))} vs 0.62. Pruning is the robust variant of "
            "koopman_models (the paper's eq. 11 divides by |ψ(y)|, which crosses zero)."
        )
    if tr is not None:
        items.append(
            f"- **Trig p-q-EDMD**: validation selects {tr['family']} p = {_pq(tr)[0]}, q = "
            f"{_pq(tr)[1]} ({_basis(tr)}), test ε = {_num(tr.get('test_mean_abs'))} "
            f"(paper: Laguerre p = 4, q = 0.7, 65, ε = 0.1712). "
            + (
                f"Selecting on test instead gives {trp['family']} p = {_pq(trp)[0]}, q = "
                f"{_pq(trp)[1]}, ε = {_num(trp.get('test_mean_abs'))}. "
                if trp is not None
                else ""
            )
            + "The family ranking is not reproducible in principle: a p-q set is downward closed, "
            "so without pruning every family spans the same functions and differs only in "
            "conditioning (DESIGN.md); the paper's ranking reflects its numerics and its test-set "
            f"selection. Here {_same_family_count(paper_res)} of the "
            f"{len(paper_res['trig_families'])} families' test-selected bases give the same test "
            "ε to 4 digits. The trig bases are nearly rank-deficient (cos² + sin² = 1, and "
            "sin θ ≈ π − θ near hanging), so the plain least-squares fit often has spurious "
            "eigenvalues above 1 and diverges over long horizons; we sweep the paper's plain fit "
            "and koopman_models' stability-constrained fit (`stabilize='clip'`) side by side and "
            "let the validation set (with the sweep's 10× stability check) choose."
        )
    items += [
        "- **Scaling.** The paper does not say how data are mapped into each family's domain; we "
        "use koopman_models' default (`scaling='domain'`: the training range of each embedded "
        "variable onto the family's domain), which changes conditioning and pruning, not the span.",
        "- **Selection on test.** The paper picks its bases on the test set; those numbers are "
        "optimistic. Our honest rows select on 3 validation rollouts (never on test); the "
        "paper-style rows are given for comparison only.",
        "- **Simulated rig.** Encoder noise and quantization are assumptions (EncoderNoise's "
        "defaults: 0.1 mm and 4096 counts/turn, σ 0.5 mm and 1 mrad); the real rig has unmodelled "
        "friction, backlash and motor dynamics, so the paper's experimental errors (ε 0.85) are "
        "not comparable in size; the filtered data here differ from the truth only by the Kalman "
        "filter's lag and noise.",
        "- **Basis counts.** `basis` is the number of state observables after dropping dependent "
        "columns and pruning; `(+1)` is the input, as the paper counts (its 17 = 16 + 1).",
    ]
    del ref
    return "\n".join(items)


def _grid_text(grid: TrigGrid) -> str:
    fits = ", ".join("plain LS" if v is None else f"stabilize={v}" for v in grid.stabilize)
    return (
        f"families {', '.join(grid.families)}; p ∈ {list(grid.p)}, q ∈ {list(grid.q)}; fit: "
        f"{fits}"
        + (
            f"; bases above {grid.max_observables} observables refused"
            if grid.max_observables
            else ""
        )
    )


def _build_markdown(ctx, paper_data, res_data, paper_res, enc, res_res, radii) -> str:
    g = ctx.grids
    t = ctx.timings
    parts = [
        "# Reproduction of Garcia-Tenorio et al. (2021), trigonometric embeddings in p-q-EDMD",
        "",
        f"Command: `koopman-pendulum reproduce --seed {ctx.seed} --out {ctx.out}"
        f"{' --quick' if g.quick else ''} --n-jobs {ctx.n_jobs}` "
        f"({'quick grids' if g.quick else 'full grids'}); total {t.get('total', 0):.1f} s.",
        "",
        "**How to read the tables.** ε is the mean and ε_M the max absolute error over all states "
        "and samples of an open-loop rollout from each rollout's first state with its recorded "
        "inputs (the paper's metric, states in m, m/s, rad, rad/s mixed). "
        f"*{HONEST}*: the basis is chosen on the validation rollouts (stable models only, smallest "
        f"ε); the test rollouts never influence it: these are the honest numbers. *{PAPER_STYLE}*: "
        "the basis with the smallest test ε, as the paper selects; optimistic, for comparison "
        "only. `status` is the sweep's stability verdict (`ok`, `unstable`: spectral radius > "
        "1.001, `diverged`: a 10× validation rollout leaves 10× the data's range); `fit` is the "
        "least-squares variant.",
        "",
        "## Headline: the paper's numbers beside ours (paper protocol)",
        "",
        _md_headline(paper_res, enc),
        "",
        "Details, per-family tables and the resonant protocol below; the reasons for the "
        "differences at the end.",
        "",
        "## Data",
        "",
        f"### {PAPER.title}",
        "",
        f"A ∈ {PAPER.amplitude}, ω ∈ (π, 3π) rad/s, φ ∈ (0, 2π), from hanging at rest; "
        "dt = 0.01 s; a rollout whose cart leaves the ±0.5 m track is redrawn.",
        "",
        _md_data(paper_data),
        "",
        f"### {RESONANT.title}",
        "",
        f"A ∈ {RESONANT.amplitude}, ω ∈ {RESONANT.omega} rad/s (√(g/l) = 5.18 rad/s), φ ∈ (0, 2π).",
        "",
        _md_data(res_data),
        "",
        "## 1. Traditional EDMD (paper section 2, Figure 3)",
        "",
        _md_edmd(paper_res, True),
        "",
        "## 2. p-q-EDMD, Jacobi(5, 3) with pruning (Figure 4)",
        "",
        _md_pq(paper_res["pq"], True),
        "",
        "## 3. Trig p-q-EDMD on θ: Table 3 analogue (Figure 5)",
        "",
        f"{_grid_text(g.trig)}. Per family: the honest "
        "(validation-selected) basis and the paper-style (test-selected) one, with the paper's "
        "Table 3 beside.",
        "",
        _md_trig(paper_res, True),
        "",
        "## 4. Long-term rollouts (Figure 9)",
        "",
        _md_long(paper_res["trig"], True, PAPER.long_factor, PAPER.stability_factor),
        "",
        "## 5. Simulated rig: encoders + Kalman filters (section 4, Figures 7, 8)",
        "",
        f"Measurements [x, θ] only; velocities from the two constant-acceleration Kalman filters; "
        f"models fitted on the filtered data; trig sweep: {_grid_text(g.encoder)}. "
        "Errors against the filtered states (what the "
        "paper could measure) and against the true states.",
        "",
        _md_encoder(enc),
        "",
        f"## 6. {RESONANT.title}",
        "",
        "### Traditional EDMD",
        "",
        _md_edmd(res_res, False),
        "",
        "### p-q-EDMD, Jacobi(5, 3) with pruning",
        "",
        _md_pq(res_res["pq"], False),
        "",
        "### Trig p-q-EDMD (Table 3 analogue)",
        "",
        f"{_grid_text(g.resonant)}.",
        "",
        _md_trig(res_res, False),
        "",
        "### Long-term rollouts",
        "",
        _md_long(res_res["trig"], False, RESONANT.long_factor, RESONANT.stability_factor),
        "",
        "## 7. Eigenvalues of the selected models (eigenvalues.png)",
        "",
        _md_table(
            ["model", "spectral radius (constant mode removed)"],
            [[k, _num(v, 5)] for k, v in radii.items()],
        ),
        "",
        "## Where our numbers differ from the paper's, and why",
        "",
        _md_differences(paper_res, enc, paper_data, quick=ctx.grids.quick),
        "",
        "## Files",
        "",
        "- `results.csv`: every row of these tables (columns: "
        + ", ".join(f"`{c}`" for c in CSV_COLUMNS)
        + "); `eval` is the evaluation set (`test`, `long` = 3×, `stability` = 10×, `*_true` = "
        "against the true states of the measured rollouts).",
        "- `results.json`: the same figures machine-readable, with data summaries and timings.",
        "- `sweeps/*.csv`: every distinct basis of every sweep, validation and held-out errors.",
        "- `models/*.npz`: "
        + ", ".join(f"`{Path(v).name}`" for v in ctx.models.values())
        + " (load with `koopman_models.PQEDMD.load`).",
        "- figures: " + ", ".join(f"`{f}`" for f in ctx.figures) + ".",
        "",
        "## Timings [s]",
        "",
        _md_table(["stage", "seconds"], [[k, f"{v:.2f}"] for k, v in ctx.timings.items()]),
    ]
    if ctx.warnings:
        parts += ["", "## Warnings", ""] + [f"- {w}" for w in ctx.warnings]
    return "\n".join(parts) + "\n"


def _print_summary(ctx: Context, paper_res, enc, res_res) -> None:
    def line(label: str, r: dict[str, Any] | None, ev: str = "test") -> str:
        if r is None:
            return f"  {label:<44} –"
        p, q = _pq(r)
        return (
            f"  {label:<44} {r['family']:<11} p={p:<3} q={q:<5} basis {_basis(r):<8} "
            f"ε {_num(r.get(f'{ev}_mean_abs')):>8}  ε_M {_num(r.get(f'{ev}_max_abs')):>8}  "
            f"[{r.get('status')}]"
        )

    e1 = paper_res["edmd"][1]
    print("paper protocol (test ε / ε_M; paper: EDMD 1.31/11.79, p-q 0.62/4.85, trig 0.17/2.47)")
    if not e1.get("error"):
        e1 = {
            **e1,
            "test_mean_abs": e1["test"]["mean_abs"],
            "test_max_abs": e1["test"]["max_abs"],
            "n_observables": e1["n_observables"],
        }
        print(line("EDMD Jacobi(5,3) p=1", e1))
    print(line(f"p-q-EDMD, {HONEST}", paper_res["pq"].honest))
    print(line(f"p-q-EDMD, {PAPER_STYLE}", paper_res["pq"].paper_style))
    print(line(f"trig p-q-EDMD, {HONEST}", paper_res["trig"].honest))
    print(line(f"trig p-q-EDMD, {PAPER_STYLE}", paper_res["trig"].paper_style))
    print(line("trig, 3x long-term (paper 0.75/6.05)", paper_res["trig"].honest, "long"))
    print(line("trig, 10x stability", paper_res["trig"].honest, "stability"))
    print("simulated rig (paper: 0.85/11.79)")
    print(line("trig, vs filtered", enc["sweep"].honest))
    print(line("trig, vs true", enc["sweep"].honest, "test_true"))
    print("resonant protocol")
    print(line(f"p-q-EDMD, {HONEST}", res_res["pq"].honest))
    print(line(f"trig p-q-EDMD, {HONEST}", res_res["trig"].honest))
    print(line("trig, 3x long-term", res_res["trig"].honest, "long"))
    for w in ctx.warnings:
        print(f"warning: {w}")
    t = ctx.timings
    print(f"done in {t.get('total', 0):.1f} s; results in {ctx.out / 'results.md'}")


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
