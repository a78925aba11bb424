r"""The least squares of a fit: one QR of the regressors, dependent columns dropped.

Fit (eq. 6, solved stably; one QR per fit)
    ``[A B]`` minimises :math:`\sum_i \|\Psi(y_i) - A\Psi(x_i) - B u_i\|^2 + \alpha \|[A\,B]\|_F^2`
    over the snapshot pairs inside each trajectory. The regressors
    :math:`M = [\Psi(X)\;U]` (unit-normalised columns, protected observables first) get one
    Householder QR, :math:`M = QR` (``scipy.linalg.qr``); every least-squares problem of the fit
    (after dropping dependent columns, after pruning, with the Tikhonov rows
    :math:`\sqrt{\alpha} I` appended) is then the equivalent small problem
    :math:`\min\|R_S W - Q^\top\Psi(Y)\|`, solved by a second (small) QR and a triangular solve,
    or by ``scipy.linalg.lstsq`` (``gelsy``, rank-revealing) when the inputs themselves are
    dependent on the observables. Never the normal equations. The constant's row is then set to
    exactly :math:`e_0^\top` (``ψ_0(y) = ψ_0(x)`` identically).

Bilinear inputs (``inputs="bilinear"``)
    :math:`z^+ = A z + B u + \sum_i u_i N_i z`: the regressors are
    :math:`M = [\Psi(X)\;U\;u_1\Psi_{\ne 0}(X)\;\dots\;u_r\Psi_{\ne 0}(X)]` (the constant's
    product column is left out: :math:`u_i \cdot 1` is :math:`u_i`, already in ``U``), in the same
    QR; a subset of observables keeps its own product columns, so dropping, pruning and the
    Tikhonov rows work as for the linear fit. ``N[:, :, 0] = 0`` (no product with the constant)
    and the constant's row of ``N`` is pinned to zero.

Dependent observables (see :func:`independent_columns`)
    Trigonometric embeddings make columns of :math:`\Psi(X)` exactly dependent
    (:math:`\cos^2 + \sin^2 = 1` times anything). In the QR above, :math:`|R_{kk}|` is the
    distance of unit column ``k`` to the span of the columns before it; a non-protected
    observable with :math:`|R_{kk}| \le` ``dependency_tol`` (default 1e-6, relative to the
    column's norm) is dropped. The constant and the order-one elements come first and always stay;
    the others are scanned in the graded order of the index set, so that of a dependent group the
    lower-degree members are kept. The dropped multi-indices are in ``dropped_["dependent"]``;
    the fit uses the independent subset only. (A column-pivoted QR would choose by column norm
    instead, and costs a second pass over the samples: measured 2-4x slower than ``geqrf`` at
    d = 331 - 903 on 1110 samples.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

__all__ = [
    "DEFAULT_DEPENDENCY_TOL",
    "RANK_EPS",
    "LinearFit",
    "QRFactorization",
    "bilinear_regressors",
    "independent_columns",
    "pin_constant",
    "solve_on",
    "split_input_matrix",
    "stack_input_matrix",
]

#: Relative tolerance of the dependency test: an observable is dropped when its distance to the
#: span of the observables before it (protected first, then graded order) is at most this
#: fraction of its norm. Exact dependencies (cos² + sin² = 1 times anything) leave 2e-16 - 1e-13;
#: above them comes a continuum (1e-10, 5e-10, 8e-8, 2e-7, ...) of columns that the data make
#: nearly dependent, whose least-squares coefficients are amplified by the inverse residual.
#: Measured (plain fit, trig Legendre/Laguerre p-q bases, (p, q) in {(3, 1.1), (4, 0.7),
#: (4, 0.9), (5, 0.7)}) on the 5 excited training rollouts of ``tests/_pendulum_data.py``
#: (``make_dataset(0)``): tol 1e-10 -> spectral radius 3.5-250, every rollout diverges; 1e-8 ->
#: 1.003-1.036, one basis diverges on 3x rollouts and results change with the BLAS thread count;
#: 1e-6 -> 1.003-1.011, validation ε 0.048-0.054, 3x-rollout ε 0.78-1.03, identical across
#: families and thread counts. On other excitations (``tests/test_edmd.pendulum_data(5)``) 1e-6
#: still lowers the radius (2.5-3.8 -> 1.12-1.31) but the plain fits remain unstable: dropping
#: dependent columns is no stabiliser (use ``stabilize=``). Information below 1e-6 of a column's
#: norm is far below the data's own accuracy (integration error, encoder noise on the rig).
DEFAULT_DEPENDENCY_TOL: float = 1e-6

#: Relative size of R's smallest diagonal below which the fast QR solve falls back to gelsy.
RANK_EPS: float = 1e-13


class QRFactorization:
    r"""One Householder QR of the unit-normalised regressors, reused for every solve of a fit.

    Columns of :math:`M = [\Psi_P(X)\;\Psi_R(X)\;U] \operatorname{diag}(1/\|m_j\|)`, in this
    order: the protected observables (constant and order-one), the others in the index set's
    (graded) order, then the inputs. :math:`M = QR` (``scipy.linalg.qr``, economic). Because
    :math:`|R_{kk}|` is the distance of unit column ``k`` to the span of the columns before it,
    observable ``k`` is *dependent* when :math:`|R_{kk}| \le \text{tol}`: the fit keeps, in
    graded order, every observable that adds a direction of relative size above ``tol`` to the
    ones already kept (lower degrees are preferred over higher ones), and the protected block
    always. A least-squares problem on any subset ``S`` of the columns reduces exactly to the
    small problem :math:`\min \|R_S W - Q^\top Y\|` (``M_S = Q R_S``), so the solve after the
    dependency test, and the refit after pruning, cost no further pass over the samples.
    """

    def __init__(
        self,
        psi_x: np.ndarray,
        u: np.ndarray,
        protected: np.ndarray,
        tol: float,
        bilinear_constant: int | None = None,
    ) -> None:
        self._set_layout(psi_x.shape[1], u.shape[1], protected, bilinear_constant)
        m_mat = self.regressors(psi_x, u)
        norms = np.linalg.norm(m_mat, axis=0)
        self.norms = np.where(norms > 0, norms, 1.0)
        m_mat /= self.norms
        self.q, self.r_fac = scipy.linalg.qr(m_mat, mode="economic", check_finite=False)
        self._set_dependency(protected, tol)
        self._qty_all: np.ndarray | None = None

    @classmethod
    def from_triangular(
        cls,
        r_full: np.ndarray,
        d: int,
        r: int,
        protected: np.ndarray,
        tol: float,
        bilinear_constant: int | None = None,
        layout_only: bool = False,
    ) -> QRFactorization:
        r"""The factorization from the triangular factor of ``[M  Ψ(Y)]`` (not normalised).

        ``r_full`` is ``R`` of a QR of the regressors of :meth:`regressors` followed by the
        ``d`` target columns, as a blocked reduction gives it (rows in any sign): the column
        norms of ``M`` are those of ``R``'s first block, so
        :math:`R \operatorname{diag}(1/\|m_j\|)` is the factor of the unit-normalised
        regressors, and the block to the right of it is :math:`Q^\top \Psi(Y)`. No Q is held.
        ``layout_only``: only the column layout (for :meth:`regressors`), ``r_full`` unused.
        """
        self = cls.__new__(cls)
        self._set_layout(d, r, protected, bilinear_constant)
        if layout_only:  # the column layout alone: regressors() of the blocks to reduce
            return self
        c = self.n_regressors
        if r_full.shape[1] != c + d:
            raise ValueError(f"r_full has {r_full.shape[1]} columns, expected {c + d}")
        r_m = r_full[:c, :c]
        if r_m.shape[0] < c:  # fewer samples than regressors: zero rows complete R
            r_m = np.concatenate([r_m, np.zeros((c - r_m.shape[0], c))])
        norms = np.linalg.norm(r_m, axis=0)
        self.norms = np.where(norms > 0, norms, 1.0)
        self.r_fac = np.triu(r_m) / self.norms
        qty = r_full[:c, c:]
        self._qty_all = (
            np.concatenate([qty, np.zeros((c - qty.shape[0], d))]) if qty.shape[0] < c else qty
        )
        self._set_dependency(protected, tol)
        return self

    def _set_layout(
        self, d: int, r: int, protected: np.ndarray, bilinear_constant: int | None
    ) -> None:
        prot = np.flatnonzero(protected)
        rest = np.flatnonzero(~protected)
        self.d, self.r = d, r
        self.order = np.concatenate([prot, rest])  # column of M -> observable
        self.pos = np.empty(d, dtype=np.int64)  # observable -> column of M
        self.pos[self.order] = np.arange(d)
        # Bilinear products u_i ψ_j (j != constant), after the inputs: the dependency test of
        # the observables (the leading columns) is the same as for the linear fit.
        self.bilinear = bilinear_constant is not None
        self.constant_full = bilinear_constant
        self.bil_obs = np.zeros(0, dtype=np.int64)
        self.bil_pos = np.full(d, -1, dtype=np.int64)  # observable -> column in a product block
        if self.bilinear:
            self.bil_obs = np.array([j for j in self.order if j != bilinear_constant], dtype=int)
            self.bil_pos[self.bil_obs] = np.arange(self.bil_obs.size)
        self.n_regressors = d + r + r * self.bil_obs.size
        self._qty: np.ndarray | None = None
        self._targets: np.ndarray | None = None

    def regressors(self, psi_x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The regressors ``M`` (not normalised) of the samples ``psi_x`` (N, d), ``u`` (N, r)."""
        blocks = [psi_x[:, self.order], u]
        if self.bilinear:
            blocks += [u[:, i : i + 1] * psi_x[:, self.bil_obs] for i in range(self.r)]
        return np.concatenate(blocks, axis=1)

    def _set_dependency(self, protected: np.ndarray, tol: float) -> None:
        d = self.d
        n_prot = int(np.sum(protected))
        diag = np.abs(np.diag(self.r_fac))
        self.residuals = np.zeros(d)
        self.residuals[self.order] = diag[:d]
        keep = np.asarray(protected, dtype=bool).copy()
        keep[self.order[n_prot:]] = diag[n_prot:d] > tol
        self.keep = keep
        self.protected_rank = int(np.sum(diag[:n_prot] > tol))

    def project_targets(self, psi_y: np.ndarray | None, targets: np.ndarray) -> None:
        r"""Store :math:`Q^\top \Psi_T(Y)` for the target observables ``targets`` (sorted);
        ``psi_y`` is None for a factorization :meth:`from_triangular` (it holds them all)."""
        self._targets = targets
        if psi_y is None:
            if self._qty_all is None:
                raise ValueError("psi_y is needed: this factorization holds no targets")
            self._qty = self._qty_all[:, targets]
        else:
            self._qty = self.q.T @ psi_y[:, targets]

    def release_q(self) -> None:
        """Drop the ``(N, d)`` factor Q once the targets are projected (R and QᵀY remain)."""
        self.__dict__.pop("q", None)

    def solve(self, subset: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, N)`` of the least squares on the observables ``subset`` (sorted positions).

        ``N`` has shape ``(r, k, k)`` (zeros for a linear-in-u fit).
        """
        assert self._qty is not None and self._targets is not None
        k = subset.size
        r = self.r
        col_list = [np.sort(self.pos[subset]), self.d + np.arange(r)]
        # Positions in subset of the non-constant observables, in the columns' order of M (so
        # that R_S stays triangular when every column is kept).
        nc = np.zeros(0, dtype=np.int64)
        if self.bilinear:
            nc = np.flatnonzero(subset != self.constant_full)
            cb = self.bil_pos[subset[nc]]
            nc = nc[np.argsort(cb)]
            nb = self.bil_obs.size
            for i in range(r):
                col_list.append(self.d + r + i * nb + np.sort(cb))
        cols = np.concatenate(col_list)
        r_s = self.r_fac[:, cols] * self.norms[cols]  # back to the unnormalised coefficients
        rhs = self._qty[:, np.searchsorted(self._targets, subset)]
        if alpha > 0:
            r_s = np.concatenate([r_s, math.sqrt(alpha) * np.eye(cols.size)], axis=0)
            rhs = np.concatenate([rhs, np.zeros((cols.size, k))], axis=0)
        if alpha == 0 and cols.size == self.r_fac.shape[1]:
            tri = r_s  # every column kept: R_S is already triangular
            rhs2 = rhs
        else:
            q2, tri = scipy.linalg.qr(r_s, mode="economic", check_finite=False)
            rhs2 = q2.T @ rhs
        diag = np.abs(np.diag(tri))
        if diag.size and diag.min() > RANK_EPS * diag.max():
            w = scipy.linalg.solve_triangular(tri, rhs2, check_finite=False)
        else:
            # Inputs (or the protected block) dependent on the rest: rank-revealing solver on
            # the small, equivalent problem.
            w, *_ = scipy.linalg.lstsq(r_s, rhs, lapack_driver="gelsy", check_finite=False)
        # Rows of w follow the columns of M; reorder the observables to the subset's order.
        rows = np.searchsorted(cols[:k], self.pos[subset])
        a = np.ascontiguousarray(w[rows].T)
        b = np.ascontiguousarray(w[k : k + r].T)
        n_mat = np.zeros((r, k, k))
        for i in range(r):
            start = k + r + i * nc.size
            n_mat[i][:, nc] = w[start : start + nc.size].T
        return a, b, n_mat


def independent_columns(
    psi: np.ndarray, protected: np.ndarray, tol: float = DEFAULT_DEPENDENCY_TOL
) -> tuple[np.ndarray, dict[str, Any]]:
    r"""Select numerically independent columns of ``psi``, always keeping the protected ones.

    Parameters
    ----------
    psi : ndarray, shape (N, d)
        Observables at the samples (``N >= d``).
    protected : ndarray of bool, shape (d,)
        Columns kept whatever happens (the constant and the order-one elements).
    tol : float
        Relative tolerance: with :math:`\tilde\psi_k = \psi_k / \|\psi_k\|`, non-protected
        column ``k`` is dropped when :math:`\operatorname{dist}(\tilde\psi_k,
        \operatorname{span}\{\text{protected}, \tilde\psi_j : j < k\}) \le \text{tol}`.

    Returns
    -------
    keep : ndarray of bool, shape (d,)
    info : dict
        ``"protected_rank"`` (numerical rank of the protected block) and ``"residuals"``
        (:math:`|R_{kk}|` of every column, i.e. its relative distance to the columns before it).

    Notes
    -----
    One Householder QR of the unit-normalised columns, protected first, the others in their
    given order (see :class:`QRFactorization`); a column whose :math:`|R_{kk}|` is at most
    ``tol`` is in the span of earlier columns up to ``tol`` and, as every earlier dropped column
    is itself in the span of the kept ones, of the kept ones up to about ``tol``.
    """
    psi = np.asarray(psi, dtype=float)
    fac = QRFactorization(psi, np.zeros((psi.shape[0], 0)), protected, tol)
    return fac.keep, {"protected_rank": fac.protected_rank, "residuals": fac.residuals}


def pin_constant(
    a: np.ndarray, b: np.ndarray, constant_index: int | None, n: np.ndarray | None = None
) -> None:
    """ψ_0(y) = ψ_0(x) identically: set the constant's row (LS gives e_0 up to rounding, or a
    row shrunk by the Tikhonov term, which must not leak into the constant's dynamics)."""
    if constant_index is not None:
        a[constant_index] = 0.0
        a[constant_index, constant_index] = 1.0
        b[constant_index] = 0.0
        if n is not None:
            n[:, constant_index] = 0.0


def bilinear_regressors(psi_x: np.ndarray, u: np.ndarray, constant_index: int) -> np.ndarray:
    """``[U, u_1 Ψ_{≠0}(X), …, u_r Ψ_{≠0}(X)]``, shape ``(N, r + r (d - 1))``: the input
    regressors of a bilinear fit (observables in their order, the constant left out)."""
    nc = np.flatnonzero(np.arange(psi_x.shape[1]) != constant_index)
    return np.concatenate([u] + [u[:, i : i + 1] * psi_x[:, nc] for i in range(u.shape[1])], 1)


def split_input_matrix(
    b_aug: np.ndarray, r: int, constant_index: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(B, N)`` from the coefficients ``(k, r + r (k - 1))`` of :func:`bilinear_regressors`."""
    k = b_aug.shape[0]
    nc = np.flatnonzero(np.arange(k) != constant_index)
    n_mat = np.zeros((r, k, k))
    for i in range(r):
        n_mat[i][:, nc] = b_aug[:, r + i * nc.size : r + (i + 1) * nc.size]
    return np.ascontiguousarray(b_aug[:, :r]), n_mat


def stack_input_matrix(b: np.ndarray, n: np.ndarray, constant_index: int) -> np.ndarray:
    """Inverse of :func:`split_input_matrix`: ``[B, N_1[:, ≠0], …]``."""
    nc = np.flatnonzero(np.arange(b.shape[0]) != constant_index)
    return np.concatenate([b] + [n[i][:, nc] for i in range(n.shape[0])], axis=1)


@dataclass
class LinearFit:
    """``[A B]`` on a subset of the observables.

    Attributes
    ----------
    a, b : ndarray, shapes (k, k) and (k, r)
    n : ndarray, shape (r, k, k)
        Bilinear input matrices (zeros for a linear-in-u fit; None -> zeros).
    kept : ndarray of int, shape (k,)
        Sorted positions of the kept observables in the full index set.
    constant : int
        Row of the constant observable among the kept ones.
    """

    a: np.ndarray
    b: np.ndarray
    kept: np.ndarray
    constant: int
    n: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.n is None:
            k = self.a.shape[0]
            self.n = np.zeros((self.b.shape[1], k, k))


def solve_on(fac: QRFactorization, kept: np.ndarray, constant_full: int, alpha: float) -> LinearFit:
    """The least squares on the observables ``kept``, the constant's row pinned to ``e_0``.

    ``constant_full`` is the constant's position in the full index set.
    """
    const = int(np.searchsorted(kept, constant_full))
    a_mat, b_mat, n_mat = fac.solve(kept, alpha)
    pin_constant(a_mat, b_mat, const, n_mat)
    return LinearFit(a_mat, b_mat, kept, const, n_mat)
