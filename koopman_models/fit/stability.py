r"""Spectrum of a lifted model without its constant mode, and stabilised fits.

Constant mode
-------------
When the basis holds the constant ``ψ_c = 1`` the fitted ``A`` has the row ``e_c^T``
(``1 = A_c Ψ(x) + B_c u`` holds exactly), so with the constant first

.. math:: A = \begin{pmatrix} 1 & 0^\top \\ a & A_r \end{pmatrix}, \qquad
          \operatorname{spec}(A) = \{1\} \cup \operatorname{spec}(A_r)

(block lower triangular). The eigenvalue 1 is the constant itself, not a dynamic mode; the
rollout ``z_{k+1} = A z_k + B u_k`` is bounded for bounded inputs iff ``A_r`` is (``a`` acts as a
constant input). :func:`eigenvalues` returns ``spec(A_r)``.

Why stabilise
-------------
With trigonometric embeddings the columns of ``Ψ(X)`` are (nearly) dependent; the least-squares
``A`` is then unconstrained along directions the data barely excite, and gets spurious modes of
modulus 1.02-1.2 (measured on excited cart-pendulum data, trig Legendre p-q bases with p ≥ 3).
One-step errors stay tiny, but a 10× longer open-loop rollout reaches 1e20-1e180.

Recommended: :func:`stable_fit` (data-aware)
--------------------------------------------
1. *Whitening.* Without the constant, centre ``Z = Ψ(X) - μ`` and take its thin SVD
   ``Z = U S V^T``; keep the ``k`` directions with ``s_i > rtol · s_1`` and use the coordinates
   ``w = D (z - μ)``, ``D = \sqrt N S_k^{-1} V_k^T``, ``z ≈ μ + E w``, ``E = V_k S_k / \sqrt N``.
   In them the training data are orthonormal, ``W_X^T W_X / N = I``, so a change ``ΔÃ`` of the
   dynamics changes the one-step predictions on the training data by exactly
   ``\|W_X ΔÃ^T\|_F / \sqrt N = \|ΔÃ\|_F`` (RMS). Dropping the ``s_i ≤ rtol · s_1`` directions is a
   truncated-SVD regularisation of the exactly dependent trig directions.
2. *Least squares* ``w^+ ≈ Ã w + c + \tilde B u`` (``c``, ``\tilde B`` eliminated exactly, optional
   ridge ``alpha \|Ã\|_F^2``). Without truncation this is the plain least-squares fit in other
   coordinates; if ``ρ(Ã) ≤ max_radius`` it is returned unchanged.
3. *Projection*, ``method=``

   ``"clip"`` (default)
       Real Schur form ``Ã = Q T Q^T`` (``Q`` orthogonal, so perfectly conditioned, unlike an
       eigenvector basis); every 1×1 block with ``|λ| > max_radius`` is set to
       ``sign(λ) r_c`` and every 2×2 block (complex pair) is scaled by ``r_c / |λ|``, with
       ``r_c = max_radius (1 - margin)``. Blocks inside the disk are not touched. Because
       ``Q`` is orthogonal in the whitened metric, the change of the one-step predictions equals
       the change of the diagonal blocks. The margin keeps a repaired mode strictly inside the
       disk: a mode placed exactly on the circle, with the strongly non-normal ``T`` these fits
       have, still grows polynomially (measured: 10× error 283 at ``margin = 0`` vs 45 at 1e-3
       for p = 3, q = 1.3). Rounding of ``Q T' Q^T`` can leave computed eigenvalues of a strongly
       non-normal ``T`` outside the disk: the clip is repeated with margins ×4, ×16, ×64
       (:data:`CLIP_PASSES` passes), then falls back to ``"norm"``.
   ``"norm"``
       The convex problem ``min f(Ã)`` s.t. ``\|Ã\|_2 ≤ max_radius`` (spectral norm in the
       whitened coordinates), by FISTA with step ``1/λ_max(H)`` and the exact projection
       (singular values clipped). A certificate: ``\|Ã^j\|_2 ≤ 1`` for all ``j``, so
       ``\|A_r^j\|_2 ≤ κ(S_k)`` and no transient growth in the data metric. Conservative: it also
       damps the true lightly damped modes (validation error about 2.5× that of ``"clip"``).
4. ``c`` and ``\tilde B`` are refitted by least squares for the final ``Ã`` (this does not touch
   the spectrum), and the model is mapped back: ``A_r = E Ã D``, ``a = μ + E c - A_r μ``,
   ``B_r = E \tilde B``; the constant's row is ``e_c^T``. ``spec(A_r) = spec(Ã) ∪ \{0\}``
   (``D E = I_k``).

Measured on excited pendulum data (``docs/benchmarks.md``, "Stable fits"): ``"clip"`` keeps
validation ε within 0.7-1.4× of the plain least squares and bounds the 10× rollouts that the
plain fits lose (10× max 0.24-0.76 against up to 5.6e15); ``"norm"`` is certified but 10× less
accurate. In ``PQEDMD.fit`` (``stabilize="clip" | "norm" | "whiten"``) :func:`stable_fit`
replaces the plain least squares of the kept observables (the stabilisation step,
:func:`stabilized`); it returns the full ``(A, B)``, constant row ``e_c^T``, ``B[c] = 0``.

:func:`stabilize` is the data-free fallback (Schur clipping of ``A_r`` in the model's own
coordinates); without the whitened metric it can wreck accuracy (validation ε 8.5e3 for
p = 3, q = 0.9), so prefer :func:`stable_fit`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from koopman_models.checks import as_2d, check_choice
from koopman_models.fit.least_squares import LinearFit, bilinear_regressors, split_input_matrix
from koopman_models.params import RENAMED_STABILIZE, STABLE_FIT_METHODS

__all__ = [
    "METHODS",
    "ReducedRows",
    "WhitenedSnapshots",
    "eigenvalues",
    "schur_clip",
    "spectral_radius",
    "stabilize",
    "stabilized",
    "stable_fit",
    "stable_fit_soc",
    "whiten_snapshots",
]

#: Deviation of the constant's row from ``e_c^T`` above which the block-triangular argument is
#: not used (e.g. after a Tikhonov fit that did not pin the row).
CONSTANT_ROW_TOL: float = 1e-8

#: Schur-clipping passes of ``stable_fit(method="clip")`` before the fallback to ``"norm"``.
CLIP_PASSES: int = 4

#: Methods of :func:`stable_fit` (``"whiten"``: the whitened least squares, no projection).
METHODS: tuple[str, ...] = ("clip", "norm", "whiten")


# ----------------------------------------------------------------------------------------------
# spectrum
# ----------------------------------------------------------------------------------------------


def _check_square(A: ArrayLike) -> NDArray[np.float64]:
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError("A has non-finite entries")
    return A


def _split_constant(A: NDArray, constant_index: int | None) -> tuple[NDArray, NDArray, bool]:
    """``(A_r, keep, exact)``: ``A`` without the constant's row/column, and whether row = e_c."""
    d = A.shape[0]
    keep = np.ones(d, dtype=bool)
    if constant_index is None:
        return A, keep, True
    c = int(constant_index)
    if not -d <= c < d:
        raise ValueError(f"constant_index {constant_index} out of range for a {d}×{d} matrix")
    c %= d
    e = np.zeros(d)
    e[c] = 1.0
    exact = bool(np.max(np.abs(A[c] - e)) <= CONSTANT_ROW_TOL)
    keep[c] = False
    return A[np.ix_(keep, keep)], keep, exact


def eigenvalues(A: ArrayLike, constant_index: int | None = 0) -> NDArray[np.complex128]:
    r"""Eigenvalues of ``A`` without the constant observable's mode.

    Parameters
    ----------
    A : array_like, shape (d, d)
    constant_index : int or None, default 0
        Position of the constant observable; ``None`` returns the whole spectrum.

    Returns
    -------
    numpy.ndarray of complex, shape (d - 1,) (``(d,)`` with ``constant_index=None``)
        :math:`\operatorname{spec}(A_r)`, ``A_r`` being ``A`` without the constant's row and
        column (see the module docstring), sorted by decreasing modulus. If the constant's row is
        not ``e_c^T`` (to :data:`CONSTANT_ROW_TOL`) the block argument does not hold: the whole
        spectrum is computed and the eigenvalue closest to 1 is removed instead.
    """
    A = _check_square(A)
    if A.shape[0] == 0:
        return np.zeros(0, dtype=complex)
    Ar, _, exact = _split_constant(A, constant_index)
    if exact:
        lam = np.linalg.eigvals(Ar) if Ar.size else np.zeros(0, dtype=complex)
    else:
        lam = np.linalg.eigvals(A)
        lam = np.delete(lam, int(np.argmin(np.abs(lam - 1.0))))
    lam = np.asarray(lam, dtype=complex)
    return lam[np.argsort(-np.abs(lam), kind="stable")]


def spectral_radius(A: ArrayLike, constant_index: int | None = 0) -> float:
    r"""Spectral radius without the constant mode, :math:`\rho(A_r) = \max_i |λ_i(A_r)|`.

    Returns 0 when nothing is left (a basis of the constant only).
    """
    lam = eigenvalues(A, constant_index)
    return float(np.max(np.abs(lam))) if lam.size else 0.0


# ----------------------------------------------------------------------------------------------
# projections
# ----------------------------------------------------------------------------------------------


def schur_clip(M: ArrayLike, radius: float) -> NDArray[np.float64]:
    r"""Move the eigenvalues of ``M`` outside ``|λ| ≤ radius`` onto the circle ``|λ| = radius``.

    Real Schur form :math:`M = Q T Q^\top`; a 1×1 block ``λ`` with ``|λ| > radius`` becomes
    ``sign(λ) radius``, a 2×2 block (complex pair ``|λ|``) is multiplied by ``radius / |λ|``;
    :math:`Q T' Q^\top` is returned. The other blocks and the strictly upper part are kept, so the
    Frobenius change equals that of the modified diagonal blocks.
    """
    M = np.asarray(M, dtype=float)
    if M.size == 0:
        return M.copy()
    T, Q = scipy.linalg.schur(M, output="real")
    T = T.copy()
    n = T.shape[0]
    i = 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            # complex pair of a standardised 2×2 block: |λ|² = det
            blk = T[i : i + 2, i : i + 2]
            mod = float(np.sqrt(abs(blk[0, 0] * blk[1, 1] - blk[0, 1] * blk[1, 0])))
            if mod > radius:
                T[i : i + 2, i : i + 2] *= radius / mod
            i += 2
        else:
            if abs(T[i, i]) > radius:
                T[i, i] = np.copysign(radius, T[i, i])
            i += 1
    return Q @ T @ Q.T


def _project_norm_ball(X: NDArray, radius: float) -> NDArray:
    u, s, vt = np.linalg.svd(X, full_matrices=False)
    return (u * np.minimum(s, radius)) @ vt


def _norm_constrained(
    H: NDArray, M: NDArray, start: NDArray, radius: float, max_iter: int, tol: float
) -> tuple[NDArray, int]:
    r"""FISTA for :math:`\min_X \tfrac12 \mathrm{tr}(X H X^\top) - \mathrm{tr}(M X^\top)`.

    Subject to :math:`\|X\|_2 \le` ``radius``; returns ``(X, iterations)``.
    """
    lip = float(np.max(np.linalg.eigvalsh(H)))
    lip = lip if lip > 0 else 1.0
    x = _project_norm_ball(start, radius)
    y = x.copy()
    t = 1.0
    it = 0
    while it < max_iter:
        it += 1
        x_new = _project_norm_ball(y - (y @ H - M) / lip, radius)
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = x_new + ((t - 1.0) / t_new) * (x_new - x)
        step = np.linalg.norm(x_new - x)
        x, t = x_new, t_new
        if step <= tol * max(1.0, np.linalg.norm(x)):
            break
    return x, it


# ----------------------------------------------------------------------------------------------
# fits
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReducedRows:
    r"""Snapshot pairs given by the rows of :math:`Q^\top[\Psi(X)\;U\;\Psi(Y)]` instead of
    the samples (``Q`` an orthonormal basis of the data's columns, e.g. from the triangular
    factor of a blocked fit, :mod:`koopman_models.fit.blocked`).

    Every step of :func:`stable_fit` and :func:`stable_fit_soc` depends on the data through
    inner products of their columns only (the SVD's singular values and right vectors, the
    projections, the least squares), which ``Q^\top`` keeps; what it loses is the sample
    count ``N`` (the ``1/N`` of the whitening and the cost) and the column of ones (centring,
    the affine term), given here.

    Attributes
    ----------
    n_samples : int
        Number ``N`` of snapshot pairs.
    ones : ndarray, shape (rows,)
        :math:`Q^\top \mathbf 1` (the constant observable's reduced column, as ``ψ_c = 1``).
    """

    n_samples: int
    ones: NDArray[np.float64]


@dataclass(frozen=True)
class WhitenedSnapshots:
    """Snapshot pairs in the whitened coordinates of :func:`stable_fit` (module docstring, step 1).

    On the non-constant observables ``z`` (columns ``keep``), centred on their mean ``mu`` (zero
    without a constant): ``w = D (z - μ)``, ``z = μ + E w`` (``D E = I_k``). ``g`` holds the
    regressors of the affine part and ``B`` (a column of ones with a constant, then the inputs),
    ``basis_g`` an orthonormal basis of their span (None when ``g`` has no column).
    """

    n: int
    d: int
    r: int
    k: int
    keep: NDArray[np.bool_]
    constant_column: int | None
    mu: NDArray[np.float64]
    g: NDArray[np.float64]
    basis_g: NDArray[np.float64] | None
    dmat: NDArray[np.float64]
    emat: NDArray[np.float64]
    wx: NDArray[np.float64]
    wy: NDArray[np.float64]

    def project(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """``w`` with its component in ``span(g)`` removed (eliminates ``c`` and ``B̃``)."""
        if self.basis_g is None:
            return w
        return w - self.basis_g @ (self.basis_g.T @ w)

    def lifted_matrices(
        self, a_t: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Full ``(A, B)`` for the whitened dynamics ``a_t`` (step 4: ``c``, ``B̃`` refitted)."""
        d, r, keep, c_idx = self.d, self.r, self.keep, self.constant_column
        mu, emat = self.mu, self.emat
        resid = self.wy - self.wx @ a_t.T
        if self.g.shape[1]:
            cb, *_ = scipy.linalg.lstsq(self.g, resid, check_finite=False)
        else:
            cb = np.zeros((0, self.k))
        A = np.zeros((d, d))
        B = np.zeros((d, r))
        a_r = emat @ a_t @ self.dmat
        idx = np.flatnonzero(keep)
        A[np.ix_(idx, idx)] = a_r
        if c_idx is not None:
            c_vec, b_t = cb[0], cb[1:].T
            A[idx, c_idx] = mu + emat @ c_vec - a_r @ mu
            A[c_idx, c_idx] = 1.0
        else:
            b_t = cb.T
        B[idx] = emat @ b_t
        return A, B


def whiten_snapshots(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    uu: NDArray[np.float64],
    constant_index: int | None,
    rtol: float,
    reduced: ReducedRows | None = None,
) -> WhitenedSnapshots:
    """Whiten checked snapshot pairs ``px``, ``py`` (N, d) with inputs ``uu`` (N, r).

    The truncated SVD keeps the singular directions with ``s_i > rtol · s_1``;
    ``constant_index`` as in :func:`stable_fit`. ``reduced``: the rows are not samples but
    :math:`Q^\top` of them (:class:`ReducedRows`).
    """
    d = px.shape[1]
    n = px.shape[0] if reduced is None else reduced.n_samples
    keep = np.ones(d, dtype=bool)
    c_idx = None
    if constant_index is not None:
        c_idx = int(constant_index) % d
        keep[c_idx] = False
    zx, zy = px[:, keep], py[:, keep]
    if constant_index is not None:
        # Centring needs the column sums 1ᵀZ: with reduced rows, (Qᵀ1)ᵀ(QᵀZ).
        ones = np.ones(n) if reduced is None else reduced.ones
        mu = zx.mean(axis=0) if reduced is None else ones @ zx / n
        g = np.concatenate([ones[:, None], uu], axis=1)
        x0, y0 = zx - ones[:, None] * mu, zy - ones[:, None] * mu
    else:
        mu = np.zeros(zx.shape[1])
        g = uu
        x0, y0 = zx, zy

    # Orthonormal coordinates of the training data (truncated SVD).
    if x0.shape[1]:
        _, s, vt = np.linalg.svd(x0, full_matrices=False)
        k = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    else:
        s, vt, k = np.zeros(0), np.zeros((0, 0)), 0
    vk, sk = vt[:k].T, s[:k]
    dmat = (np.sqrt(n) / sk)[:, None] * vk.T  # (k, d') : w = D (z - μ)
    emat = vk * (sk / np.sqrt(n))[None, :]  # (d', k) : z = μ + E w
    basis_g = None
    if g.shape[1]:
        qg, rg = np.linalg.qr(g)
        basis_g = qg[:, np.abs(np.diag(rg)) > 1e-12 * max(1.0, np.abs(rg).max())]
    return WhitenedSnapshots(
        n=n, d=d, r=uu.shape[1], k=k, keep=keep, constant_column=c_idx, mu=mu, g=g,
        basis_g=basis_g, dmat=dmat, emat=emat, wx=x0 @ dmat.T, wy=y0 @ dmat.T,
    )  # fmt: skip


def stable_fit(
    psi_x: ArrayLike,
    psi_y: ArrayLike,
    u: ArrayLike | None,
    *,
    method: str = "clip",
    max_radius: float = 1.0,
    margin: float = 1e-3,
    alpha: float = 0.0,
    constant_index: int | None = 0,
    rtol: float = 1e-8,
    max_iter: int = 500,
    tol: float = 1e-8,
    return_info: bool = False,
    reduced: ReducedRows | None = None,
) -> Any:
    r"""Least-squares EDMD fit ``Ψ(y) ≈ A Ψ(x) + B u`` with ``ρ(A_r) ≤ max_radius``.

    See the module docstring for the method (whitening, least squares, Schur clipping or
    spectral-norm constraint, refit of the affine part and ``B``).

    Parameters
    ----------
    psi_x, psi_y : array_like, shape (N, d)
        Observables at the snapshot pairs (samples as rows).
    u : array_like, shape (N, r), or None
        Inputs; ``None`` for an autonomous model (then ``B`` is ``None``).
    method : {"clip", "norm", "whiten"}, default "clip"
        ``"clip"``: real-Schur clipping of the unstable modes in the whitened coordinates;
        ``"norm"``: spectral-norm-constrained least squares (certified, conservative);
        ``"whiten"``: only the whitened, truncated least squares (no stability guarantee);
        ``"none"`` is its old name (DeprecationWarning).
    max_radius : float, default 1.0
        Bound on the spectral radius without the constant mode.
    margin : float, default 1e-3
        ``"clip"`` puts repaired modes at modulus ``max_radius (1 - margin)``.
    alpha : float, default 0.0
        Ridge :math:`\alpha \|Ã\|_F^2` on the whitened dynamics (``H → H + α I``).
    constant_index : int or None, default 0
        Column of the constant observable (its row of ``A`` is set to ``e_c^T``; its column holds
        the affine term). ``None``: no constant, no centring, no affine term.
    rtol : float, default 1e-8
        Whitening keeps the singular directions with ``s_i > rtol · s_1``.
    max_iter, tol : int, float
        FISTA iterations and relative step tolerance (``"norm"``).
    return_info : bool, default False
        Also return a dict of diagnostics (``rank``, ``radius_lstsq``, ``radius``, ``method``,
        ``iterations``, ``changed``).
    reduced : ReducedRows, optional
        The rows of ``psi_x``, ``psi_y``, ``u`` are the reduced rows of :class:`ReducedRows`
        (the same minimiser as the samples they reduce).

    Returns
    -------
    A : numpy.ndarray, shape (d, d)
    B : numpy.ndarray, shape (d, r), or None
    info : dict
        Only with ``return_info=True``.

    Raises
    ------
    ValueError
        Unknown method, inconsistent shapes, non-finite data, ``max_radius <= 0``.
    """
    method = RENAMED_STABILIZE.get(method, method) if isinstance(method, str) else method
    check_choice(method, METHODS, "stabilisation method")
    if not max_radius > 0:
        raise ValueError(f"max_radius must be > 0, got {max_radius}")
    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    px = as_2d(psi_x, "psi_x", finite=True)
    py = as_2d(psi_y, "psi_y", finite=True)
    rows, d = px.shape
    if py.shape != (rows, d):
        raise ValueError(f"psi_y has shape {py.shape}, expected {(rows, d)} like psi_x")
    uu = np.zeros((rows, 0)) if u is None else as_2d(u, "u", finite=True)
    if uu.shape[0] != rows:
        raise ValueError(f"u has {uu.shape[0]} rows, psi_x has {rows}")
    n = rows if reduced is None else int(reduced.n_samples)
    if n < 2:
        raise ValueError("stable_fit needs at least 2 snapshot pairs")

    ws = whiten_snapshots(px, py, uu, constant_index, rtol, reduced)
    k, wx, wy = ws.k, ws.wx, ws.wy
    # Eliminate c and B~: project off span(g).
    pwx = ws.project(wx)
    h = pwx.T @ pwx / n + alpha * np.eye(k)
    m = wy.T @ pwx / n
    a_t = scipy.linalg.solve(h, m.T, assume_a="sym").T if k else np.zeros((0, 0))

    def rho(mat: NDArray) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(mat)))) if mat.size else 0.0

    rho_ls = rho(a_t)
    info: dict[str, Any] = {
        "rank": k,
        "radius_lstsq": rho_ls,
        "method": method,
        "iterations": 0,
        "changed": False,
    }
    used = method
    if method != "whiten" and rho_ls > max_radius:
        info["changed"] = True
        if method == "clip":
            cand, ok = a_t, False
            for j in range(CLIP_PASSES):
                # A re-clip with a 4× larger margin each pass: rounding of the reconstruction
                # Q T' Q^T moves the computed eigenvalues of a strongly non-normal T outwards.
                cand = schur_clip(cand, max_radius * (1.0 - min(margin * 4.0**j, 0.5)))
                radius_now = rho(cand)
                if radius_now <= max_radius:
                    ok = True
                    break
            info["clip_passes"] = j + 1
            if ok:
                a_t = cand
            else:  # still outside: use the certified route
                used = "norm"
        if used == "norm":
            a_t, info["iterations"] = _norm_constrained(h, m, a_t, max_radius, max_iter, tol)
    info["method"] = used

    A, B = ws.lifted_matrices(a_t)
    if not info["changed"] or method == "whiten":
        info["radius"] = rho_ls
    elif used == "clip":
        info["radius"] = radius_now
    else:
        info["radius"] = rho(a_t)
    out_b = B if u is not None else None
    if return_info:
        return A, out_b, info
    return A, out_b


def stabilize(
    A: ArrayLike,
    B: ArrayLike | None = None,
    *,
    method: str = "clip",
    max_radius: float = 1.0,
    margin: float = 1e-3,
    constant_index: int | None = 0,
) -> NDArray[np.float64]:
    r"""Data-free stabilisation: clip the unstable modes of ``A_r`` (real Schur form).

    Parameters
    ----------
    A : array_like, shape (d, d)
    B : array_like, optional
        Unused (kept for a uniform call; the input matrix does not affect stability).
    method : {"clip", "reflect"}, default "clip"
        ``"clip"``: modes with ``|λ| > max_radius`` are put at modulus ``max_radius (1 - margin)``
        (:func:`schur_clip`); ``"reflect"``: at modulus ``max_radius² / |λ|`` (mirror image in the
        circle, so a strongly unstable mode becomes strongly damped), capped by the same margin.
    max_radius, margin : float
    constant_index : int or None, default 0
        The constant's row and column are left alone (see :func:`eigenvalues`).

    Returns
    -------
    numpy.ndarray, shape (d, d)
        ``A`` with ``ρ(A_r) ≤ max_radius`` (unchanged when already so).

    Notes
    -----
    The Schur basis is orthogonal in the model's own coordinates, which for ill-conditioned bases
    are far from the data metric: prefer :func:`stable_fit`, which clips in whitened coordinates.
    """
    del B
    if method not in ("clip", "reflect"):
        raise ValueError(f"unknown method {method!r} for stabilize; choose 'clip' or 'reflect'")
    A = _check_square(A).copy()
    Ar, keep, _ = _split_constant(A, constant_index)
    if spectral_radius(A, constant_index) <= max_radius:
        return A
    target = max_radius * (1.0 - margin)
    if method == "clip":
        new = schur_clip(Ar, target)
    else:
        T, Q = scipy.linalg.schur(Ar, output="real")
        T = T.copy()
        n = T.shape[0]
        i = 0
        while i < n:
            size = 2 if i + 1 < n and T[i + 1, i] != 0.0 else 1
            blk = T[i : i + size, i : i + size]
            mod = float(np.max(np.abs(np.linalg.eigvals(blk))))
            if mod > max_radius:
                T[i : i + size, i : i + size] *= min(max_radius**2 / mod, target) / mod
            i += size
        new = Q @ T @ Q.T
    A[np.ix_(keep, keep)] = new
    return A


# -- Stable least-squares fit by the SOC parameterisation.


def _project_contraction(m: np.ndarray, radius: float) -> np.ndarray:
    """Nearest matrix (Frobenius) with spectral norm ≤ ``radius``: clip the singular values."""
    u, s, vt = np.linalg.svd(m)
    return (u * np.minimum(s, radius)) @ vt


def _lyapunov_similarity(a: np.ndarray) -> np.ndarray:
    """``S`` with ``‖S A S⁻¹‖₂ < 1`` for ``ρ(A) < 1``: ``S = P^{1/2}``, ``P = Aᵀ P A + I``."""
    p = scipy.linalg.solve_discrete_lyapunov(a.T, np.eye(a.shape[0]))
    p = 0.5 * (p + p.T)
    w, v = np.linalg.eigh(p)
    if not np.all(np.isfinite(w)) or w.min() <= 0:
        return np.eye(a.shape[0])
    return (v * np.sqrt(w)) @ v.T


def _projected_gradient(
    value_grad: Callable[..., Any],
    s_mat: np.ndarray,
    m_mat: np.ndarray,
    h_norm: float,
    max_radius: float,
    max_iter: int,
    tol: float,
) -> tuple[float, float, np.ndarray, np.ndarray, int]:
    """Projected gradient with backtracking on ``(S, M)``, ``‖M‖ ≤ max_radius`` kept by
    projection; the first step is ``1 / ‖H‖``. Returns ``(f_start, f, M, Ã, iterations)``."""
    f_val, *_, g_m, g_s, a_cur = value_grad(s_mat, m_mat)
    f_start = f_val
    step = 1.0 / max(h_norm, 1e-12)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (reported in info)
        accepted = False
        for _ in range(30):  # backtracking on the projected step
            s_new = s_mat - step * g_s
            m_new = _project_contraction(m_mat - step * g_m, max_radius)
            try:
                f_new, _, _, gm_new, gs_new, a_new = value_grad(s_new, m_new)
            except np.linalg.LinAlgError:
                step *= 0.5
                continue
            dm, ds = m_new - m_mat, s_new - s_mat
            lin = float(np.sum(g_m * dm) + np.sum(g_s * ds))
            quad = (np.sum(dm**2) + np.sum(ds**2)) / (2.0 * step)
            if np.isfinite(f_new) and f_new <= f_val + lin + quad:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            break
        done = f_val - f_new <= tol * max(abs(f_val), 1e-300)
        s_mat, m_mat, f_val, g_m, g_s, a_cur = s_new, m_new, f_new, gm_new, gs_new, a_new
        step *= 1.5
        if done:
            break
    return f_start, f_val, m_mat, a_cur, it


def stable_fit_soc(
    psi_x: Any,
    psi_y: Any,
    u: Any,
    *,
    constant_index: int | None = 0,
    max_radius: float = 1.0,
    alpha: float = 0.0,
    rtol: float = 1e-8,
    max_iter: int = 300,
    tol: float = 1e-9,
    reduced: ReducedRows | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    r"""Least-squares EDMD fit ``Ψ(y) ≈ A Ψ(x) + B u`` with ``ρ(A_r) ≤ max_radius`` (SOC).

    Parameters
    ----------
    psi_x, psi_y : array_like, shape (N, d)
        Observables at the snapshot pairs.
    u : array_like, shape (N, r)
        Inputs.
    constant_index : int or None
        Column of the constant observable (excluded from the bound; its row is ``e_c``).
    max_radius : float
        Bound on ``‖M‖₂``, hence on the spectral radius (constant mode excluded).
    alpha : float
        Ridge ``α ‖Ã‖_F²`` on the whitened dynamics.
    rtol : float
        Whitening truncation (as :func:`koopman_models.fit.stability.stable_fit`).
    max_iter, tol : int, float
        Projected-gradient stopping rule.
    reduced : ReducedRows, optional
        The rows are reduced rows, as in :func:`stable_fit`.

    Returns
    -------
    A : ndarray (d, d), B : ndarray (d, r), info : dict
        ``info``: ``"radius"`` (ρ without the constant mode), ``"radius_lstsq"``,
        ``"residual_init"``, ``"residual"`` (the whitened cost at the start and the end),
        ``"iterations"``, ``"init"`` ("lstsq" or "clip"), ``"time"`` (s), ``"method": "soc"``.
    """
    t0 = time.perf_counter()
    if not max_radius > 0:
        raise ValueError(f"max_radius must be > 0, got {max_radius}")
    px = as_2d(psi_x, "psi_x", finite=True)
    py = as_2d(psi_y, "psi_y", finite=True)
    uu = as_2d(u, "u", finite=True)
    rows, d = px.shape
    if py.shape != (rows, d) or uu.shape[0] != rows:
        raise ValueError(f"psi_x {px.shape}, psi_y {py.shape} and u {uu.shape} do not match")
    n = rows if reduced is None else int(reduced.n_samples)
    # Initial stable solution (also the whitening, the projection and the refit rule).
    a_init, _, init_info = stable_fit(
        px, py, uu, method="clip", max_radius=max_radius, alpha=alpha,
        constant_index=constant_index, rtol=rtol, return_info=True, reduced=reduced,
    )  # fmt: skip

    ws = whiten_snapshots(px, py, uu, constant_index, rtol, reduced)
    k, keep, dmat, emat = ws.k, ws.keep, ws.dmat, ws.emat
    pwx, pwy = ws.project(ws.wx), ws.project(ws.wy)
    h = pwx.T @ pwx / n + alpha * np.eye(k)
    m_cross = pwy.T @ pwx / n
    const = float(np.sum(pwy**2) / n)

    def cost(a_t: np.ndarray) -> float:  # (1/N)‖P(W_y - Ã W_x)‖² + α‖Ã‖², up to nothing
        return const - 2.0 * float(np.sum(m_cross * a_t)) + float(np.sum((a_t @ h) * a_t))

    # Whitened form of the initial A (its non-constant block, in w coordinates).
    a_t0 = dmat @ a_init[np.ix_(keep, keep)] @ emat
    a_ls = scipy.linalg.solve(h, m_cross.T, assume_a="sym").T
    rho_ls = float(np.max(np.abs(np.linalg.eigvals(a_ls)))) if k else 0.0
    init = "clip"
    if rho_ls < max_radius:
        a_t0, init = a_ls, "lstsq"
    # ‖S A S⁻¹‖ < 1 needs ρ < 1 strictly: shrink the start a little inside.
    rho0 = float(np.max(np.abs(np.linalg.eigvals(a_t0)))) if k else 0.0
    target = max_radius * (1.0 - 1e-3)
    a_start = a_t0 * min(1.0, target / max(rho0, 1e-300)) / max_radius
    s_mat = _lyapunov_similarity(a_start)
    s_inv = np.linalg.inv(s_mat)
    m_mat = _project_contraction(s_mat @ (a_start * max_radius) @ s_inv, max_radius)

    def value_grad(sm, mm):
        si = np.linalg.inv(sm)
        a_t = si @ mm @ sm
        g_a = 2.0 * (a_t @ h - m_cross)
        sg = si.T @ g_a
        return cost(a_t), sm, mm, sg @ sm.T, mm.T @ sg - sg @ a_t.T, a_t

    f_start, f_val, m_mat, a_cur, it = _projected_gradient(
        value_grad, s_mat, m_mat, float(np.linalg.norm(h, 2)), max_radius, int(max_iter), tol
    )

    # Back to the observables; constant row/column, c and B refitted by least squares.
    a_mat, b_mat = ws.lifted_matrices(a_cur)
    info = {
        "method": "soc",
        "init": init,
        "radius_lstsq": rho_ls,
        "radius": float(np.max(np.abs(np.linalg.eigvals(a_cur)))) if k else 0.0,
        "norm_bound": float(np.linalg.norm(m_mat, 2)) if k else 0.0,
        "residual_init": f_start,
        "residual": f_val,
        "residual_lstsq": cost(a_ls),
        "iterations": it,
        "rank": k,
        "clip_info": init_info,
        "time": time.perf_counter() - t0,
    }
    return a_mat, b_mat, info


# -- The stabilisation step of a fit (``stabilize=``).


def stabilized(
    fit: LinearFit,
    psi_x: np.ndarray | None,
    psi_y: np.ndarray | None,
    inputs: np.ndarray | None,
    method: str,
    method_kw: Mapping[str, Any] | None,
    alpha: float,
    fit_info: dict[str, Any],
    bilinear: bool = False,
    reduced: Any = None,
) -> LinearFit:
    """``fit`` stabilised by ``method``; ``psi_x`` / ``psi_y`` hold the full basis.

    The diagnostics of ``stable_fit`` go to ``fit_info["stability"]``. A bad ``method_kw``
    raises ValueError. A ``bilinear`` fit passes the products ``u_i ψ_j`` to ``stable_fit`` /
    ``stable_fit_soc`` as further inputs (``ρ(A)`` is constrained; ``N`` is refitted with ``B``);
    the data-free methods change ``A`` only (no data needed: ``psi_x`` … may be None).
    ``reduced``: instead of the samples, an object with ``rows(kept, constant, bilinear) ->
    (psi_x, psi_y, input regressors, ReducedRows)`` of the kept observables (a blocked fit's
    triangular factor, :class:`koopman_models.fit.blocked.ReducedPairs`).
    """
    kept, const = fit.kept, fit.constant
    a_mat, b_mat, n_mat = fit.a, fit.b, fit.n
    r = b_mat.shape[1]
    kw = dict(method_kw or {})
    kw.pop("return_info", None)
    try:
        if method in STABLE_FIT_METHODS:
            if reduced is not None:
                px, py, u_reg, rows = reduced.rows(kept, const, bilinear)
            else:
                assert psi_x is not None and psi_y is not None and inputs is not None
                px, py, rows = psi_x[:, kept], psi_y[:, kept], None
                u_reg = bilinear_regressors(px, inputs, const) if bilinear else inputs
        if method == "soc":  # SOC parameterisation, started from the "clip" solution
            a_mat, b_mat, st_info = stable_fit_soc(
                px, py, u_reg, alpha=alpha, constant_index=const, reduced=rows, **kw
            )
        elif method in STABLE_FIT_METHODS:
            # Data-aware: replaces the final least squares (whitened coordinates).
            a_mat, b_mat, st_info = stable_fit(
                px, py, u_reg, method=method, alpha=alpha, constant_index=const,
                return_info=True, reduced=rows, **kw,
            )  # fmt: skip
        if method in STABLE_FIT_METHODS:
            fit_info["stability"] = st_info
            if bilinear:
                b_mat, n_mat = split_input_matrix(np.asarray(b_mat, dtype=float), r, const)
        else:  # data-free Schur clipping / reflection of the fitted A
            data_free = "clip" if method == "schur_clip" else "reflect"
            a_mat = stabilize(a_mat, b_mat, method=data_free, constant_index=const, **kw)
    except TypeError as exc:
        raise ValueError(f"invalid stabilize_kw {kw!r}: {exc}") from exc
    a_mat = np.ascontiguousarray(a_mat, dtype=float)
    b_mat = np.ascontiguousarray(b_mat, dtype=float)
    return LinearFit(a_mat, b_mat, kept, const, n_mat)
