r"""Function embeddings of the state (paper section 3, eqs. 14-16).

An embedding maps a state ``x (..., n)`` to embedded variables ``e (..., m)``, on which the
polynomial basis is built.  Every embedding here has the same structure,

.. math:: e = \big[\,x_{k_1}, \ldots, x_{k_r},\; f_1(x_{i_1}), \ldots, f_K(x_{i_K})\,\big],

kept states first (all of them, except the angles a ``"replace"`` trig embedding removes), in
state order, then univariate features in this order: the trig pairs
:math:`\cos\theta_i, \sin\theta_i` for each angle in the given order, then the named functions in
their insertion order (``build_embedding``: states → trig → functions).

* :class:`IdentityEmbedding`: ``e = x``.
* :class:`TrigEmbedding`: ``mode="append"`` keeps every state and appends
  :math:`\cos\theta_i, \sin\theta_i` (``n = 4``, ``trig=[2]`` → ``[x, v, θ, ω, cos θ, sin θ]``,
  the paper's eqs. 14-16); ``mode="replace"`` drops :math:`\theta_i` and appends the pair (as
  pykoop's ``AnglePreprocessor``), so that the model is periodic in :math:`\theta_i`; the inverse
  recovers :math:`\theta_i = \operatorname{atan2}(\sin, \cos)` and unwraps it along the time
  axis.
* :class:`FunctionEmbedding`: named functions of single states, from a registry of numpy
  functions (serializable) or user callables (not serializable).

Non-finite outputs (``log`` of a negative number, NaN states) raise ``ValueError`` naming the
embedded variable and the first bad sample.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.checks import is_integer

__all__ = [
    "FUNCTION_REGISTRY",
    "Embedding",
    "FunctionEmbedding",
    "IdentityEmbedding",
    "TrigEmbedding",
    "build_embedding",
    "embedding_from_config",
]

_CONFIG_VERSION = 1

ArrayFn = Callable[[np.ndarray], np.ndarray]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic function


#: Registry of serializable univariate functions: name -> (function, analytic derivative).
FUNCTION_REGISTRY: dict[str, tuple[ArrayFn, ArrayFn]] = {
    "exp": (np.exp, np.exp),
    "expm1": (np.expm1, np.exp),
    "log": (np.log, lambda x: 1.0 / x),
    "log1p": (np.log1p, lambda x: 1.0 / (1.0 + x)),
    "sqrt": (np.sqrt, lambda x: 0.5 / np.sqrt(x)),
    "sin": (np.sin, np.cos),
    "cos": (np.cos, lambda x: -np.sin(x)),
    "tanh": (np.tanh, lambda x: 1.0 - np.tanh(x) ** 2),
    "sinh": (np.sinh, np.cosh),
    "cosh": (np.cosh, np.sinh),
    "arctan": (np.arctan, lambda x: 1.0 / (1.0 + x * x)),
    "sigmoid": (_sigmoid, lambda x: _sigmoid(x) * (1.0 - _sigmoid(x))),
    "square": (np.square, lambda x: 2.0 * x),
    "cube": (lambda x: x * x * x, lambda x: 3.0 * x * x),
    "reciprocal": (lambda x: 1.0 / x, lambda x: -1.0 / (x * x)),
}

#: Relative step of the central difference used for user callables: ``h = FD_STEP * max(1, |x|)``
#: (the cube root of machine epsilon balances truncation, O(h²), and rounding, O(eps/h)).
FD_STEP = float(np.finfo(np.float64).eps ** (1.0 / 3.0))

# A feature: (output name, source state index, kind) with kind "cos", "sin", a registry name
# or a callable.
_Feature = tuple[str, int, Any]


def _check_index(i: object, n: int | None, what: str) -> int:
    if not is_integer(i, strict=True):
        raise ValueError(f"{what} must be an integer, got {i!r}")
    i = int(i)
    if i < 0 or (n is not None and i >= n):
        state = f"n_states={n}" if n is not None else "a non-negative index"
        raise ValueError(f"{what} {i} is outside the state ({state})")
    return i


def _check_n_states(n: object) -> int | None:
    if n is None:
        return None
    if not is_integer(n, strict=True) or int(n) < 1:
        raise ValueError(f"n_states must be an integer >= 1, got {n!r}")
    return int(n)


class Embedding:
    r"""State embedding ``x (..., n) -> e (..., m)``: kept states, then univariate features.

    Use :class:`IdentityEmbedding`, :class:`TrigEmbedding`, :class:`FunctionEmbedding` or
    :func:`build_embedding` (which returns this class for a trig + function composition).

    Parameters
    ----------
    n_states : int or None
        State dimension ``n``.  ``None`` infers it from each ``x`` (then :attr:`names` and
        :attr:`n_outputs` are unavailable); :func:`build_embedding` always sets it.
    trig : sequence of int, optional
        Angle state indices (unique, inside the state).
    trig_mode : {"append", "replace"}
    functions : mapping name -> (state_index, function), optional
        ``function`` is a :data:`FUNCTION_REGISTRY` name or a vectorized callable.
    state_names : sequence of str, optional
        Names of the states (default ``"x0", "x1", …``).

    Attributes
    ----------
    angle_indices : tuple of int
        *State* indices that are angles (the trig indices), e.g. for angle-aware error metrics
        on ``x``.  :attr:`angle_output_indices` gives the embedded outputs derived from them.
    """

    def __init__(
        self,
        n_states: int | None,
        trig: Sequence[int] | None = None,
        trig_mode: str = "append",
        functions: Mapping[str, tuple[int, str | ArrayFn]] | None = None,
        state_names: Sequence[str] | None = None,
    ) -> None:
        self._n = _check_n_states(n_states)
        if trig_mode not in ("append", "replace"):
            raise ValueError(f"trig_mode must be 'append' or 'replace', got {trig_mode!r}")
        self.trig_mode = trig_mode
        trig_list = [] if trig is None else list(np.atleast_1d(np.asarray(trig, dtype=object)))
        angles = tuple(_check_index(i, self._n, "trig index") for i in trig_list)
        if len(set(angles)) != len(angles):
            raise ValueError(f"trig indices must be unique, got {list(angles)}")
        self.angle_indices = angles
        funcs: list[tuple[str, int, Any]] = []
        for name, spec in (functions or {}).items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"function names must be non-empty strings, got {name!r}")
            try:
                idx, fn = spec
            except (TypeError, ValueError):
                raise ValueError(
                    f"function {name!r}: expected (state_index, function), got {spec!r}"
                ) from None
            idx = _check_index(idx, self._n, f"function {name!r}: state index")
            if isinstance(fn, str):
                if fn not in FUNCTION_REGISTRY:
                    raise ValueError(
                        f"function {name!r}: unknown registry name {fn!r}; "
                        f"valid names: {', '.join(FUNCTION_REGISTRY)}"
                    )
            elif not callable(fn):
                raise ValueError(f"function {name!r}: {fn!r} is neither a name nor callable")
            funcs.append((name, idx, fn))
        self._functions = tuple(funcs)
        if state_names is not None:
            state_names = tuple(str(s) for s in state_names)
            if self._n is not None and len(state_names) != self._n:
                raise ValueError(f"{len(state_names)} state_names for n_states={self._n}")
        self._state_names = state_names
        self._layouts: dict[int, tuple[np.ndarray, tuple[_Feature, ...], tuple[str, ...]]] = {}
        if self._n is not None:
            self._layout(self._n)  # validates names now

    # -- layout ------------------------------------------------------------------------------
    def _layout(self, n: int) -> tuple[np.ndarray, tuple[_Feature, ...], tuple[str, ...]]:
        if n in self._layouts:
            return self._layouts[n]
        if self._n is not None and n != self._n:
            raise ValueError(f"expected states with {self._n} components on the last axis, got {n}")
        for i in self.angle_indices:
            _check_index(i, n, "trig index")
        for name, i, _ in self._functions:
            _check_index(i, n, f"function {name!r}: state index")
        snames = self._state_names or tuple(f"x{i}" for i in range(n))
        if len(snames) != n:
            raise ValueError(f"{len(snames)} state_names for states with {n} components")
        replaced = set(self.angle_indices) if self.trig_mode == "replace" else set()
        kept = np.array([i for i in range(n) if i not in replaced], dtype=np.int64)
        feats: list[_Feature] = []
        for i in self.angle_indices:
            feats += [(f"cos({snames[i]})", i, "cos"), (f"sin({snames[i]})", i, "sin")]
        feats += list(self._functions)
        names = tuple(snames[i] for i in kept) + tuple(f[0] for f in feats)
        if len(set(names)) != len(names):
            dup = sorted({s for s in names if names.count(s) > 1})
            raise ValueError(f"embedded variable names must be unique; repeated: {dup}")
        self._layouts[n] = (kept, tuple(feats), names)
        return self._layouts[n]

    def _require_n(self) -> int:
        if self._n is None:
            raise ValueError("n_states is unknown for this embedding; pass n_states=")
        return self._n

    @property
    def n_states(self) -> int:
        """State dimension ``n``."""
        return self._require_n()

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the embedded variables, in output order (e.g. ``"cos(theta)"``)."""
        return self._layout(self._require_n())[2]

    @property
    def n_outputs(self) -> int:
        """Number ``m`` of embedded variables."""
        return len(self.names)

    @property
    def angle_output_indices(self) -> tuple[int, ...]:
        """Embedded outputs derived from angles: kept angles (append mode), their cos and sin."""
        kept, feats, _ = self._layout(self._require_n())
        ang = set(self.angle_indices)
        out = [p for p, i in enumerate(kept) if int(i) in ang]
        out += [len(kept) + p for p, f in enumerate(feats) if f[2] in ("cos", "sin")]
        return tuple(sorted(out))

    @property
    def layout(self) -> tuple[np.ndarray, tuple[tuple[str, int, Any], ...]]:
        """``(kept, features)``: the states copied to ``e[:, :len(kept)]``, then the features
        ``(name, state_index, kind)`` (kind "cos", "sin", a registry name or a callable)."""
        kept, feats, _ = self._layout(self._require_n())
        return kept, feats

    @staticmethod
    def feature_values(kind: Any, v: np.ndarray) -> np.ndarray:
        """Values of one feature ``kind`` (see :attr:`layout`) at the state values ``v``."""
        return Embedding._apply(kind, v)

    @property
    def state_output_indices(self) -> tuple[int, ...]:
        """For each state, its column in ``e`` (``-1`` for an angle removed by ``"replace"``)."""
        kept, _, _ = self._layout(self._require_n())
        pos = {int(i): p for p, i in enumerate(kept)}
        return tuple(pos.get(i, -1) for i in range(self._require_n()))

    # -- maps --------------------------------------------------------------------------------
    def transform(self, x: np.ndarray) -> np.ndarray:
        """Embedded variables ``e (..., m)`` of states ``x (..., n)``.

        Raises
        ------
        ValueError
            Wrong last axis, or a non-finite output (names the variable and first bad sample).
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 0:
            raise ValueError("x must have shape (..., n_states), got a scalar")
        kept, feats, names = self._layout(x.shape[-1])
        out = np.empty((*x.shape[:-1], len(names)))
        out[..., : kept.size] = x[..., kept]
        with np.errstate(all="ignore"):  # checked below, with a precise message
            for p, (_, i, kind) in enumerate(feats, start=kept.size):
                out[..., p] = self._apply(kind, x[..., i])
        bad = ~np.isfinite(out)
        if bad.any():
            where = np.argwhere(bad)[0]
            sample, col = tuple(int(v) for v in where[:-1]), int(where[-1])
            if len(sample) == 0:
                at = "the single sample"
            else:
                at = f"sample {sample[0] if len(sample) == 1 else sample}"
            raise ValueError(
                f"non-finite embedded variable {names[col]!r} at {at} "
                f"(value {out[(*sample, col)]}, from state value(s) {x[sample]})"
            )
        return out

    __call__ = transform

    @staticmethod
    def _apply(kind: Any, v: np.ndarray) -> np.ndarray:
        if kind == "cos":
            return np.cos(v)
        if kind == "sin":
            return np.sin(v)
        if isinstance(kind, str):
            return FUNCTION_REGISTRY[kind][0](v)
        res = np.asarray(kind(v), dtype=np.float64)
        if res.shape != v.shape:
            raise ValueError(f"callable {kind!r} returned shape {res.shape} for input {v.shape}")
        return res

    @staticmethod
    def _derivative(kind: Any, v: np.ndarray) -> np.ndarray:
        if kind == "cos":
            return -np.sin(v)
        if kind == "sin":
            return np.cos(v)
        if isinstance(kind, str):
            return FUNCTION_REGISTRY[kind][1](v)
        h = FD_STEP * np.maximum(1.0, np.abs(v))
        fp = np.asarray(kind(v + h), dtype=np.float64)
        fm = np.asarray(kind(v - h), dtype=np.float64)
        return (fp - fm) / (2.0 * h)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        r"""Derivatives :math:`\partial e_k / \partial x_i`, shape ``(..., m, n)``.

        Analytic for the trig pairs and registry functions; a central difference with step
        ``FD_STEP * max(1, |x_i|)`` (:data:`FD_STEP` ≈ 6.1e-6) for user callables.
        """
        x = np.asarray(x, dtype=np.float64)
        n = x.shape[-1]
        kept, feats, names = self._layout(n)
        jac = np.zeros((*x.shape[:-1], len(names), n))
        jac[..., np.arange(kept.size), kept] = 1.0
        with np.errstate(all="ignore"):
            for p, (_, i, kind) in enumerate(feats, start=kept.size):
                jac[..., p, i] = self._derivative(kind, x[..., i])
        return jac

    def inverse(self, e: np.ndarray, unwrap: bool = True) -> np.ndarray:
        r"""States ``x (..., n)`` from embedded variables ``e (..., m)``.

        The kept states are read off.  Angles removed by ``"replace"`` are
        :math:`\theta = \operatorname{atan2}(\sin\theta, \cos\theta) \in (-\pi, \pi]`, then, with
        ``unwrap=True`` and ``e.ndim >= 2``, unwrapped along axis ``-2`` (the time axis of a
        trajectory ``(T, m)`` or a batch ``(B, T, m)``; pass ``unwrap=False`` for unrelated
        samples).  This is an exact left inverse on the image up to multiples of :math:`2\pi`
        (exact for trajectories starting in :math:`(-\pi, \pi]` sampled finely enough).
        """
        e = np.asarray(e, dtype=np.float64)
        n = self._require_n()
        kept, _, names = self._layout(n)
        if e.ndim == 0 or e.shape[-1] != len(names):
            raise ValueError(f"expected {len(names)} embedded variables on the last axis")
        x = np.empty((*e.shape[:-1], n))
        x[..., kept] = e[..., : kept.size]
        if self.trig_mode == "replace":
            for a, i in enumerate(self.angle_indices):
                c = e[..., kept.size + 2 * a]
                s = e[..., kept.size + 2 * a + 1]
                theta = np.arctan2(s, c)
                if unwrap and e.ndim >= 2:
                    theta = np.unwrap(theta, axis=-1)  # axis -2 of e is axis -1 of theta
                x[..., i] = theta
        return x

    # -- configuration -----------------------------------------------------------------------
    def get_config(self) -> dict[str, Any]:
        """JSON-able description, rebuilt by :func:`embedding_from_config`.

        Raises
        ------
        ValueError
            When a function is a callable: callables cannot be saved; use a registry name.
        """
        funcs = []
        for name, i, fn in self._functions:
            if not isinstance(fn, str):
                raise ValueError(
                    f"function {name!r} is a callable, which cannot be saved; use a registry "
                    f"name instead (one of {', '.join(FUNCTION_REGISTRY)})"
                )
            funcs.append([name, i, fn])
        return {
            "class": type(self).__name__,
            "version": _CONFIG_VERSION,
            "n_states": self._n,
            "state_names": None if self._state_names is None else list(self._state_names),
            "trig": list(self.angle_indices),
            "trig_mode": self.trig_mode,
            "functions": funcs,
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Embedding:
        """Inverse of :meth:`get_config` (same as :func:`embedding_from_config`)."""
        return embedding_from_config(config)

    def __repr__(self) -> str:
        parts = [f"n_states={self._n}"]
        if self.angle_indices:
            parts.append(f"trig={list(self.angle_indices)}, trig_mode={self.trig_mode!r}")
        if self._functions:
            parts.append(
                "functions="
                + str({k: (i, getattr(f, "__name__", f)) for k, i, f in self._functions})
            )
        return f"{type(self).__name__}({', '.join(parts)})"


class IdentityEmbedding(Embedding):
    """``e = x`` (no embedded functions).

    >>> IdentityEmbedding(2).transform(np.array([1.0, 2.0]))
    array([1., 2.])
    """

    def __init__(self, n_states: int | None = None, *, state_names: Sequence[str] | None = None):
        super().__init__(n_states, state_names=state_names)


class TrigEmbedding(Embedding):
    r"""Trigonometric embedding of angle states (paper eqs. 14-16).

    Parameters
    ----------
    angle_indices : sequence of int
        State indices of the angles [rad] (unique, ``0 <= i < n``).
    mode : {"append", "replace"}
        ``"append"``: ``[x, cos θ_i, sin θ_i, ...]``; ``"replace"``: θ_i removed from the kept
        states, pairs appended; :meth:`inverse` uses atan2 and unwraps.
    n_states : int, optional
        State dimension (needed for :attr:`names`; otherwise inferred from each ``x``).
    state_names : sequence of str, optional

    Examples
    --------
    >>> emb = TrigEmbedding([2], n_states=4, state_names=["x", "v", "theta", "omega"])
    >>> emb.names
    ('x', 'v', 'theta', 'omega', 'cos(theta)', 'sin(theta)')
    >>> TrigEmbedding([1], mode="replace", n_states=2).transform(np.array([3.0, 0.0]))
    array([3., 1., 0.])
    """

    def __init__(
        self,
        angle_indices: Sequence[int] | int,
        mode: str = "append",
        *,
        n_states: int | None = None,
        state_names: Sequence[str] | None = None,
    ) -> None:
        super().__init__(n_states, trig=angle_indices, trig_mode=mode, state_names=state_names)

    @property
    def mode(self) -> str:
        """``"append"`` or ``"replace"``."""
        return self.trig_mode


class FunctionEmbedding(Embedding):
    """Named univariate functions of states, appended after the states.

    Parameters
    ----------
    functions : mapping name -> (state_index, function)
        ``function`` is a :data:`FUNCTION_REGISTRY` name (``"exp"``, ``"log"``, ``"log1p"``,
        ``"tanh"``, ``"sinh"``, ``"cosh"``, ``"sqrt"``, ``"sin"``, ``"cos"``, ``"square"``, …;
        serializable, analytic derivatives) or a vectorized callable (derivative by central
        differences; :meth:`get_config` then raises).
    n_states : int, optional
    state_names : sequence of str, optional

    Examples
    --------
    >>> emb = FunctionEmbedding({"exp(x0)": (0, "exp")}, n_states=1)
    >>> emb.transform(np.array([0.0]))
    array([0., 1.])
    """

    def __init__(
        self,
        functions: Mapping[str, tuple[int, str | ArrayFn]],
        *,
        n_states: int | None = None,
        state_names: Sequence[str] | None = None,
    ) -> None:
        if not functions:
            raise ValueError("FunctionEmbedding needs at least one function")
        super().__init__(n_states, functions=functions, state_names=state_names)


def build_embedding(
    n_states: int,
    trig: Sequence[int] | int | None = None,
    trig_mode: str = "append",
    functions: Mapping[str, tuple[int, str | ArrayFn]] | None = None,
    *,
    state_names: Sequence[str] | None = None,
) -> Embedding:
    """Compose states → trig pairs → functions.

    Returns an :class:`IdentityEmbedding` when ``trig`` and ``functions`` are both empty, a
    :class:`TrigEmbedding` or :class:`FunctionEmbedding` when only one is given, else a general
    :class:`Embedding`.

    Examples
    --------
    >>> emb = build_embedding(2, trig=[1], functions={"exp(x0)": (0, "exp")})
    >>> emb.names
    ('x0', 'x1', 'cos(x1)', 'sin(x1)', 'exp(x0)')
    """
    n = _check_n_states(n_states)
    if n is None:
        raise ValueError("n_states must be an integer >= 1, got None")
    has_trig = trig is not None and len(np.atleast_1d(np.asarray(trig, dtype=object))) > 0
    if not has_trig and not functions:
        if trig_mode not in ("append", "replace"):
            raise ValueError(f"trig_mode must be 'append' or 'replace', got {trig_mode!r}")
        return IdentityEmbedding(n, state_names=state_names)
    if not functions:
        assert trig is not None
        return TrigEmbedding(trig, trig_mode, n_states=n, state_names=state_names)
    if not has_trig:
        return FunctionEmbedding(functions, n_states=n, state_names=state_names)
    return Embedding(n, trig, trig_mode, functions, state_names)


def embedding_from_config(config: Mapping[str, Any]) -> Embedding:
    """Rebuild an embedding from :meth:`Embedding.get_config` output."""
    try:
        version = config["version"]
        if version != _CONFIG_VERSION:
            raise ValueError(f"unsupported embedding config version {version!r}")
        funcs = {str(k): (int(i), str(f)) for k, i, f in config["functions"]}
        if config["n_states"] is None:  # n inferred per call: rebuild the same class
            names, trig, mode = config["state_names"], list(config["trig"]), config["trig_mode"]
            cls = config.get("class")
            if cls == "TrigEmbedding" and not funcs:
                return TrigEmbedding(trig, mode, state_names=names)
            if cls == "FunctionEmbedding" and not trig:
                return FunctionEmbedding(funcs, state_names=names)
            if cls == "IdentityEmbedding" and not (trig or funcs):
                return IdentityEmbedding(state_names=names)
            return Embedding(None, trig, mode, funcs, names)
        emb = build_embedding(
            config["n_states"],
            trig=list(config["trig"]) or None,
            trig_mode=config["trig_mode"],
            functions=funcs or None,
            state_names=config["state_names"],
        )
    except (KeyError, TypeError) as err:
        raise ValueError(f"invalid embedding config: {err!r}") from err
    return emb
