r"""Evaluation of sweep candidates: fit, validation score, the stability rule, extra scores.

Instability criterion (applied to every candidate that can be selected)
-----------------------------------------------------------------------
A fitted model is *unstable* and can never be selected when either

1. its spectral radius without the constant mode exceeds ``1 + radius_tol``
   (:func:`koopman_models.fit.stability.spectral_radius`; default ``radius_tol = 1e-3``, i.e. a
   mode may grow by at most ``e^{10^{-3} T}``, ×11 over a 2450-step horizon), or
2. one of its *stress rollouts* becomes non-finite or leaves the box
   ``|x̂_j - c_j| ≤ divergence_factor · w_j`` (``c_j``, ``w_j``: centre and width of state ``j``
   over the training and validation states; default ``divergence_factor = 10``). For an
   angle state (``angles``; the sweep passes its ``trig`` states) the distance is taken on the
   circle, ``|wrap(x̂_j - c_j)|``: a rollout that goes over the top keeps turning, which is
   what the plant does too. Measured (``scripts/bench_vs_pykoop.py`` large-swing protocol,
   the plant itself under the stress inputs): its unwrapped θ reaches 1.9-6.9 widths of the
   data range (seeds 7-11), so a faithful model that turns once more than the plant left the
   box; seed 9's bilinear Legendre p = 3, q = 1.1 replace-mode model (validation ε 0.057, half
   the selected one's) was rejected at 104 widths of θ while x, v, ω stayed within 0.8.

The stress rollouts (:class:`StressRollouts`) are open-loop rollouts from the first state of a
recorded trajectory, *extended* to ``long_horizon`` × its own length by repeating its input
sequence (``numpy.tile``; for a sinusoidal excitation a persistent excitation of the same
amplitude). Their sources (:data:`STRESS_SOURCES`) are the validation trajectories, the
training trajectories, and both with the sign of the inputs flipped (``"mirrored"``: the same
input range and spectrum, the other phase). Only training and validation data enter: a model
that is bounded on the validation inputs alone may still leave the box on other inputs of the
same kind (measured, ``scripts/bench_vs_pykoop.py`` resonant seed 9: the validation-selected
model stays within 0.74 state widths on the validation inputs but reaches 7 × 10³ on the
training inputs, and on the test inputs).

The rollout test is skipped (``long_max_dev`` NaN) for models already unstable by 1.

A model with ``predictor="relifted"`` is judged by rule 2 only: re-lifting retracts to the state
every step, so :math:`\rho(A)` does not bound its rollouts (it is still reported); with
clipping (``relift_margin`` not None) they are bounded by construction, but the bound may lie
far outside the box (the output is an affine map of a bounded Ψ with large coefficients).

Two steps
---------
:func:`evaluate_group` fits one model for a group of candidates that differ only in
``relift_margin`` (the margin acts in the re-lifted prediction, not in the fit) and scores each
margin on the validation rollouts; with ``judge=True`` it applies rule 2 at once, otherwise a
candidate not already unstable by rule 1 gets the status ``"unchecked"``.
:func:`check_group` applies rule 2 later (refitting the model when it was not kept): the
sweep checks candidates in the order of their validation error until one passes.
"""

from __future__ import annotations

import copy
import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from koopman_models.blas_threads import single_blas_thread
from koopman_models.data import Trajectory
from koopman_models.io.store import states_range
from koopman_models.model_factory import make_model
from koopman_models.predict.metrics import ErrorTotals
from koopman_models.predict.rollout import prediction_batches

__all__ = [
    "DEFAULT_STRESS",
    "STRESS_SOURCES",
    "Candidate",
    "ExtraScores",
    "StabilityRule",
    "StressRollouts",
    "check_group",
    "evaluate_candidate",
    "evaluate_group",
    "state_deviations",
]


@dataclass
class Candidate:
    """One distinct basis: its model configuration, size and the grid points that give it."""

    config: dict[str, Any]
    n_initial: int
    pq: list[tuple[Any, Any]] = field(default_factory=list)


#: ``extra_scores(model, row) -> Mapping[str, Any]``: further columns of a candidate's row.
ExtraScores = Callable[[Any, Mapping[str, Any]], Mapping[str, Any]]

#: Sources of the stress rollouts: ``"validation"``, ``"train"`` (each trajectory's first state and
#: its inputs repeated), ``"mirrored"`` (the same for both sets, inputs with the sign flipped).
STRESS_SOURCES: tuple[str, ...] = ("validation", "train", "mirrored")
#: The sweep's default: all of them.
DEFAULT_STRESS: tuple[str, ...] = STRESS_SOURCES
#: Lifted values of one batch of stress rollouts (8 MiB floats = 64 MiB): long logs give
#: thousands of validation windows, whose lifted rollouts at once took 2 GB at 1 M rows.
STRESS_BATCH_FLOATS: int = 8 * 2**20


def state_deviations(
    x: np.ndarray, center: np.ndarray, width: np.ndarray, angles: Sequence[int] = ()
) -> np.ndarray:
    """``|x - center| / width`` per state (any leading shape), the ``angles`` columns
    wrapped to ``[-π, π)`` first (a distance on the circle); non-finite stays non-finite."""
    diff = np.asarray(x, dtype=float) - center
    if len(angles):
        idx = list(angles)
        diff[..., idx] = (diff[..., idx] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(diff) / width


@dataclass(frozen=True)
class StressRollouts:
    """The extended rollouts of rule 2: their first states and lengths, and the source
    trajectories whose inputs they repeat (tiled a batch at a time, :meth:`batch_inputs`).

    Attributes
    ----------
    x0 : ndarray, shape (B, n)
        First states.
    n_steps : ndarray of int, shape (B,)
        Length of each rollout [steps]: ``long_horizon`` × its trajectory's length.
    labels : tuple of str
        ``"<source> <index>"`` of every rollout.
    sources : tuple
        ``(trajectories, index, sign)`` of every rollout: its inputs are ``sign`` × those of
        ``trajectories[index]``, repeated ``long_horizon`` times.
    long_horizon : int
        The repetitions.
    """

    x0: np.ndarray
    n_steps: np.ndarray
    labels: tuple[str, ...]
    sources: tuple[tuple[Any, int, float], ...]
    long_horizon: int

    @classmethod
    def build(
        cls,
        train: Sequence[Trajectory],
        validation: Sequence[Trajectory],
        sources: Sequence[str] = DEFAULT_STRESS,
        long_horizon: int = 10,
    ) -> StressRollouts:
        """The stress rollouts of ``sources`` (:data:`STRESS_SOURCES`); holds the first states
        and references to the trajectories, not their inputs tiled (a stored trajectory is
        read when its batch runs).

        Raises
        ------
        ValueError
            For an unknown or repeated source, or no source at all.
        """
        src = tuple(sources)
        bad = [s for s in src if s not in STRESS_SOURCES]
        if bad or not src or len(set(src)) != len(src):
            raise ValueError(
                f"stress must be a non-empty selection of {STRESS_SOURCES} without repeats, "
                f"got {src!r}"
            )
        sets = [("validation", validation)]
        if "train" in src or "mirrored" in src:
            sets.append(("train", train))
        labels, refs, x0, n_steps = [], [], [], []
        for sign, prefix in ((1.0, ""), (-1.0, "mirrored ")):
            for name, trajs in sets:
                wanted = "mirrored" if sign < 0 else name
                if wanted not in src:
                    continue
                for i, t in enumerate(trajs):
                    labels.append(f"{prefix}{name} {i}")
                    refs.append((trajs, i, sign))
                    x0.append(np.asarray(t.states[0], dtype=float))
                    n_steps.append(long_horizon * t.n_steps)
        return cls(
            x0=np.stack(x0),
            n_steps=np.array(n_steps, dtype=np.int64),
            labels=tuple(labels),
            sources=tuple(refs),
            long_horizon=int(long_horizon),
        )

    def batch_inputs(self, batch: slice) -> np.ndarray:
        """The inputs of the rollouts ``batch``, (b, T, r): each source trajectory's inputs
        repeated ``long_horizon`` times, zero-padded to the longest rollout of all (the
        padding is never judged)."""
        rows = range(*batch.indices(len(self.sources)))
        first = self.sources[0]
        r = int(first[0][first[1]].n_inputs)
        out = np.zeros((len(rows), int(self.n_steps.max()), r))
        for b, k in enumerate(rows):
            trajs, i, sign = self.sources[k]
            u = np.asarray(trajs[i].inputs, dtype=float)
            out[b, : self.n_steps[k]] = sign * np.tile(u, (self.long_horizon, 1))
        return out

    @property
    def inputs(self) -> np.ndarray:
        """The inputs of every rollout at once, (B, T, r) (:meth:`batch_inputs` of all: for
        small sets; the rule itself reads batches)."""
        return self.batch_inputs(slice(None))

    def deviations(
        self, model: Any, center: np.ndarray, width: np.ndarray, angles: Sequence[int] = ()
    ) -> np.ndarray:
        """Largest ``|x̂_j - c_j| / w_j`` of every rollout over its own length, shape (B,);
        inf where a rollout is non-finite; for the states ``angles`` the difference is wrapped
        to ``[-π, π)``. The rollouts run in batches of at most :data:`STRESS_BATCH_FLOATS`
        lifted values (a lifted rollout holds ``(B, T+1, d)``)."""
        out = np.empty(self.x0.shape[0])
        for sl in self._batches(model, 1):
            inputs = self.batch_inputs(sl)
            with np.errstate(all="ignore"):
                x_hat = np.asarray(model.predict(self.x0[sl], inputs), dtype=float)
            out[sl] = self._largest(x_hat, self.n_steps[sl], center, width, angles)
        return out

    def deviations_by_margin(
        self,
        model: Any,
        margins: Sequence[float],
        center: np.ndarray,
        width: np.ndarray,
        angles: Sequence[int] = (),
    ) -> list[np.ndarray]:
        """:meth:`deviations` of a re-lifted ``model`` with each clipping margin of ``margins``
        (none None), from one rollout of the batch repeated per margin with a box per rollout.

        The same numbers as one :meth:`deviations` per margin (a column's arithmetic in the
        batched rollout does not depend on the other columns), for one loop over the time steps
        instead of one per margin: the loop's cost is per step, hardly per rollout.
        """
        from koopman_models.predict.relift import StepLifter, relifted_rollout

        k = len(margins)
        out = [np.empty(self.x0.shape[0]) for _ in margins]
        for sl in self._batches(model, k):
            x0, inputs, n_steps = self.x0[sl], self.batch_inputs(sl), self.n_steps[sl]
            nb = len(x0)
            boxes = [np.repeat(model.relift_box(mu)[:, :, None], nb, axis=2) for mu in margins]
            lifter = StepLifter(
                model.embedding_, model.scaling_, model.basis_, np.concatenate(boxes, axis=2)
            )
            x0_all, u_all = np.tile(x0, (k, 1)), np.tile(inputs, (k, 1, 1))
            with np.errstate(all="ignore"):
                x_hat = relifted_rollout(
                    lifter, x0_all, u_all, model.A_, model.B_, model.N_, model.C_
                )
            for i in range(k):
                part = x_hat[i * nb : (i + 1) * nb]
                out[i][sl] = self._largest(part, n_steps, center, width, angles)
        return out

    def _batches(self, model: Any, copies: int) -> list[slice]:
        """Slices of the rollouts so that ``copies`` lifted copies of a batch hold at most
        :data:`STRESS_BATCH_FLOATS` values."""
        n_steps = int(self.n_steps.max())
        d = int(np.asarray(getattr(model, "A_", np.zeros((1, 1)))).shape[0])
        per = (n_steps + 1) * max(d, self.x0.shape[1]) * copies
        batch = max(1, STRESS_BATCH_FLOATS // per)
        return [slice(a, a + batch) for a in range(0, self.x0.shape[0], batch)]

    @staticmethod
    def _largest(
        x_hat: np.ndarray,
        n_steps: np.ndarray,
        center: np.ndarray,
        width: np.ndarray,
        angles: Sequence[int],
    ) -> np.ndarray:
        """Largest deviation of every rollout of ``x_hat`` (B, T+1, n) over its own length."""
        with np.errstate(all="ignore"):
            dev = state_deviations(x_hat, center, width, angles)  # (B, T+1, n)
        valid = np.arange(x_hat.shape[1])[None, :] <= n_steps[:, None]  # (B, T+1)
        dev = np.where(valid[:, :, None], dev, 0.0)
        dev = np.where(np.isfinite(dev), dev, np.inf)
        return dev.max(axis=(1, 2))


@dataclass(frozen=True)
class StabilityRule:
    """The sweep's instability criterion (module docstring), with the data's box.

    Attributes
    ----------
    center, width : ndarray, shape (n,)
        Centre and width of every state over the training and validation states.
    stress : StressRollouts
        The extended rollouts of rule 2.
    divergence_factor : float
        Largest deviation of a stress rollout from ``center``, in units of ``width``.
    radius_tol : float
        Spectral radii up to ``1 + radius_tol`` count as stable.
    angles : tuple of int
        Angle states [rad], whose deviation is measured on the circle (module docstring).
    """

    center: np.ndarray
    width: np.ndarray
    stress: StressRollouts
    divergence_factor: float = 10.0
    radius_tol: float = 1e-3
    angles: tuple[int, ...] = ()

    @classmethod
    def for_data(
        cls,
        train: Sequence[Trajectory],
        validation: Sequence[Trajectory],
        *,
        stress: Sequence[str] = DEFAULT_STRESS,
        long_horizon: int = 10,
        angles: Sequence[int] = (),
        **kw: Any,
    ) -> StabilityRule:
        """The rule with the box of the training and validation states, and the stress
        rollouts of ``stress`` repeated ``long_horizon`` times; ``angles``: the angle states.

        Raises
        ------
        ValueError
            For an angle index that is not a state.
        """
        n = train[0].n_states
        ang = tuple(sorted({int(i) for i in angles}))
        if any(not 0 <= i < n for i in ang):
            raise ValueError(f"angles must be state indices in [0, {n}), got {list(angles)}")
        lo, hi = states_range(itertools.chain(train, validation))  # a rollout at a time
        center = 0.5 * (lo + hi)
        width = np.maximum(hi - lo, 1e-12 * np.maximum(1.0, np.abs(center)))
        rollouts = StressRollouts.build(train, validation, stress, long_horizon)
        return cls(center=center, width=width, stress=rollouts, angles=ang, **kw)

    @classmethod
    def for_sweep(
        cls,
        settings: Mapping[str, Any],
        train: Sequence[Trajectory],
        validation: Sequence[Trajectory],
        *,
        stress: Sequence[str] | None = None,
    ) -> StabilityRule:
        """The rule of a sweep whose ``settings`` (``SweepResult.settings``) these are, on
        ``train`` and ``validation`` (``stress``: other stress sources than the sweep's)."""
        return cls.for_data(
            train,
            validation,
            stress=settings["stress"] if stress is None else stress,
            long_horizon=settings["long_horizon"],
            divergence_factor=settings["divergence_factor"],
            radius_tol=settings["radius_tol"],
            angles=settings.get("angles", ()),
        )

    def unstable_by_spectrum(
        self, model: Any, out: dict[str, Any], radius: float | None = None
    ) -> bool:
        """Set ``spectral_radius`` in ``out`` (``radius`` when given, else computed); True (and
        the status ``"unstable"``) when rule 1 rejects the model (never for a re-lifted one)."""
        radius = float(model.spectral_radius()) if radius is None else float(radius)
        out["spectral_radius"] = radius
        relifted = getattr(model, "predictor", "lifted") == "relifted"
        if radius > 1.0 + self.radius_tol and not relifted:
            out["long_max_dev"] = math.nan  # the stress rollouts are not needed (NaN = not run)
            out["status"] = "unstable"
            out["stable"] = False
            return True
        return False

    def judge(
        self,
        model: Any,
        out: dict[str, Any],
        radius: float | None = None,
        deviations: np.ndarray | None = None,
    ) -> None:
        """Set ``spectral_radius``, ``long_max_dev``, ``status`` and ``stable`` in ``out``.

        ``out`` holds the validation errors ``val_mean_abs`` / ``val_max_abs`` already;
        ``radius``: the model's spectral radius when known; ``deviations``: the model's
        :meth:`StressRollouts.deviations` when known.
        """
        if self.unstable_by_spectrum(model, out, radius):
            return
        if deviations is None:
            deviations = self.stress.deviations(model, self.center, self.width, self.angles)
        dev = float(deviations.max())
        out["long_max_dev"] = dev
        finite = bool(np.isfinite(out["val_mean_abs"]) and np.isfinite(out["val_max_abs"]))
        out["status"] = "ok" if finite and dev <= self.divergence_factor else "diverged"
        out["stable"] = out["status"] == "ok"


def _empty_result(n_initial: int) -> dict[str, Any]:
    return {
        "n_initial": n_initial,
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


def _with_margin(model: Any, margin: Any) -> Any:
    """The fitted ``model`` predicting with ``relift_margin=margin`` (a shallow copy: the fitted
    arrays are shared, the margin only acts in :meth:`predict`)."""
    if getattr(model, "relift_margin", margin) == margin:
        return model
    other = copy.copy(model)
    other.relift_margin = margin
    return other


@single_blas_thread
def evaluate_group(
    configs: Sequence[Mapping[str, Any]],
    n_initials: Sequence[int],
    train: list[Trajectory],
    validation: list[Trajectory],
    rule: StabilityRule,
    keep_models: bool = False,
    extra_scores: ExtraScores | None = None,
    reserved: Sequence[str] = (),
    judge: bool = True,
    fit_kw: Mapping[str, Any] | None = None,
) -> list[tuple[dict[str, Any], dict[str, Any], Any]]:
    """Fit the model of ``configs[0]`` once and evaluate it with every config's
    ``relift_margin`` (the configs must differ in nothing else; one BLAS thread).

    Returns, per config, ``(result, extra, model)`` as :func:`evaluate_candidate`; the fit time
    (of the one shared fit) is on every result. ``judge=False``: rule 1 only (module doc).
    ``fit_kw``: keywords of ``fit`` (e.g. ``block_rows``).
    """
    t0 = time.perf_counter()
    try:
        fitted = make_model(configs[0]).fit(train, **dict(fit_kw or {}))
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        results = []
        for size in n_initials:
            out = _empty_result(size)
            out["fit_time"] = time.perf_counter() - t0
            out["error"] = f"{type(exc).__name__}: {exc}"
            results.append((out, {}, None))
        return results
    fit_time = time.perf_counter() - t0
    radius = float(fitted.spectral_radius())  # one per fit: the margin does not change A
    devs = _stress_by_margin(rule, fitted, configs) if judge else None
    results = []
    unclipped: dict[str, float] | None = None  # the scores of a smaller margin that never clipped
    for idx, (config, size) in enumerate(zip(configs, n_initials, strict=True)):
        model = _with_margin(fitted, config.get("relift_margin", fitted.relift_margin))
        out = _empty_result(size)
        out["fit_time"] = fit_time
        _sizes(model, out)
        if unclipped is not None and _contains(model.relift_margin, unclipped["margin"]):
            out["val_mean_abs"], out["val_max_abs"] = unclipped["mean"], unclipped["max"]
        else:
            clipped = _score(model, validation, out)
            if not clipped:
                m = model.relift_margin
                unclipped = {"margin": m, "mean": out["val_mean_abs"], "max": out["val_max_abs"]}
        if judge:
            rule.judge(model, out, radius, None if devs is None else devs[idx])
        elif not rule.unstable_by_spectrum(model, out, radius):
            out["long_max_dev"] = math.nan
            out["status"] = "unchecked"
        extra = _extra(extra_scores, model, config, out, reserved)
        results.append((out, extra, model if keep_models else None))
    return results


def _stress_by_margin(
    rule: StabilityRule, fitted: Any, configs: Sequence[Mapping[str, Any]]
) -> list[np.ndarray] | None:
    """The stress deviations of every config's margin of one re-lifted fit, from one batched
    rollout (:meth:`StressRollouts.deviations_by_margin`); None for a single config, a lifted
    fit, a margin without a clipping box or a single stress rollout (then judged one by one:
    one rollout alone takes a matrix-vector product, rounded otherwise than a batch)."""
    if len(configs) < 2 or fitted.predictor != "relifted" or len(rule.stress.x0) < 2:
        return None
    margins = [c.get("relift_margin", fitted.relift_margin) for c in configs]
    if any(mu is None or fitted.relift_box(mu) is None for mu in margins):
        return None
    return rule.stress.deviations_by_margin(fitted, margins, rule.center, rule.width, rule.angles)


def evaluate_candidate(
    config: Mapping[str, Any],
    n_initial: int,
    train: list[Trajectory],
    validation: list[Trajectory],
    rule: StabilityRule,
    keep_model: bool = False,
    extra_scores: ExtraScores | None = None,
    reserved: Sequence[str] = (),
    judge: bool = True,
) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """Fit ``make_model(config)`` on ``train`` and judge it on ``validation`` (one BLAS thread).

    Returns
    -------
    result : dict
        The evaluation columns of the table row (``n_initial`` … ``error``).
    extra : dict
        ``extra_scores(model, row)`` for a fitted model (also an unstable one), with ``row``
        the configuration and ``result``; empty when the fit failed or without ``extra_scores``.
    model : PQEDMD or None
        The fitted model when ``keep_model`` (else None).

    Raises
    ------
    ValueError
        When ``extra_scores`` returns no mapping or a key of ``reserved`` (the table's columns).
    """
    return evaluate_group(
        [config], [n_initial], train, validation, rule, keep_model, extra_scores, reserved, judge
    )[0]


@single_blas_thread
def check_group(
    configs: Sequence[Mapping[str, Any]],
    results: Sequence[Mapping[str, Any]],
    train: list[Trajectory],
    rule: StabilityRule,
    model: Any = None,
    fit_kw: Mapping[str, Any] | None = None,
) -> list[tuple[dict[str, Any], Any]]:
    """Rule 2 for ``"unchecked"`` candidates that share one fit (as in :func:`evaluate_group`):
    per config, ``(columns to update, fitted model with that config's margin)``. The model is
    refitted from ``configs[0]`` when not given (the fit is deterministic)."""
    if model is None:
        model = make_model(configs[0]).fit(train, **dict(fit_kw or {}))
    radius = float(model.spectral_radius())
    checked = []
    for config, result in zip(configs, results, strict=True):
        m = _with_margin(model, config.get("relift_margin", model.relift_margin))
        out = dict(result)
        rule.judge(m, out, radius)
        keys = ("spectral_radius", "long_max_dev", "status", "stable")
        checked.append(({k: out[k] for k in keys}, m))
    return checked


def _sizes(model: Any, out: dict[str, Any]) -> None:
    sizes = model.basis_size_
    out["n_independent"] = int(sizes["independent"])
    out["n_final"] = int(sizes["final"])
    out["n_dependent"] = len(model.dropped_["dependent"])
    out["n_pruned"] = len(model.dropped_["pruned"])


def _contains(margin: float | None, smaller: float | None) -> bool:
    """Whether the clipping box of ``margin`` contains that of ``smaller`` (None: no box)."""
    return margin is None or (smaller is not None and margin >= smaller)


def _score(model: Any, validation: list[Trajectory], out: dict[str, Any]) -> bool:
    """Set the validation ε / ε_M (``model.score``'s numbers) in ``out``; returns whether the
    prediction could depend on the clipping margin.

    The windows are predicted in the batches of
    :func:`koopman_models.predict.rollout.prediction_batches` (as ``score`` does; one batch
    for data of up to 64 MiB of values). For a re-lifted model with a clipping box
    each batch's rollout is checked against the box: when no lifted state ``t = S(E(x̂_k))``
    touches the box, clipping never acted and any larger margin gives the same rollout (a
    tolerance of 1e-9 relative counts touching as clipped).
    """
    box = model.relift_box() if model.predictor == "relifted" else None
    angles = list(model.embedding_.angle_indices) if model.replaces_angles_ else []
    totals = ErrorTotals(angles)
    clipped = False
    for states, preds in prediction_batches(model, validation):
        totals.add(np.concatenate(states, axis=0), np.concatenate(preds, axis=0))
        if box is not None and not clipped:
            clipped = _touches_box(model, preds, box)
    err = totals.result()
    out["val_mean_abs"], out["val_max_abs"] = float(err["mean_abs"]), float(err["max_abs"])
    if box is None:
        return model.predictor == "relifted" and model.relift_margin is not None
    return clipped


def _touches_box(model: Any, preds: Sequence[np.ndarray], box: np.ndarray) -> bool:
    """Whether a lifted state of the predictions ``preds`` touches the clipping ``box``."""
    # The states that were lifted: x̂_0 … x̂_{T-1} of every rollout (x̂_T never is).
    lifted = np.concatenate([p[:-1] for p in preds], axis=0)
    with np.errstate(all="ignore"):
        t_all = model.scaling_.transform(model.embedding_.transform(lifted))
    lo, hi = box
    tol = 1e-9 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    inside = (t_all > lo + tol) & (t_all < hi - tol)
    return not bool(np.all(inside))


def _extra(
    extra_scores: ExtraScores | None,
    model: Any,
    config: Mapping[str, Any],
    out: Mapping[str, Any],
    reserved: Sequence[str],
) -> dict[str, Any]:
    if extra_scores is None:
        return {}
    items = extra_scores(model, {**config, **out})
    if not isinstance(items, Mapping):
        raise ValueError(f"extra_scores must return a mapping, got {type(items).__name__}")
    clash = sorted(set(items) & set(reserved))
    if clash:
        raise ValueError(f"extra_scores must not return the table's own columns {clash}")
    return dict(items)
