r"""Univariate orthogonal polynomial families, evaluated by their three-term recurrences.

Every family is normalized as in ``scipy.special`` (and Matlab's symbolic toolbox, used by the
paper): physicists' Hermite :math:`H_k`, Legendre :math:`P_k`, (generalized) Laguerre
:math:`L_k^{(\alpha)}`, Chebyshev :math:`T_k` and :math:`U_k`, Gegenbauer :math:`C_k^{(\lambda)}`
and Jacobi :math:`P_k^{(a,b)}`.  All satisfy :math:`\pi_0 = 1`, :math:`\pi_1 = c_0 + c_1 t` and,
for :math:`k \ge 1`,

.. math:: \pi_{k+1}(t) = (A_k t + B_k)\,\pi_k(t) - C_k\,\pi_{k-1}(t),

so one pass of the recurrence yields every degree ``0..K`` at once (vectorized over samples; the
loop is over the few degrees only).  Differentiating the recurrence gives the derivatives in the
same pass:

.. math:: \pi_{k+1}' = A_k \pi_k + (A_k t + B_k)\,\pi_k' - C_k\,\pi_{k-1}'.

==============  ======================  ============================================  =============
name            parameters              :math:`\pi_1 = c_0 + c_1 t`                   natural domain
==============  ======================  ============================================  =============
hermite         --                      :math:`2t`                                    (-inf, inf)
legendre        --                      :math:`t`                                     (-1, 1)
laguerre        ``alpha = 0`` (> -1)    :math:`1 + \alpha - t`                        (0, inf)
chebyshev_t     --                      :math:`t`                                     (-1, 1)
chebyshev_u     --                      :math:`2t`                                    (-1, 1)
gegenbauer      ``alpha = 1.5``         :math:`2\lambda t`                            (-1, 1)
jacobi          ``a = 5, b = 3`` (> -1) :math:`(a-b)/2 + (a+b+2)/2\,t`                (-1, 1)
==============  ======================  ============================================  =============

The Gegenbauer default :math:`\lambda = 3/2` is ours (the paper does not state it); it is chosen
distinct from :math:`\lambda = 1/2` (Legendre) and :math:`\lambda = 1` (Chebyshev U), which would
duplicate other families of a sweep.  Jacobi's default ``a = 5, b = 3`` is the paper's baseline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from koopman_models.checks import finite_real, is_integer

__all__ = ["FAMILIES", "PolynomialFamily", "get_family"]

# The family table: each family's default parameters, in the order of FAMILIES.
_DEFAULTS: dict[str, dict[str, float]] = {
    "hermite": {},
    "legendre": {},
    "laguerre": {"alpha": 0.0},
    "chebyshev_t": {},
    "chebyshev_u": {},
    "gegenbauer": {"alpha": 1.5},
    "jacobi": {"a": 5.0, "b": 3.0},
}

#: Names accepted by :func:`get_family` (the families of the module docstring's table), in the
#: family table's order.
FAMILIES: tuple[str, ...] = tuple(_DEFAULTS)

_INF = math.inf
_DOMAINS: dict[str, tuple[float, float]] = {
    "hermite": (-_INF, _INF),
    "laguerre": (0.0, _INF),
}

Coefs = tuple[np.ndarray, np.ndarray, np.ndarray]


def _rec_hermite(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    return np.full_like(k, 2.0), np.zeros_like(k), 2.0 * k


def _rec_legendre(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    return (2 * k + 1) / (k + 1), np.zeros_like(k), k / (k + 1)


def _rec_laguerre(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    al = prm["alpha"]
    return -1.0 / (k + 1), (2 * k + 1 + al) / (k + 1), (k + al) / (k + 1)


def _rec_chebyshev(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    return np.full_like(k, 2.0), np.zeros_like(k), np.ones_like(k)


def _rec_gegenbauer(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    lam = prm["alpha"]
    return 2 * (k + lam) / (k + 1), np.zeros_like(k), (k + 2 * lam - 1) / (k + 1)


def _rec_jacobi(k: np.ndarray, prm: dict[str, float]) -> Coefs:
    a, b = prm["a"], prm["b"]
    s = 2 * k + a + b  # > 0 for k >= 1 since a, b > -1
    den = 2 * (k + 1) * (k + a + b + 1) * s
    return (
        (s + 1) * (s + 2) * s / den,
        (s + 1) * (a * a - b * b) / den,
        2 * (k + a) * (k + b) * (s + 2) / den,
    )


_RECURRENCES: dict[str, Callable[[np.ndarray, dict[str, float]], Coefs]] = {
    "hermite": _rec_hermite,
    "legendre": _rec_legendre,
    "laguerre": _rec_laguerre,
    "chebyshev_t": _rec_chebyshev,
    "chebyshev_u": _rec_chebyshev,
    "gegenbauer": _rec_gegenbauer,
    "jacobi": _rec_jacobi,
}


def _order_one(name: str, prm: dict[str, float]) -> tuple[float, float]:
    if name == "hermite":
        return 0.0, 2.0
    if name in ("legendre", "chebyshev_t"):
        return 0.0, 1.0
    if name == "laguerre":
        return 1.0 + prm["alpha"], -1.0
    if name == "chebyshev_u":
        return 0.0, 2.0
    if name == "gegenbauer":
        return 0.0, 2.0 * prm["alpha"]
    a, b = prm["a"], prm["b"]
    return (a - b) / 2.0, (a + b + 2.0) / 2.0


class PolynomialFamily:
    r"""One univariate orthogonal polynomial family (immutable; build with :func:`get_family`).

    Attributes
    ----------
    name : str
        One of :data:`FAMILIES`.
    params : dict
        The family parameters (a copy; e.g. ``{"a": 5.0, "b": 3.0}`` for Jacobi).
    domain : tuple of float
        The interval the family is orthogonal on: ``(-1, 1)``, ``(0, inf)`` (Laguerre) or
        ``(-inf, inf)`` (Hermite).

    Examples
    --------
    >>> fam = get_family("hermite")
    >>> fam.evaluate(np.array([0.5]), 3)
    array([[ 1.,  1., -1., -5.]])
    >>> fam.order_one()
    (0.0, 2.0)
    """

    __slots__ = ("_c0", "_c1", "_params", "_rec", "domain", "name")

    def __init__(self, name: str, params: dict[str, float]) -> None:
        self.name = name
        self._params = dict(params)
        self.domain = _DOMAINS.get(name, (-1.0, 1.0))
        self._rec = _RECURRENCES[name]
        self._c0, self._c1 = _order_one(name, self._params)

    # -- identity ---------------------------------------------------------------------------
    @property
    def params(self) -> dict[str, float]:
        """The family's parameters (a fresh copy)."""
        return dict(self._params)

    @property
    def label(self) -> str:
        """Short human-readable label, e.g. ``"jacobi(a=5, b=3)"``."""
        if not self._params:
            return self.name
        inner = ", ".join(f"{k}={v:g}" for k, v in sorted(self._params.items()))
        return f"{self.name}({inner})"

    def _key(self) -> tuple[Any, ...]:
        return (self.name, tuple(sorted(self._params.items())))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PolynomialFamily) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        args = "".join(f", {k}={v!r}" for k, v in sorted(self._params.items()))
        return f"get_family({self.name!r}{args})"

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt through the constructor: the frozen __setattr__ would refuse pickle's
        # default slot restore, and joblib's worker processes need to pickle families.
        return (PolynomialFamily, (self.name, dict(self._params)))

    def __setattr__(self, key: str, value: Any) -> None:
        if hasattr(self, "_c1"):  # set once in __init__, then frozen
            raise AttributeError("PolynomialFamily is immutable")
        object.__setattr__(self, key, value)

    def get_config(self) -> dict[str, Any]:
        """JSON-able description: ``{"name": ..., "params": {...}}`` (see :func:`get_family`)."""
        return {"name": self.name, "params": dict(self._params)}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolynomialFamily:
        """Inverse of :meth:`get_config`."""
        return get_family(config["name"], **dict(config.get("params", {})))

    # -- coefficients -----------------------------------------------------------------------
    def order_one(self) -> tuple[float, float]:
        r"""``(c0, c1)`` with :math:`\pi_1(t) = c_0 + c_1 t` exactly (``c1 != 0`` always)."""
        return self._c0, self._c1

    def recurrence(self, max_degree: int) -> Coefs:
        r"""Coefficients ``(A, B, C)``, each of length ``max_degree``, of
        :math:`\pi_{k+1} = (A_k t + B_k)\pi_k - C_k \pi_{k-1}` for ``k = 1 .. max_degree - 1``
        (entry 0 is unused and set to NaN)."""
        size = max(int(max_degree), 1)
        k = np.arange(1, size, dtype=np.float64)  # k = 0 is skipped: 0/0 for Jacobi a + b = 0
        out = []
        for v in self._rec(k, self._params):
            full = np.full(size, np.nan)
            full[1:] = v
            out.append(full)
        a, b, c = out
        return a, b, c

    # -- evaluation -------------------------------------------------------------------------
    def _run(self, t: np.ndarray, max_degree: int, deriv: bool) -> tuple[np.ndarray, np.ndarray]:
        # Degree-first layout (K+1, *t.shape): every degree is a contiguous block, which the
        # recurrence writes and PolynomialBasis gathers from without copies.
        t = np.asarray(t, dtype=np.float64)
        k_max = _check_degree(max_degree)
        val = np.empty((k_max + 1, *t.shape))
        der = np.empty((k_max + 1, *t.shape)) if deriv else val[:0]
        val[0] = 1.0
        if deriv:
            der[0] = 0.0
        if k_max >= 1:
            val[1] = self._c0 + self._c1 * t
            if deriv:
                der[1] = self._c1
        if k_max >= 2:
            a, b, c = self.recurrence(k_max)
            for k in range(1, k_max):
                lin = a[k] * t + b[k]
                val[k + 1] = lin * val[k] - c[k] * val[k - 1]
                if deriv:
                    der[k + 1] = a[k] * val[k] + lin * der[k] - c[k] * der[k - 1]
        return val, der

    def table(self, t: np.ndarray, max_degree: int) -> np.ndarray:
        r"""Values in degree-first layout: shape ``(K + 1, *t.shape)``, entry ``k`` is
        :math:`\pi_k(t)` (what :class:`~koopman_models.bases.basis.PolynomialBasis` uses)."""
        return self._run(t, max_degree, deriv=False)[0]

    def table_with_derivative(
        self, t: np.ndarray, max_degree: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Values and derivatives in degree-first layout, each ``(K + 1, *t.shape)``."""
        return self._run(t, max_degree, deriv=True)

    def evaluate(self, t: np.ndarray, max_degree: int) -> np.ndarray:
        r"""Values :math:`\pi_0(t), \ldots, \pi_K(t)`.

        Parameters
        ----------
        t : array_like, shape (N,) (any shape is accepted)
            Points, in the family's (scaled) variable.
        max_degree : int
            ``K >= 0``.

        Returns
        -------
        numpy.ndarray, shape (N, K + 1)
            Column ``k`` holds :math:`\pi_k(t)`.
        """
        return np.ascontiguousarray(np.moveaxis(self._run(t, max_degree, deriv=False)[0], 0, -1))

    def derivative(self, t: np.ndarray, max_degree: int) -> np.ndarray:
        r"""Derivatives :math:`\pi_0'(t), \ldots, \pi_K'(t)`, shape ``(N, K + 1)``."""
        return np.ascontiguousarray(np.moveaxis(self._run(t, max_degree, deriv=True)[1], 0, -1))

    def evaluate_with_derivative(
        self, t: np.ndarray, max_degree: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Values and derivatives in one recurrence pass, each of shape ``(N, K + 1)``."""
        val, der = self._run(t, max_degree, deriv=True)
        return (
            np.ascontiguousarray(np.moveaxis(val, 0, -1)),
            np.ascontiguousarray(np.moveaxis(der, 0, -1)),
        )


def _check_degree(max_degree: object) -> int:
    if not is_integer(max_degree, strict=True):
        raise ValueError(f"max_degree must be a non-negative integer, got {max_degree!r}")
    if int(max_degree) < 0:
        raise ValueError(f"max_degree must be >= 0, got {max_degree!r}")
    return int(max_degree)


def _real_param(family: str, key: str, value: object) -> float:
    return finite_real(value, f"{family}: parameter {key}")


def get_family(name: str | PolynomialFamily, **params: float) -> PolynomialFamily:
    """Build a :class:`PolynomialFamily` by name.

    Parameters
    ----------
    name : str or PolynomialFamily
        One of :data:`FAMILIES` (case-insensitive, ``-`` accepted for ``_``).  A family object is
        returned unchanged (``params`` must then be empty).
    **params
        ``laguerre``: ``alpha`` (default 0, > -1; generalized Laguerre :math:`L^{(\\alpha)}`);
        ``gegenbauer``: ``alpha`` (:math:`\\lambda`, default 1.5, > -1/2 and != 0);
        ``jacobi``: ``a``, ``b`` (defaults 5 and 3, the paper's baseline; both > -1).

    Raises
    ------
    ValueError
        Unknown name (the message lists the valid ones), unknown or out-of-range parameter.

    Examples
    --------
    >>> get_family("jacobi").order_one()
    (1.0, 5.0)
    >>> get_family("gegenbauer", alpha=0.0)
    Traceback (most recent call last):
    ...
    ValueError: gegenbauer: alpha must be > -1/2 and != 0, got 0.0
    """
    if isinstance(name, PolynomialFamily):
        if params:
            raise ValueError("get_family(family_object) takes no parameters")
        return name
    if not isinstance(name, str):
        raise ValueError(f"family name must be a string, got {name!r}")
    key = name.strip().lower().replace("-", "_")
    if key not in _DEFAULTS:
        raise ValueError(f"unknown polynomial family {name!r}; valid names: {', '.join(FAMILIES)}")
    defaults = _DEFAULTS[key]
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        allowed = ", ".join(defaults) or "none"
        raise ValueError(f"{key}: unknown parameter(s) {unknown}; allowed: {allowed}")
    prm = {k: _real_param(key, k, params.get(k, v)) for k, v in defaults.items()}
    if key == "laguerre" and not prm["alpha"] > -1:
        raise ValueError(f"laguerre: alpha must be > -1, got {prm['alpha']}")
    if key == "gegenbauer" and not (prm["alpha"] > -0.5 and prm["alpha"] != 0):
        raise ValueError(f"gegenbauer: alpha must be > -1/2 and != 0, got {prm['alpha']}")
    if key == "jacobi":
        for k in ("a", "b"):
            if not prm[k] > -1:
                raise ValueError(f"jacobi: {k} must be > -1, got {prm[k]}")
    return PolynomialFamily(key, prm)
