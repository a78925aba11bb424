"""Checks of the :class:`~koopman_models.pq_edmd.PQEDMD` constructor parameters.

The estimator keeps its parameters as given (sklearn style); :func:`check_params` validates them
against the state dimension at fit time and returns the converted values the fit uses.
"""

from __future__ import annotations

import inspect
import math
import numbers
import warnings
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np

from koopman_models.bases.polynomials import get_family
from koopman_models.checks import is_integer
from koopman_models.fit.symmetry import check_symmetry

__all__ = [
    "INPUT_MODELS",
    "MULTISTEP_OPTIONS",
    "PREDICTORS",
    "PRUNE_VARIANTS",
    "SCALING_MODES",
    "STABILIZE_METHODS",
    "STABLE_FIT_METHODS",
    "TRIG_MODES",
    "ParamsMixin",
    "check_multistep",
    "check_params",
    "check_predictor",
    "check_relift_margin",
]

PRUNE_VARIANTS: tuple[str, ...] = ("paper", "robust")
#: ``stabilize=`` values that replace the final least squares by a data-aware stable fit:
#: :func:`koopman_models.fit.stability.stable_fit` (``"clip"``, ``"norm"``, ``"whiten"``) or
#: :func:`koopman_models.fit.stability.stable_fit_soc` (``"soc"``).
STABLE_FIT_METHODS: tuple[str, ...] = ("clip", "norm", "whiten", "soc")
#: Old ``stabilize=`` names, accepted for one release with a DeprecationWarning ("none" read as
#: "no stabilisation" but meant the whitened least squares).
RENAMED_STABILIZE: dict[str, str] = {"none": "whiten"}
#: ``stabilize=`` values routed to :func:`koopman_models.fit.stability.stabilize` (data-free, on A).
STABILIZE_METHODS: tuple[str, ...] = ("schur_clip", "reflect")
SCALING_MODES: tuple[str, ...] = ("domain", "standard", "none")
TRIG_MODES: tuple[str, ...] = ("append", "replace")
#: ``inputs=``: ``z+ = A z + B u`` or ``z+ = A z + B u + Σ_i u_i N_i z``.
INPUT_MODELS: tuple[str, ...] = ("linear", "bilinear")
#: ``predictor=``: rollouts in the lifted space, or retracted and re-lifted every step.
PREDICTORS: tuple[str, ...] = ("lifted", "relifted")
#: Keys ``multistep_kw`` may hold: keyword arguments of
#: :func:`koopman_models.fit.multistep.refine_multistep` that the fit does not set itself.
MULTISTEP_OPTIONS: tuple[str, ...] = ("stride", "scales", "reg", "max_iter", "gtol", "min_gain")


def check_multistep(horizon: Any, options: Any) -> tuple[int | None, dict[str, Any]]:
    """``(H, kw)`` of ``multistep`` (None or an integer >= 1) and ``multistep_kw`` (None or a dict
    with keys in :data:`MULTISTEP_OPTIONS`); ValueError otherwise."""
    if horizon is not None and not (is_integer(horizon, strict=True) and int(horizon) >= 1):
        raise ValueError(
            f"multistep must be None or an integer horizon H >= 1 [steps], got {horizon!r}"
        )
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"multistep_kw must be None or a dict, got {options!r}")
    kw = dict(options or {})
    unknown = sorted(set(kw) - set(MULTISTEP_OPTIONS))
    if unknown:
        raise ValueError(f"multistep_kw has unknown keys {unknown}; valid: {MULTISTEP_OPTIONS}")
    return (None if horizon is None else int(horizon)), kw


def check_relift_margin(value: Any, name: str = "relift_margin") -> float | None:
    """A margin of the scaled variables' box (``relift_margin``, or ``name``, e.g. the
    surrogate's ``data_margin``): None (no box) or a finite number >= 0; ValueError otherwise."""
    if value is None:
        return None
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (ok and math.isfinite(float(value)) and value >= 0):
        raise ValueError(
            f"{name} must be None or a finite number >= 0 (a fraction of the scaled "
            f"variables' interval width), got {value!r}"
        )
    return float(value)


def check_predictor(value: Any) -> str:
    """``predictor`` must be one of :data:`PREDICTORS`."""
    if not isinstance(value, str) or value not in PREDICTORS:
        raise ValueError(f"predictor must be one of {PREDICTORS}, got {value!r}")
    return value


def check_stabilize(value: Any) -> str | None:
    """A ``stabilize=`` value, its old name mapped to the new one (with a DeprecationWarning)."""
    if isinstance(value, str) and value in RENAMED_STABILIZE:
        new = RENAMED_STABILIZE[value]
        warnings.warn(
            f"stabilize={value!r} is renamed {new!r} (the whitened least squares); the old name "
            "is removed in the next release",
            DeprecationWarning,
            stacklevel=4,
        )
        value = new
    methods = STABLE_FIT_METHODS + STABILIZE_METHODS
    if value is not None and value not in methods:
        raise ValueError(f"stabilize must be None or one of {methods}, got {value!r}")
    return value


def check_linear_states(
    value: Any, n_states: int, trig: list[int], trig_mode: str
) -> tuple[int, ...]:
    """``linear_states`` as a sorted tuple of state indices (ValueError naming the bad one).

    A state replaced by its cos and sin (``trig_mode="replace"``) is not an embedded variable,
    so it cannot enter linearly.
    """
    if value is None:
        return ()
    raw = [value] if np.isscalar(value) else list(value)
    out: list[int] = []
    for i in raw:
        if not is_integer(i) or not 0 <= int(i) < n_states:
            raise ValueError(
                f"linear_states: {i!r} is not a state index (valid: 0 .. {n_states - 1})"
            )
        if trig_mode == "replace" and int(i) in trig:
            raise ValueError(
                f"linear_states: state {int(i)} is an angle replaced by its cos and sin "
                '(trig_mode="replace"), not a variable of the basis'
            )
        out.append(int(i))
    if len(set(out)) != len(out):
        raise ValueError(f"linear_states repeat: {out}")
    return tuple(sorted(out))


def check_params(
    params: Mapping[str, Any], n_states: int, n_inputs: int | None = None
) -> dict[str, Any]:
    """Validate the constructor parameters ``params`` (``PQEDMD.get_params()``) for ``n_states``
    (and ``n_inputs``, when given: the length of the symmetry's input signs).

    Returns
    -------
    dict
        ``family_obj`` (the :class:`~koopman_models.bases.polynomials.PolynomialFamily`), ``family``
        (its name), ``family_params``, ``p`` (int when integral, else float), ``q`` (float),
        ``trig`` (list of int), ``linear_states`` (sorted tuple of int), ``alpha`` (float),
        ``bilinear`` (bool), ``predictor``, ``relift_margin`` (float or None), ``multistep``
        (int or None), ``multistep_kw``,
        ``stabilize`` (its current name) and ``symmetry`` (a
        :class:`~koopman_models.fit.symmetry.Reflection` or None).

    Raises
    ------
    ValueError
        Naming the first invalid parameter.
    """
    v = SimpleNamespace(**params)  # attribute access, as on the estimator
    out: dict[str, Any] = {}
    if not isinstance(v.family, str):
        raise ValueError(f"family must be a string, got {v.family!r}")
    if v.family_params is not None and not isinstance(v.family_params, Mapping):
        raise ValueError(f"family_params must be a dict, got {v.family_params!r}")
    fp = {} if v.family_params is None else dict(v.family_params)
    try:
        out["family_obj"] = get_family(v.family, **fp)
    except TypeError as exc:
        raise ValueError(f"invalid family_params {fp!r} for {v.family!r}: {exc}") from exc
    out["family"] = out["family_obj"].name
    out["family_params"] = fp
    if not isinstance(v.p, numbers.Real) or isinstance(v.p, bool):
        raise ValueError(f"p must be a number >= 1, got {v.p!r}")
    if not math.isfinite(float(v.p)) or v.p < 1:
        raise ValueError(f"p must be >= 1, got {v.p!r}")
    if v.full_tensor and not is_integer(v.p):
        raise ValueError(f"p must be an integer for the full tensor set, got {v.p!r}")
    out["p"] = int(v.p) if is_integer(v.p) else float(v.p)
    if not v.full_tensor:
        if not isinstance(v.q, numbers.Real) or isinstance(v.q, bool):
            raise ValueError(f"q must be a positive number, got {v.q!r}")
        if not (math.isfinite(float(v.q)) and v.q > 0):
            raise ValueError(f"q must be > 0 and finite, got {v.q!r}")
    out["q"] = float(v.q)
    if v.trig_mode not in TRIG_MODES:
        raise ValueError(f"trig_mode must be one of {TRIG_MODES}, got {v.trig_mode!r}")
    trig: list[int] = []
    if v.trig is not None:
        raw = [v.trig] if np.isscalar(v.trig) else list(v.trig)
        for i in raw:
            if not is_integer(i):
                raise ValueError(f"trig indices must be integers, got {i!r}")
            if not 0 <= int(i) < n_states:
                raise ValueError(
                    f"trig index {int(i)} is outside the state (valid: 0 .. {n_states - 1})"
                )
            trig.append(int(i))
        if len(set(trig)) != len(trig):
            raise ValueError(f"trig indices repeat: {trig}")
    out["trig"] = trig
    out["linear_states"] = check_linear_states(v.linear_states, n_states, trig, v.trig_mode)
    if v.functions is not None and not isinstance(v.functions, Mapping):
        raise ValueError(
            "functions must be a dict {name: (state_index, function)}, function being a "
            "registry name of koopman_models.bases.embeddings or a callable"
        )
    if v.scaling not in SCALING_MODES:
        raise ValueError(f"scaling must be one of {SCALING_MODES}, got {v.scaling!r}")
    alpha = float(v.alpha) if isinstance(v.alpha, numbers.Real) else float("nan")
    if not (math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha must be a finite number >= 0, got {v.alpha!r}")
    out["alpha"] = alpha
    if not isinstance(v.inputs, str) or v.inputs not in INPUT_MODELS:
        raise ValueError(f"inputs must be one of {INPUT_MODELS}, got {v.inputs!r}")
    out["bilinear"] = v.inputs == "bilinear"
    out["predictor"] = check_predictor(v.predictor)
    out["relift_margin"] = check_relift_margin(v.relift_margin)
    out["multistep"], out["multistep_kw"] = check_multistep(v.multistep, v.multistep_kw)
    out["symmetry"] = check_symmetry(v.symmetry, n_states, n_inputs)
    if v.prune is not None and v.prune not in PRUNE_VARIANTS:
        raise ValueError(f"prune must be None or one of {PRUNE_VARIANTS}, got {v.prune!r}")
    out["stabilize"] = check_stabilize(v.stabilize)
    if v.stabilize_kw is not None and not isinstance(v.stabilize_kw, Mapping):
        raise ValueError(f"stabilize_kw must be a dict, got {v.stabilize_kw!r}")
    tol = v.dependency_tol
    if not (isinstance(tol, numbers.Real) and 0 <= tol < 1):
        raise ValueError(f"dependency_tol must be in [0, 1), got {tol!r}")
    if not (is_integer(v.max_observables) and v.max_observables >= 1):
        raise ValueError(f"max_observables must be a positive integer, got {v.max_observables!r}")
    return out


# -- sklearn-style constructor parameters of an estimator: ``get_params``, ``set_params``, repr.


class ParamsMixin:
    """``get_params`` / ``set_params`` / ``__repr__`` from the signature of ``__init__``."""

    @classmethod
    def param_names(cls) -> list[str]:
        """Names of the constructor parameters, in signature order."""
        sig = inspect.signature(cls.__init__)
        return [name for name in sig.parameters if name != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters as a dict (``deep`` is accepted for sklearn compatibility)."""
        return {name: getattr(self, name) for name in self.param_names()}

    def set_params(self, **params: Any) -> Any:
        """Set constructor parameters; the fitted state is left as it is until the next fit."""
        valid = set(self.param_names())
        for key, value in params.items():
            if key not in valid:
                raise ValueError(
                    f"invalid parameter {key!r} for {type(self).__name__}; valid: {sorted(valid)}"
                )
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        defaults = {
            k: v.default
            for k, v in inspect.signature(type(self).__init__).parameters.items()
            if k != "self"
        }
        args = [
            f"{k}={getattr(self, k)!r}"
            for k in self.param_names()
            if not _same(getattr(self, k), defaults[k])
        ]
        return f"{type(self).__name__}({', '.join(args)})"


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except Exception:
        return a is b
