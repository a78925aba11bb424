"""The estimator's parameters in three groups, composed as pykoop composes a pipeline.

pykoop builds a model from lifting functions and a regressor; :class:`~koopman_models.PQEDMD`
takes the same three concerns as keyword groups:

=====================  ==============================================================
:class:`BasisOptions`  the observables: family, degree bound ``p``, quasi-norm ``q``,
                       embeddings (``trig``, ``functions``), scaling, size guards
:class:`FitOptions`    the regression: input model (linear / bilinear), ridge ``alpha``,
                       symmetry prior, pruning, multi-step refinement, stabilisation
:class:`PredictorOptions`  the default predictor: lifted or re-lifted, its clipping margin
=====================  ==============================================================

``PQEDMD.compose(basis, fit, predictor)`` builds the estimator from them and
``model.options()`` gives them back. The estimator itself keeps its flat constructor
parameters, so ``get_params`` / ``set_params`` / ``clone`` work as in scikit-learn and every
saved model and sweep configuration stays valid. :data:`RECOMMENDED` is the model the README
opens with (``PQEDMD.recommended``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from koopman_models.fit.least_squares import DEFAULT_DEPENDENCY_TOL

__all__ = [
    "DEFAULT_MAX_OBSERVABLES",
    "GROUPS",
    "RECOMMENDED",
    "BasisOptions",
    "FitOptions",
    "PredictorOptions",
    "flat_params",
    "group_of",
    "grouped",
]

#: Largest basis accepted by default (refused before any allocation).
DEFAULT_MAX_OBSERVABLES: int = 5000


@dataclass(frozen=True)
class BasisOptions:
    """The observables (see :class:`~koopman_models.PQEDMD` for every field)."""

    family: str = "legendre"
    p: float = 2
    q: float = 1.0
    family_params: Mapping[str, Any] | None = None
    full_tensor: bool = False
    indices: Any = None
    trig: Sequence[int] | None = None
    trig_mode: str = "append"
    linear_states: Sequence[int] | None = None
    functions: Mapping[str, tuple[int, str | Callable[..., Any]]] | None = None
    scaling: str = "domain"
    max_observables: int = DEFAULT_MAX_OBSERVABLES
    index_tol: float = 1e-9


@dataclass(frozen=True)
class FitOptions:
    """The regression (see :class:`~koopman_models.PQEDMD` for every field)."""

    inputs: str = "linear"
    alpha: float = 0.0
    symmetry: Any = None
    prune: str | None = None
    multistep: int | None = None
    multistep_kw: Mapping[str, Any] | None = None
    stabilize: str | None = None
    stabilize_kw: Mapping[str, Any] | None = None
    dependency_tol: float = DEFAULT_DEPENDENCY_TOL


@dataclass(frozen=True)
class PredictorOptions:
    """The default predictor of ``predict`` / ``score`` and its clipping margin."""

    predictor: str = "lifted"
    relift_margin: float | None = 0.25


GROUPS: dict[str, type] = {
    "basis": BasisOptions,
    "fit": FitOptions,
    "predictor": PredictorOptions,
}


def group_of(name: str) -> str:
    """The group (``"basis"``, ``"fit"``, ``"predictor"``) of a constructor parameter."""
    for group, cls in GROUPS.items():
        if name in {f.name for f in fields(cls)}:
            return group
    raise ValueError(f"{name!r} is no parameter of PQEDMD")


def flat_params(
    basis: BasisOptions | None, fit: FitOptions | None, predictor: PredictorOptions | None
) -> dict[str, Any]:
    """The constructor keywords of the three groups (None: the group's defaults)."""
    out: dict[str, Any] = {}
    for given, cls in zip((basis, fit, predictor), GROUPS.values(), strict=True):
        value = cls() if given is None else given
        if not isinstance(value, cls):
            raise TypeError(f"expected a {cls.__name__}, got {type(value).__name__}")
        out.update({f.name: getattr(value, f.name) for f in fields(cls)})
    return out


def grouped(params: Mapping[str, Any]) -> dict[str, Any]:
    """The three groups of flat constructor parameters (the estimator's ``get_params()``)."""
    return {
        group: cls(**{f.name: params[f.name] for f in fields(cls)}) for group, cls in GROUPS.items()
    }


#: The recommended model: inputs bilinear (the cart's force enters ω̇ through cos θ, which a
#: constant B cannot represent at large swings) and the state re-lifted every step, its scaled
#: variables clipped to the data's range + 25 % (bounded rollouts by construction); the angles
#: replaced by (cos θ, sin θ); Legendre p = 4, q = 1 (the README's tour model).
RECOMMENDED: dict[str, Any] = {
    "basis": BasisOptions(family="legendre", p=4, q=1.0, trig_mode="replace"),
    "fit": FitOptions(inputs="bilinear"),
    "predictor": PredictorOptions(predictor="relifted", relift_margin=0.25),
}
