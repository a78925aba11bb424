r"""Affine scaling into a family's domain and tensor-product polynomial bases.

Pipeline (see ``docs/architecture.md``): embedded variables ``e (..., m)`` → scaled variables
``t = scale ⊙ e + offset`` (:class:`AffineScaling`) → observables
:math:`\Psi(t)`, :math:`\psi_\alpha(t) = \prod_{j=1}^m \pi_{\alpha_j}(t_j)` (paper eq. 9,
:class:`PolynomialBasis`).

Scaling choice (the paper is silent; the model stores whatever is applied)
-------------------------------------------------------------------------
``mode="domain"`` (default) maps the training range ``[min, max]`` of every variable affinely onto
a reference interval of the family (:func:`reference_interval`):

* ``[-1, 1]`` for Legendre, Chebyshev T/U, Gegenbauer and Jacobi: their orthogonality interval,
  where :math:`|\pi_k|` stays bounded (``|P_k|, |T_k| <= 1``) and the columns are nearly
  orthogonal under the empirical measure.
* ``[-1, 1]`` for Hermite too, although its weight lives on the whole line: the factors stay
  moderate (``max |H_k|`` on ``[-1, 1]`` is 2, 2, 5.7, 20, 41 for ``k = 1..5``, against 4, 14,
  40, 76, 129 on ``[-2, 2]``), so products of several factors stay bounded and comparable between
  families, and the conditioning is as good as on ``[-2, 2]`` (4-D set above: 1.5e2 vs 1.3e2).
  The z-score (``"standard"``) is the alternative; its range depends on the data's tails.
* ``[0, 4]`` for Laguerre.  Measured condition numbers of the Vandermonde-like matrix (1110
  uniform samples; 1-D degrees 0..5 / 4-D p-q set ``p = 5, q = 1``): ``[0, 1]``: 1.4e6 / 6.2e4;
  ``[-1, 0]``: 1.9e7 / 2.2e6; ``[0, 2]``: 3.6e4 / 2.7e3; ``[0, 4]``: 1.1e3 / 5.0e2.  Low-degree
  Laguerre polynomials oscillate over a few units of :math:`[0, \infty)`, so ``[0, 1]`` makes
  them nearly collinear.  Note the DESIGN pitfall: :math:`L_1 = 1 - t` vanishes at ``t = 1``
  (inside ``[0, 4]``, as inside ``[0, 1]``, where it vanishes at the training maximum); every
  centred order-one element crosses zero likewise (``P_1 = t``), so the paper's relative pruning
  error (eq. 11) needs its robust variant whatever the interval.  Only ``t <= 0`` keeps every
  :math:`L_k` positive (all Laguerre zeros are positive); it costs a 4000× worse conditioning,
  available through ``AffineScaling(interval=(-1, 0))``.

``mode="standard"`` is the z-score ``(e - mean) / std``; ``mode="none"`` is the identity (the
paper's apparent use of raw states).  A variable that is constant on the training data
(``max - min <= 1e-12 · max(1, |min|, |max|)``, or zero ``std``) gets ``scale = 1`` and is moved to
the interval's midpoint (``"domain"``) or to 0 (``"standard"``): no division by zero, and the
recovery stays exact.  New data may leave the reference interval; nothing is clipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_models.bases.embeddings import Embedding
from koopman_models.bases.polynomials import PolynomialFamily, get_family
from koopman_models.checks import is_integer, nonnegative_int_rows
from koopman_models.data import Trajectory

__all__ = [
    "DEFAULT_MAX_BYTES",
    "AffineScaling",
    "LiftedData",
    "PolynomialBasis",
    "lift_training_data",
    "reference_interval",
    "scaled_range",
]

#: Refuse to allocate a result array larger than this many bytes (1 GiB).
DEFAULT_MAX_BYTES = 1 << 30

_MODES = ("domain", "standard", "none")
_CHUNK_ELEMENTS = 1 << 16  # observables x samples per evaluation block (512 KiB of float64)


def reference_interval(family: PolynomialFamily | str) -> tuple[float, float]:
    """Target interval of ``mode="domain"`` scaling for a family (module docstring: why).

    >>> reference_interval("legendre"), reference_interval("laguerre")
    ((-1.0, 1.0), (0.0, 4.0))
    """
    fam = get_family(family)
    return (0.0, 4.0) if fam.name == "laguerre" else (-1.0, 1.0)


def _as_2d(a: np.ndarray, what: str) -> tuple[np.ndarray, tuple[int, ...]]:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        raise ValueError(f"{what} must have at least one dimension (..., m), got a scalar")
    return a.reshape(-1, a.shape[-1]), a.shape[:-1]


class AffineScaling:
    r"""Per-variable affine map :math:`t = \mathrm{scale} \odot e + \mathrm{offset}`.

    Parameters
    ----------
    mode : {"domain", "standard", "none"}
        ``"domain"``: training ``[min, max]`` → ``interval``; ``"standard"``: z-score;
        ``"none"``: identity.  See the module docstring for the choice and the constant-variable
        rule.
    interval : (float, float)
        Target of ``"domain"`` (use :meth:`for_family` for the family's reference interval).

    Attributes
    ----------
    scale_, offset_ : numpy.ndarray, shape (m,)
        Fitted coefficients (units: 1 / unit of ``e`` and dimensionless).

    Examples
    --------
    >>> s = AffineScaling().fit(np.array([[0.0, 10.0], [2.0, 30.0]]))
    >>> s.transform(np.array([1.0, 30.0]))
    array([0., 1.])
    >>> s.inverse(s.transform(np.array([1.0, 30.0])))
    array([ 1., 30.])
    """

    def __init__(self, mode: str = "domain", interval: tuple[float, float] = (-1.0, 1.0)) -> None:
        if mode not in _MODES:
            raise ValueError(f"scaling mode must be one of {_MODES}, got {mode!r}")
        lo, hi = (float(v) for v in interval)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"interval must be finite with lo < hi, got {interval!r}")
        self.mode = mode
        self.interval = (lo, hi)
        self.scale_: np.ndarray | None = None
        self.offset_: np.ndarray | None = None

    @classmethod
    def for_family(cls, family: PolynomialFamily | str, mode: str = "domain") -> AffineScaling:
        """A scaling whose ``"domain"`` target is :func:`reference_interval` of ``family``."""
        return cls(mode=mode, interval=reference_interval(family))

    @property
    def n_features(self) -> int:
        """Number of variables ``m`` seen by :meth:`fit`."""
        self._check_fitted()
        assert self.scale_ is not None
        return int(self.scale_.size)

    def _check_fitted(self) -> None:
        if self.scale_ is None:
            raise RuntimeError("AffineScaling is not fitted; call fit(e) first")

    def fit(self, e: np.ndarray) -> AffineScaling:
        """Fit on training data ``e (..., m)`` (all leading axes are samples)."""
        e2, _ = _as_2d(e, "e")
        if e2.shape[0] == 0:
            raise ValueError("cannot fit a scaling on zero samples")
        bad = ~np.isfinite(e2)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"non-finite value in variable {j} at sample {i}: {e2[i, j]}")
        m = e2.shape[1]
        scale = np.ones(m)
        offset = np.zeros(m)
        if self.mode == "domain":
            lo, hi = self.interval
            vmin, vmax = e2.min(axis=0), e2.max(axis=0)
            span = vmax - vmin
            const = span <= 1e-12 * np.maximum(1.0, np.maximum(np.abs(vmin), np.abs(vmax)))
            scale = np.where(const, 1.0, (hi - lo) / np.where(const, 1.0, span))
            offset = np.where(const, 0.5 * (lo + hi) - vmin, lo - scale * vmin)
        elif self.mode == "standard":
            mean, std = e2.mean(axis=0), e2.std(axis=0)
            const = std <= 1e-12 * np.maximum(1.0, np.abs(mean))
            scale = np.where(const, 1.0, 1.0 / np.where(const, 1.0, std))
            offset = -scale * mean
        self.scale_, self.offset_ = scale, offset
        return self

    def _check_m(self, a: np.ndarray) -> None:
        assert self.scale_ is not None
        if a.shape[-1] != self.scale_.size:
            raise ValueError(
                f"expected {self.scale_.size} variables on the last axis, got {a.shape[-1]}"
            )

    def transform(self, e: np.ndarray) -> np.ndarray:
        """``t = scale_ * e + offset_`` for ``e (..., m)``."""
        self._check_fitted()
        e = np.asarray(e, dtype=np.float64)
        self._check_m(e)
        return e * self.scale_ + self.offset_

    def fit_transform(self, e: np.ndarray) -> np.ndarray:
        """:meth:`fit` then :meth:`transform`."""
        return self.fit(e).transform(e)

    def inverse(self, t: np.ndarray) -> np.ndarray:
        """``e = (t - offset_) / scale_`` (exact inverse of :meth:`transform` up to rounding)."""
        self._check_fitted()
        t = np.asarray(t, dtype=np.float64)
        self._check_m(t)
        return (t - self.offset_) / self.scale_

    def get_config(self) -> dict[str, Any]:
        """JSON-able state (fitted coefficients as lists, or ``None`` before fitting)."""
        return {
            "mode": self.mode,
            "interval": list(self.interval),
            "scale": None if self.scale_ is None else self.scale_.tolist(),
            "offset": None if self.offset_ is None else self.offset_.tolist(),
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> AffineScaling:
        """Inverse of :meth:`get_config` (bit-exact coefficients: floats round-trip via JSON)."""
        obj = cls(mode=config["mode"], interval=tuple(config["interval"]))
        if config.get("scale") is not None:
            scale = np.asarray(config["scale"], dtype=np.float64)
            offset = np.asarray(config["offset"], dtype=np.float64)
            if scale.ndim != 1 or scale.shape != offset.shape:
                raise ValueError("scaling config: scale and offset must be 1-D of equal length")
            obj.scale_, obj.offset_ = scale, offset
        return obj

    def __repr__(self) -> str:
        state = "fitted" if self.scale_ is not None else "unfitted"
        return f"AffineScaling(mode={self.mode!r}, interval={self.interval}, {state})"


class PolynomialBasis:
    r"""Tensor-product observables :math:`\psi_\alpha(t) = \prod_j \pi_{\alpha_j}(t_j)`.

    Parameters
    ----------
    family : PolynomialFamily or str
        The univariate family (a name is passed to :func:`get_family` with its defaults).
    indices : array_like of int, shape (d, m)
        Multi-indices, one row per observable (e.g. from
        :func:`~koopman_models.bases.indices.pq_indices`); rows distinct and non-negative, order
        kept.
    scaling : AffineScaling, optional
        A *fitted* scaling from embedded variables ``e`` to ``t``, used by :meth:`lift` and by
        ``recovery_matrix(to="e")``.  ``__call__`` and :meth:`jacobian` always take ``t``.
    max_bytes : int, default ``DEFAULT_MAX_BYTES`` (1 GiB)
        Evaluation refuses (``ValueError`` naming N, d and the bytes) an output of more bytes.

    Notes
    -----
    Evaluation computes the univariate tables :math:`\pi_0..\pi_K(t_j)` of all variables in one
    recurrence pass, then forms the products by gathering table rows: observables are grouped by
    their number ``s`` of non-constant factors, and each group costs ``s`` vectorized gathers
    (loops over ``s <= m`` only, never over samples or observables).

    Examples
    --------
    >>> from koopman_models.bases.indices import pq_indices
    >>> basis = PolynomialBasis("hermite", pq_indices(2, 3, 0.7))
    >>> basis(np.array([0.5, -1.0]))  # 1, 2x1, 2x2, 4x1²-2, 4x1x2, 4x2²-2
    array([ 1.,  1., -2., -1., -2.,  2.])
    >>> basis.recovery_matrix() @ basis(np.array([0.5, -1.0]))
    array([ 0.5, -1. ])
    """

    def __init__(
        self,
        family: PolynomialFamily | str,
        indices: np.ndarray | Sequence[Sequence[int]],
        scaling: AffineScaling | None = None,
        *,
        max_bytes: int = DEFAULT_MAX_BYTES,
    ) -> None:
        self.family = get_family(family)
        alpha = np.asarray(indices)
        if alpha.ndim != 2 or alpha.shape[0] < 1 or alpha.shape[1] < 1:
            raise ValueError(f"indices must be a (d, m) array with d, m >= 1, got {alpha.shape}")
        alpha = nonnegative_int_rows(alpha)
        alpha.setflags(write=False)
        self._alpha = alpha
        if scaling is not None:
            scaling._check_fitted()
            if scaling.n_features != alpha.shape[1]:
                raise ValueError(
                    f"scaling has {scaling.n_features} variables, indices have {alpha.shape[1]}"
                )
        self.scaling = scaling
        if not is_integer(max_bytes, strict=True) or max_bytes <= 0:
            raise ValueError(f"max_bytes must be a positive integer, got {max_bytes!r}")
        self.max_bytes = int(max_bytes)

        self.max_degrees = alpha.max(axis=0)
        self.max_degrees.setflags(write=False)
        zero = np.flatnonzero(~alpha.any(axis=1))
        self.constant_index = int(zero[0]) if zero.size else -1
        total = alpha.sum(axis=1)
        o1 = np.full(alpha.shape[1], -1, dtype=np.int64)
        for i in np.flatnonzero(total == 1):
            o1[int(np.argmax(alpha[i]))] = i
        o1.setflags(write=False)
        self.order_one_indices = o1
        self._kmax = int(self.max_degrees.max())
        self._groups = self._build_groups()

    def _build_groups(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        r"""Observables grouped by their number ``s`` of non-constant factors.

        For a group: its rows in the basis ``(n_s,)``, the flat rows ``j*(K+1) + alpha_j`` of the
        stacked univariate table for each factor ``(s, n_s)``, and the factors' variables
        ``(s, n_s)``.  Factors :math:`\pi_0 = 1` are skipped, so the work is
        ``nnz(alpha) * N`` rather than ``d * m * N`` (p-q sets with q < 1 are sparse).
        """
        alpha = self._alpha
        nnz = (alpha > 0).sum(axis=1)
        groups = []
        for s in range(1, int(nnz.max()) + 1):
            rows = np.flatnonzero(nnz == s)
            if rows.size == 0:
                continue
            sub = alpha[rows]
            # np.nonzero walks row-major: the s non-zero columns of each row, in order.
            r, c = np.nonzero(sub > 0)
            var = c.reshape(rows.size, s).T
            deg = sub[r, c].reshape(rows.size, s).T
            groups.append((rows, var * (self._kmax + 1) + deg, var))
        return groups

    def _tables(self, t2: np.ndarray, deriv: bool) -> tuple[np.ndarray, np.ndarray]:
        # One recurrence pass for all variables: (K+1, m, N) -> stacked (m*(K+1), N).
        k1 = self._kmax + 1
        val, der = self.family._run(t2.T, self._kmax, deriv)
        val = val.transpose(1, 0, 2).reshape(self.n_variables * k1, -1)
        if deriv:
            der = der.transpose(1, 0, 2).reshape(self.n_variables * k1, -1)
        return val, der

    # -- description ------------------------------------------------------------------------
    @property
    def indices(self) -> np.ndarray:
        """The ``(d, m)`` multi-indices (read-only)."""
        return self._alpha

    @property
    def n_observables(self) -> int:
        """Number of observables ``d``."""
        return int(self._alpha.shape[0])

    @property
    def n_variables(self) -> int:
        """Number of (scaled, embedded) variables ``m``."""
        return int(self._alpha.shape[1])

    @property
    def total_degree(self) -> np.ndarray:
        r"""Total degree :math:`\|\alpha\|_1` of every observable, shape ``(d,)``."""
        return self._alpha.sum(axis=1)

    def order_one_index(self, j: int) -> int:
        """Row of the univariate degree-one element :math:`\\pi_1(t_j)`, or -1 if absent."""
        if not -self.n_variables <= j < self.n_variables:
            raise IndexError(f"variable {j} out of range for m={self.n_variables}")
        return int(self.order_one_indices[j])

    def __repr__(self) -> str:
        return f"PolynomialBasis({self.family.label}, d={self.n_observables}, m={self.n_variables})"

    # -- evaluation -------------------------------------------------------------------------
    def _prepare(self, t: np.ndarray, per_sample: int) -> tuple[np.ndarray, tuple[int, ...]]:
        t2, lead = _as_2d(t, "t")
        if t2.shape[1] != self.n_variables:
            raise ValueError(
                f"expected {self.n_variables} variables on the last axis, got {t2.shape[1]}"
            )
        n, d = t2.shape[0], self.n_observables
        nbytes = n * d * per_sample * 8
        if nbytes > self.max_bytes:
            raise ValueError(
                f"evaluating the basis on N={n} samples with d={d} observables needs "
                f"{nbytes} bytes (x{per_sample}), more than max_bytes={self.max_bytes}"
            )
        return t2, lead

    def __call__(self, t: np.ndarray) -> np.ndarray:
        r"""Observables :math:`\Psi(t)`, shape ``(..., d)``, for scaled variables ``t (..., m)``."""
        t2, lead = self._prepare(t, 1)
        n, d = t2.shape[0], self.n_observables
        # Layout (d, N): gathering rows of the (m*(K+1), N) table copies contiguous rows, and
        # the transposed result is Fortran-ordered, which is what LAPACK least squares wants.
        out = np.empty((d, n))
        if self.constant_index >= 0:
            out[self.constant_index] = 1.0
        if self._groups:
            table, _ = self._tables(t2, deriv=False)
            # Blocks of samples keep the temporaries (~d * chunk * 8 bytes, <= ~0.5 MB) in
            # cache: measured 3-6x faster than whole columns for d >= 400 on 1110 samples.
            chunk = int(np.clip(_CHUNK_ELEMENTS // d, 64, 1024))
            for s0 in range(0, n, chunk):
                tab = table[:, s0 : s0 + chunk]
                for rows, flat, _var in self._groups:
                    prod = tab[flat[0]]
                    for f in flat[1:]:
                        prod *= tab[f]
                    out[rows, s0 : s0 + chunk] = prod
        return out.T.reshape(*lead, d)

    def lift(self, e: np.ndarray) -> np.ndarray:
        """:math:`\\Psi(\\mathrm{scaling}(e))` for embedded variables ``e (..., m)`` (the scaling
        is the identity when none was given)."""
        return self(e if self.scaling is None else self.scaling.transform(e))

    def jacobian(self, t: np.ndarray) -> np.ndarray:
        r"""Derivatives :math:`\partial\psi_\alpha / \partial t_j`, shape ``(..., d, m)``.

        :math:`\partial_j \psi_\alpha = \pi_{\alpha_j}'(t_j) \prod_{i \ne j} \pi_{\alpha_i}(t_i)`,
        zero when :math:`\alpha_j = 0`; only the non-constant factors are multiplied.
        """
        t2, lead = self._prepare(t, self.n_variables + 1)
        n, d, m = t2.shape[0], self.n_observables, self.n_variables
        jac = np.zeros((d, m, n))
        if self._groups:
            val, der = self._tables(t2, deriv=True)
            for rows, flat, var in self._groups:
                s = flat.shape[0]
                for i in range(s):
                    part = der[flat[i]]
                    for k in range(s):
                        if k != i:
                            part *= val[flat[k]]
                    jac[rows, var[i]] = part
        return jac.transpose(2, 0, 1).reshape(*lead, d, m)

    # -- state recovery ---------------------------------------------------------------------
    def recovery_matrix(self, to: str = "t") -> np.ndarray | None:
        r"""Exact linear map from :math:`\Psi` back to the variables, shape ``(m, d)``.

        With :math:`\pi_1(t) = c_0 + c_1 t` (:meth:`PolynomialFamily.order_one`),
        :math:`t_j = (\psi_{e_j} - c_0\,\psi_0) / c_1`, where :math:`\psi_{e_j}` is the order-one
        element of variable ``j`` and :math:`\psi_0 = 1` the constant.  With ``to="e"`` the
        scaling is undone as well, :math:`e_j = (t_j - o_j)/s_j`.  No regression is involved.

        Parameters
        ----------
        to : {"t", "e"}
            Recover the scaled variables ``t`` or the embedded variables ``e`` (needs
            ``scaling``; identical to ``"t"`` when there is none).

        Returns
        -------
        numpy.ndarray of shape (m, d), or None
            ``None`` when an order-one element is absent, or when the constant is needed
            (``c0 != 0`` or a non-zero offset) and absent: then fall back to least squares
            (paper eq. 8).
        """
        if to not in ("t", "e"):
            raise ValueError(f"to must be 't' or 'e', got {to!r}")
        m, d = self.n_variables, self.n_observables
        if (self.order_one_indices < 0).any():
            return None
        c0, c1 = self.family.order_one()
        scale = np.ones(m)
        offset = np.zeros(m)
        if to == "e" and self.scaling is not None:
            assert self.scaling.scale_ is not None and self.scaling.offset_ is not None
            scale, offset = self.scaling.scale_, self.scaling.offset_
        const_coef = (-c0 / c1 - offset) / scale
        if self.constant_index < 0 and np.any(const_coef != 0):
            return None
        rec = np.zeros((m, d))
        rec[np.arange(m), self.order_one_indices] = 1.0 / (c1 * scale)
        if self.constant_index >= 0:
            rec[:, self.constant_index] += const_coef
        return rec

    # -- derived bases ----------------------------------------------------------------------
    def subset(self, keep: np.ndarray | Sequence[int] | Sequence[bool]) -> PolynomialBasis:
        """A new basis with the observables ``keep`` (boolean mask of length ``d`` or integer
        positions, in the given order), same family, scaling and memory cap."""
        keep_arr = np.asarray(keep)
        if keep_arr.dtype == bool:
            if keep_arr.shape != (self.n_observables,):
                raise ValueError(
                    f"boolean mask must have shape ({self.n_observables},), got {keep_arr.shape}"
                )
            rows = self._alpha[keep_arr]
        else:
            if keep_arr.ndim != 1 or keep_arr.dtype.kind not in "iu":
                raise ValueError("keep must be a boolean mask or a 1-D array of integer positions")
            rows = self._alpha[keep_arr]
        return PolynomialBasis(self.family, rows, self.scaling, max_bytes=self.max_bytes)

    def get_config(self) -> dict[str, Any]:
        """JSON-able description (family, indices as nested lists, scaling, memory cap)."""
        return {
            "family": self.family.get_config(),
            "indices": self._alpha.tolist(),
            "scaling": None if self.scaling is None else self.scaling.get_config(),
            "max_bytes": self.max_bytes,
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolynomialBasis:
        """Inverse of :meth:`get_config`."""
        scaling = config.get("scaling")
        return cls(
            PolynomialFamily.from_config(config["family"]),
            np.asarray(config["indices"], dtype=np.int64),
            None if scaling is None else AffineScaling.from_config(scaling),
            max_bytes=int(config.get("max_bytes", DEFAULT_MAX_BYTES)),
        )


# -- Lifting of the training data: embedding, fitted scaling, Ψ of every state once.


@dataclass
class LiftedData:
    """The training data in the lifted coordinates.

    Attributes
    ----------
    states : ndarray, shape (N_all, n)
        Every state of every trajectory, stacked.
    inputs : ndarray, shape (N, r)
        The inputs of the snapshot pairs.
    emb : ndarray, shape (N_all, m)
        Embedded states.
    scaler : AffineScaling
        Fitted on ``emb``.
    basis : PolynomialBasis
        The full basis (before dropping and pruning).
    psi_all : ndarray, shape (N_all, d0)
    psi_x, psi_y : ndarray, shape (N, d0)
        :math:`\\Psi` at the pairs' first and second states.
    embedding : Embedding
        The embedding that gave ``emb``.
    """

    states: np.ndarray
    inputs: np.ndarray
    emb: np.ndarray
    scaler: AffineScaling
    basis: PolynomialBasis
    psi_all: np.ndarray
    psi_x: np.ndarray
    psi_y: np.ndarray
    embedding: Embedding


def lift_training_data(
    trajs: Sequence[Trajectory],
    embedding: Embedding,
    family: PolynomialFamily,
    alpha_set: np.ndarray,
    scaling: str,
) -> LiftedData:
    """Embed, scale (fitted here) and lift every training state; ValueError on non-finite Ψ."""
    states = np.concatenate([t.states for t in trajs], axis=0)
    inputs = np.concatenate([t.inputs for t in trajs], axis=0)
    starts = np.cumsum([0] + [t.n_steps + 1 for t in trajs[:-1]])
    x_rows = np.concatenate([s + np.arange(t.n_steps) for s, t in zip(starts, trajs, strict=True)])
    emb = embedding.transform(states)
    if not np.all(np.isfinite(emb)):
        raise ValueError("the embedding produced non-finite values on the training states")
    scaler = AffineScaling.for_family(family, mode=scaling).fit(emb)
    t_all = scaler.transform(emb)
    full_basis = PolynomialBasis(family, alpha_set, scaler)
    with np.errstate(over="ignore", invalid="ignore"):  # checked just below
        psi_all = full_basis(t_all)
    if not np.all(np.isfinite(psi_all)):
        raise ValueError(
            "the basis produced non-finite values on the training data (overflow of a "
            "high-degree polynomial?); use a scaling or a smaller p"
        )
    return LiftedData(
        states=states,
        inputs=inputs,
        emb=emb,
        scaler=scaler,
        basis=full_basis,
        psi_all=psi_all,
        psi_x=psi_all[x_rows],
        psi_y=psi_all[x_rows + 1],
        embedding=embedding,
    )


def scaled_range(scaler: AffineScaling, emb: np.ndarray) -> np.ndarray:
    """``(2, m)`` interval of the scaled variables: the scaling's target interval in ``"domain"``
    mode (every training value lies in it), the training range of ``t`` in the other modes."""
    m = emb.shape[1]
    if scaler.mode == "domain":
        lo, hi = scaler.interval
        return np.array([np.full(m, lo), np.full(m, hi)])
    t = scaler.transform(emb)
    return np.array([t.min(axis=0), t.max(axis=0)])
