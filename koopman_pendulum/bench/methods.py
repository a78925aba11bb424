"""The methods of the pykoop benchmark, each fitted on ``train`` and selected on ``validation``.

- **ours**: the default :func:`koopman_models.selection.sweep.sweep` (``trig=[2]``), its own
  selection rule (smallest validation ε among the candidates whose 10× validation rollout stays
  in the box);
- **pykoop**: ``KoopmanPipeline`` with ``AnglePreprocessor(θ)`` and each lifting of
  :mod:`koopman_pendulum.bench.pykoop_pipelines`: ``polynomial`` (monomials of ``[x, u]``,
  order 1-3; its lifted inputs hold ``u ψ(x)`` terms) and ``bilinear`` (split pipeline with
  ``BilinearInputLiftingFn``, order 1-4: the model class of ``inputs="bilinear"``), each with
  ``Edmd(alpha)``, alpha {0, 1e-6, 1e-3}. One fit per configuration, selected separately for
  each lifting and predictor: re-lifted (pykoop's default ``relift_state=True``) and lifted
  (``relift_state=False``), by the smallest validation ε (:data:`PYKOOP_METHODS`);
- **dmd**: linear DMD, ``x⁺ = W [1, x, u]`` by (ridge) least squares, alpha {0, 1e-6, 1e-3}
  selected by validation ε.

Each method also gives its **refit**: the selected configuration fitted again on the training
and validation rollouts together (the validation data then informs the fit, not only the choice;
the test set is still never seen). For ours the refit must pass the sweep's stability rule (its
stress rollouts of the training and validation inputs): the candidates passing the rule are
refitted in the selection's order until one refit passes too (:func:`refit_ours`).

Every predictor maps ``(x0 (n,), u (T, r))`` to ``x̂_0 … x̂_T`` of shape ``(T+1, n)``. pykoop is
imported inside :func:`fit_pykoop` only (an optional dependency).
"""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from koopman_models.data import as_trajectories
from koopman_models.fit.symmetry import check_symmetry, with_mirror_images
from koopman_models.model_factory import make_model
from koopman_models.predict.metrics import trajectory_errors
from koopman_models.selection.candidate import StabilityRule
from koopman_models.selection.sweep import sweep
from koopman_pendulum.bench.pykoop_pipelines import (
    LIFTINGS,
    PIPELINE_ORDERS,
    make_pipeline,
    pipeline_matrix,
)
from koopman_pendulum.bench.subgrids import passing_in_order
from pendulum_env.constants import X

__all__ = [
    "ANGLE_STATES",
    "DMD_ALPHAS",
    "OURS_KEYS",
    "OURS_LINEAR_STATES",
    "PYKOOP_ALPHAS",
    "PYKOOP_METHODS",
    "PYKOOP_ORDERS",
    "REFIT_SUFFIX",
    "REFIT_TRIES",
    "Fitted",
    "dmd_fit",
    "dmd_predictor",
    "fit_dmd",
    "fit_ours",
    "fit_pykoop",
    "ours_model_kw",
    "pykoop_fit",
    "pykoop_method",
    "pykoop_predictor",
    "refit_ours",
    "rollout_errors",
    "selected_fitted",
    "with_mirrors",
]

#: The angle θ (wrapped in every error).
ANGLE_STATES: tuple[int, ...] = (2,)


def with_mirrors(rollouts: Sequence[Any], symmetry: Any) -> list[Any]:
    """``rollouts`` (tuples) followed by their mirror images under ``symmetry`` (θ on the branch
    of the data, as ``PQEDMD(symmetry=)`` makes them); ``rollouts`` alone for ``None``."""
    if symmetry is None:
        return list(rollouts)
    trajs = as_trajectories(list(rollouts))
    g = check_symmetry(symmetry, trajs[0].n_states, trajs[0].n_inputs)
    mirrored = with_mirror_images(trajs, g, ANGLE_STATES)[len(trajs) :]
    return list(rollouts) + [(t.states, t.inputs, t.dt) for t in mirrored]


#: Orders of the polynomial lifting (the cross-validated protocol's pykoop grid).
PYKOOP_ORDERS: tuple[int, ...] = PIPELINE_ORDERS["polynomial"]
PYKOOP_ALPHAS: tuple[float, ...] = (0.0, 1e-6, 1e-3)
DMD_ALPHAS: tuple[float, ...] = (0.0, 1e-6, 1e-3)

#: Name of a method's refit on training + validation: ``<method>_refit``.
REFIT_SUFFIX = "_refit"

Predictor = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Fitted:
    """A selected model: its predictor, configuration, validation ε and fit + selection time [s]."""

    name: str
    predict: Predictor
    config: dict[str, Any]
    val_mean_abs: float
    fit_time: float
    extra: dict[str, Any] = field(default_factory=dict)
    #: CPU seconds of this process (None where the work ran in other processes too).
    cpu_time: float | None = None


def rollout_errors(predict: Predictor, rollouts: Sequence[Any]) -> dict[str, float]:
    """ε and ε_M (all states, all samples, θ wrapped) of open-loop rollouts from each first state.

    A prediction that raises or is non-finite counts as an infinite error.
    """
    xt, xp = [], []
    for s, u, _dt in rollouts:
        try:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pred = np.asarray(predict(s[0], u), dtype=float)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, OverflowError):
            pred = np.full_like(s, np.inf)
        xt.append(s)
        xp.append(pred)
    e = trajectory_errors(np.concatenate(xt), np.concatenate(xp), ANGLE_STATES)
    return {"mean_abs": float(e["mean_abs"]), "max_abs": float(e["max_abs"])}


#: Columns of the sweep's row kept in the benchmark's record of ours.
OURS_KEYS: tuple[str, ...] = (
    "family",
    "p",
    "q",
    "trig_mode",
    "inputs",
    "predictor",
    "relift_margin",
    "alpha",
    "n_final",
    "status",
    "selected_as",
    "spectral_radius",
    "long_max_dev",
)


#: The states of ours that enter the basis only as themselves: the cart's position, which the
#: dynamics do not depend on. On the development seeds 1-3 (paper, resonant, large) it lowered
#: our test ε 1.3-180× in 9 of 9 cells (``docs/benchmarks.md``, "Against pykoop").
OURS_LINEAR_STATES: tuple[int, ...] = (X,)


def ours_model_kw(symmetry: Any = None, overrides: Mapping[str, Any] | None = None) -> dict:
    """The ``model_kw`` of ours: :data:`OURS_LINEAR_STATES` and ``symmetry``, then
    ``overrides`` (a variant's own ``model_kw``); a value None leaves the keyword out."""
    model_kw = {"linear_states": list(OURS_LINEAR_STATES), "symmetry": symmetry}
    model_kw.update(overrides or {})
    return {k: v for k, v in model_kw.items() if v is not None}


def fit_ours(
    train: Sequence[Any],
    validation: Sequence[Any],
    *,
    quick: bool = False,
    n_jobs: int = 2,
    symmetry: Any = None,
    sweep_kw: Mapping[str, Any] | None = None,
) -> tuple[Fitted, Fitted, Any, StabilityRule]:
    """The default sweep (``trig=[2]``, :data:`OURS_LINEAR_STATES`; ``quick``: p 2-3, q 1 only,
    same variants; every model with ``symmetry``; ``sweep_kw``: further arguments of the sweep,
    a variant of ours, its ``model_kw`` over ours), its refit on ``train + validation`` (module
    doc), the :class:`SweepResult` and its stability rule."""
    kw: dict[str, Any] = {"p": [2, 3], "q": [1.0]} if quick else {}
    kw.update(sweep_kw or {})
    kw["model_kw"] = ours_model_kw(symmetry, (sweep_kw or {}).get("model_kw"))
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = sweep(train, validation, trig=[2], n_jobs=n_jobs, progress=False, **kw)
    elapsed = time.perf_counter() - t0
    cpu_time = time.process_time() - c0 if n_jobs == 1 else None  # workers' CPU not counted
    statuses = [r["status"] for r in res.table]
    extra = {
        "n_candidates": len(res.table),
        "n_checked": sum(s in ("ok", "diverged") for s in statuses),
        "warnings": [str(w.message) for w in caught if issubclass(w.category, UserWarning)],
    }
    ours = selected_fitted("ours", res.best_row, res.best, elapsed, extra)
    ours.cpu_time = cpu_time
    rule = StabilityRule.for_sweep(
        res.settings, as_trajectories(train), as_trajectories(validation)
    )
    passing = passing_in_order(res, list(train), rule)
    refitted = refit_ours(ours, res.best, passing, res.configs, train, validation, rule)
    return ours, refitted, res, rule


def selected_fitted(
    name: str, row: Mapping[str, Any], model: Any, elapsed: float, extra: Mapping[str, Any]
) -> Fitted:
    """The :class:`Fitted` record of a sweep's selected ``row`` and its ``model``."""
    return Fitted(
        name=name,
        predict=lambda x0, u: model.predict(x0, u),
        config={k: row.get(k) for k in OURS_KEYS},
        val_mean_abs=float(row["val_mean_abs"]),
        fit_time=elapsed,
        extra=dict(extra),
    )


#: How many candidates (in the selection's order) the refit of ours tries.
REFIT_TRIES = 10


def refit_ours(
    selected: Fitted,
    model: Any,
    passing: Iterable[tuple[Mapping[str, Any], Any]],
    configs: Sequence[Mapping[str, Any]],
    train: Sequence[Any],
    validation: Sequence[Any],
    rule: StabilityRule,
) -> Fitted:
    """The refit of ours on ``train + validation``: the candidates that pass the sweep's rule,
    in the selection's order (``passing``: ``(row, model)``, the selected one first; at most
    :data:`REFIT_TRIES`), each refitted until a refit passes ``rule`` too; if none does, the
    training-only ``model`` stays. Training and validation data only."""
    t0 = time.perf_counter()
    both = as_trajectories(list(train) + list(validation))
    devs = []
    for rank, (row, _) in enumerate(itertools.islice(passing, REFIT_TRIES)):
        refit = make_model(configs[row["id"]]).fit(both)
        verdict = {"val_mean_abs": 0.0, "val_max_abs": 0.0}  # fitted on validation: no score
        rule.judge(refit, verdict)
        devs.append(verdict["long_max_dev"])
        if verdict["stable"]:
            config = {k: row.get(k) for k in OURS_KEYS}
            info = {"refit": "train+validation", "refit_rank": rank, "refit_long_max_dev": devs}
            return Fitted(
                name=selected.name + REFIT_SUFFIX,
                predict=refit.predict,
                config={**config, **info},
                val_mean_abs=float(row["val_mean_abs"]),
                fit_time=selected.fit_time + time.perf_counter() - t0,
            )
    info = {"refit": "train (no refit passed the rule)", "refit_long_max_dev": devs}
    return Fitted(
        name=selected.name + REFIT_SUFFIX,
        predict=lambda x0, u: model.predict(x0, u),
        config={**selected.config, **info},
        val_mean_abs=selected.val_mean_abs,
        fit_time=selected.fit_time + time.perf_counter() - t0,
    )


def pykoop_predictor(kp: Any, relift: bool) -> Predictor:
    def predict(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        # pykoop returns x̂_0 … x̂_{T-1} for T inputs: one padding input gives x̂_T.
        uu = np.vstack([u, u[-1:]])
        return kp.predict_trajectory(x0[None, :], uu, relift_state=relift, episode_feature=False)

    return predict


def pykoop_fit(
    rollouts: Sequence[Any],
    order: int,
    alpha: float,
    symmetry: Any = None,
    lifting: str = "polynomial",
) -> Any:
    """pykoop's ``KoopmanPipeline`` of ``lifting`` (angle preprocessing, then polynomial or
    bilinear lifting, :func:`koopman_pendulum.bench.pykoop_pipelines.make_pipeline`) fitted on
    ``rollouts`` (and their mirror images with ``symmetry``, :func:`with_mirrors`)."""
    rollouts = with_mirrors(rollouts, symmetry)
    kp = make_pipeline(lifting, order, alpha, ANGLE_STATES)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kp.fit(pipeline_matrix(rollouts), n_inputs=rollouts[0][1].shape[1], episode_feature=True)
    return kp


def pykoop_method(lifting: str, relift: bool) -> str:
    """Name of a pykoop method: ``pykoop_relifted`` / ``pykoop_lifted`` (polynomial lifting),
    ``pykoop_bilinear_relifted`` / ``pykoop_bilinear_lifted``."""
    prefix = "pykoop_" if lifting == "polynomial" else f"pykoop_{lifting}_"
    return prefix + ("relifted" if relift else "lifted")


#: Every pykoop method of a case (each lifting × predictor).
PYKOOP_METHODS: tuple[str, ...] = tuple(
    pykoop_method(lifting, relift) for lifting in LIFTINGS for relift in (True, False)
)


def _pykoop_candidates(
    train: Sequence[Any],
    lifting: str,
    orders: Sequence[int],
    alphas: Sequence[float],
    symmetry: Any,
) -> tuple[list[tuple[dict[str, Any], Any]], float, float]:
    """Every (order, α) pipeline of ``lifting`` fitted on ``train``: (candidates, wall, CPU
    seconds)."""
    wall, cpu = time.perf_counter(), time.process_time()
    cands: list[tuple[dict[str, Any], Any]] = []
    for order in orders:
        for alpha in alphas:
            kp = pykoop_fit(train, order, alpha, symmetry, lifting)
            cfg = {
                "lifting": lifting,
                "order": int(order),
                "alpha": float(alpha),
                "n_lifted_states": int(kp.n_states_out_),
                "n_lifted_inputs": int(kp.n_inputs_out_),
            }
            cands.append((cfg, kp))
    return cands, time.perf_counter() - wall, time.process_time() - cpu


def fit_pykoop(
    train: Sequence[Any],
    validation: Sequence[Any],
    *,
    orders: Mapping[str, Sequence[int]] | None = None,
    alphas: Sequence[float] = PYKOOP_ALPHAS,
    symmetry: Any = None,
) -> dict[str, Fitted]:
    """pykoop's best per lifting and predictor (:data:`PYKOOP_METHODS`), each selected by its
    validation ε, and their refits on ``train + validation`` (``"<name>_refit"``); every fit on
    the mirrored data too with ``symmetry``. ``orders``: per lifting (default
    :data:`~koopman_pendulum.bench.pykoop_pipelines.PIPELINE_ORDERS`).

    ``fit_time`` / ``cpu_time`` of each [s]: all fits of its lifting plus that predictor's
    validation rollouts (plus the refit).
    """
    orders = PIPELINE_ORDERS if orders is None else orders
    out: dict[str, Fitted] = {}
    for lifting in LIFTINGS:
        cands, fit_wall, fit_cpu = _pykoop_candidates(
            train, lifting, orders[lifting], alphas, symmetry
        )
        for relift in (True, False):
            name = pykoop_method(lifting, relift)
            wall, cpu = time.perf_counter(), time.process_time()
            best: tuple[float, dict[str, Any], Any] | None = None
            for cfg, kp in cands:
                v = rollout_errors(pykoop_predictor(kp, relift), validation)["mean_abs"]
                if best is None or v < best[0]:  # first in grid order on ties; inf never wins
                    best = (v, cfg, kp)
            assert best is not None
            v, cfg, kp = best
            elapsed = fit_wall + time.perf_counter() - wall
            cpu_time = fit_cpu + time.process_time() - cpu
            config = {**cfg, "relift_state": relift}
            out[name] = Fitted(
                name, pykoop_predictor(kp, relift), config, v, elapsed,
                extra={"grid_fit_cpu": fit_cpu}, cpu_time=cpu_time,
            )  # fmt: skip
            wall, cpu = time.perf_counter(), time.process_time()
            both = list(train) + list(validation)
            kp_all = pykoop_fit(both, cfg["order"], cfg["alpha"], symmetry, lifting)
            out[name + REFIT_SUFFIX] = Fitted(
                name + REFIT_SUFFIX,
                pykoop_predictor(kp_all, relift),
                {**config, "refit": "train+validation"},
                v,
                elapsed + time.perf_counter() - wall,
                cpu_time=cpu_time + time.process_time() - cpu,
            )
    return out


def dmd_predictor(W: np.ndarray) -> Predictor:
    A, B, c = W[:, 1 : 1 + W.shape[0]], W[:, 1 + W.shape[0] :], W[:, 0]

    def predict(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = np.empty((len(u) + 1, x0.size))
        x[0] = x0
        for k in range(len(u)):  # the recursion is sequential in time
            x[k + 1] = A @ x[k] + B @ u[k] + c
        return x

    return predict


def dmd_fit(rollouts: Sequence[Any], alpha: float, symmetry: Any = None) -> np.ndarray:
    """``W`` of ``min ‖Y - W Φ‖² / N + alpha ‖W‖²`` with ``Φ = [1; x; u]``: least squares on
    the ridge-augmented rows ``[Φ; √(N alpha) I]`` (no normal equations); on the mirrored data
    too with ``symmetry``."""
    rollouts = with_mirrors(rollouts, symmetry)
    phi = np.vstack([np.column_stack([np.ones(len(u)), s[:-1], u]) for s, u, _ in rollouts])
    y = np.vstack([s[1:] for s, _, _ in rollouts])
    if alpha > 0:
        d = phi.shape[1]
        phi = np.vstack([phi, np.sqrt(len(y) * alpha) * np.eye(d)])
        y = np.vstack([y, np.zeros((d, y.shape[1]))])
    return np.linalg.lstsq(phi, y, rcond=None)[0].T


def fit_dmd(
    train: Sequence[Any],
    validation: Sequence[Any],
    *,
    alphas: Sequence[float] = DMD_ALPHAS,
    symmetry: Any = None,
) -> tuple[Fitted, Fitted]:
    """Linear DMD with a constant: ``x⁺ = A x + B u + c``, ridge ``alpha`` selected on validation
    (the least-squares problem of :func:`dmd_fit`), and its refit on ``train + validation``."""
    t0, c0 = time.perf_counter(), time.process_time()
    best: tuple[float, float, np.ndarray] | None = None
    for alpha in alphas:
        W = dmd_fit(train, alpha, symmetry)
        v = rollout_errors(dmd_predictor(W), validation)["mean_abs"]
        if best is None or v < best[0]:
            best = (v, float(alpha), W)
    assert best is not None
    v, alpha, W = best
    dmd = Fitted(
        "dmd", dmd_predictor(W), {"alpha": alpha}, v, time.perf_counter() - t0,
        cpu_time=time.process_time() - c0,
    )  # fmt: skip
    W_all = dmd_fit(list(train) + list(validation), alpha, symmetry)
    refit = Fitted(
        "dmd" + REFIT_SUFFIX,
        dmd_predictor(W_all),
        {"alpha": alpha, "refit": "train+validation"},
        v,
        time.perf_counter() - t0,
        cpu_time=time.process_time() - c0,
    )
    return dmd, refit
