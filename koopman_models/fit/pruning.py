r"""Polynomial-accuracy pruning of a fitted EDMD basis (the paper's eqs. 11-13).

After a fit ``Ψ(y) ≈ A Ψ(x) + B u`` every observable ``ψ_l`` gets a mean one-step error
``ε_l``; the threshold is the largest error among the order-one univariate elements (which must
stay, they recover the state), and every observable whose error exceeds it is dropped before a
refit.

Conventions: samples are rows. ``psi_x`` and ``psi_y`` are ``(N, d)`` (``Ψ`` at the snapshot pairs),
``u`` is ``(N, r)`` (or ``None`` without inputs), ``A`` is ``(d, d)`` and ``B`` is ``(d, r)``, so
the one-step residual is

.. math:: R_{il} = ψ_l(y_i) - \sum_k A_{lk} ψ_k(x_i) - \sum_j B_{lj} u_{ij}.

Variants of the error (``variant=``)
------------------------------------
``"paper"``
    Eq. (11) as written, :math:`ε_l = \frac1N \sum_i |R_{il}| / |ψ_l(y_i)|`. Order-one elements
    cross zero inside the data (e.g. Laguerre :math:`L_1 = 1 - t` at ``t = 1``, Hermite
    :math:`H_1 = 2t` at ``t = 0``), so single samples with :math:`ψ_l(y_i) ≈ 0` dominate the mean
    and the threshold of eq. (12) becomes erratic (it depends on how close a sample happens to land
    to a root). Exact zeros are guarded with :data:`PAPER_EPS` only to avoid ``inf``.
``"robust"`` (default; alias ``"std"``)
    :math:`ε_l = \frac1N \sum_i |R_{il}| \,/\, σ_l` with :math:`σ_l` the standard deviation of
    :math:`ψ_l(y_i)` over the data: a relative error (mean residual in units of the observable's
    spread). It never divides by a sample value, so zero crossings are harmless, and because the
    basis contains the constant, replacing :math:`ψ_l` by :math:`a ψ_l + b` scales both the
    least-squares residual and :math:`σ_l` by :math:`|a|`: the error is invariant to affine
    reparametrisations, hence the same for every family's order-one element of a variable (they
    are all affine in the scaled variable).
``"rms"``
    Normalise by the root mean square :math:`\sqrt{\frac1N \sum_i ψ_l(y_i)^2}` instead; no
    zero-crossing problem, but not offset invariant (it depends on the family and the scaling).
``"mean_abs"``
    Normalise by :math:`\frac1N \sum_i |ψ_l(y_i)|` (a ratio of means instead of the paper's mean of
    ratios); also offset dependent.
``"absolute"``
    No normalisation, :math:`\frac1N \sum_i |R_{il}|`.

Why ``"robust"`` is the default (measured, ``python scripts/bench_koopman.py --no-timing
--no-sweep --pruning``: 5 families × 5 trig p-q bases, 5 training rollouts of 222 samples,
validation ε on 2 unseen rollouts): mean validation ε 0.0415 (robust) vs 0.0423 (paper); robust
better in 14 of 25 bases, equal in 8, worse in 3. Its threshold ε̄ is the same for every family
of a basis (e.g. 0.0011 for (2, 1.1)), as the invariance above predicts, while the paper's varies
with where each family's order-one element crosses zero (0.00149 … 0.00404 for (2, 1.1), 0.000252
… 0.000625 for (5, 0.7)). On the test helper's data (``tests/_pendulum_data.py``, seed 0) robust
beat paper on 25 of 25 trig bases (median ε 0.0736 vs 0.0778). Both prune 51-93 observables to
7-17 and give models with ρ ≈ 1; the unpruned plain fit (mean ε 0.0386 here) is slightly better on
this short horizon but mostly unstable.

Observables whose normaliser is (numerically) zero, such as the constant, get their absolute
error (zero for the constant, whose row is fitted exactly).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopman_models.checks import as_2d, check_choice
from koopman_models.fit.least_squares import (
    LinearFit,
    QRFactorization,
    bilinear_regressors,
    solve_on,
    stack_input_matrix,
)

__all__ = [
    "PAPER_EPS",
    "VARIANTS",
    "accuracy_errors",
    "order_one_mask",
    "prune_and_refit",
    "prune_mask",
    "pruning_threshold",
]

#: Floor on ``|ψ_l(y_i)|`` in the ``"paper"`` variant: it only turns exact zeros into huge finite
#: numbers instead of ``inf``; it does not make the variant well behaved.
PAPER_EPS: float = 1e-300

VARIANTS: tuple[str, ...] = ("paper", "robust", "std", "rms", "mean_abs", "absolute")


def one_step_residuals(
    psi_x: ArrayLike,
    psi_y: ArrayLike,
    u: ArrayLike | None,
    A: ArrayLike,
    B: ArrayLike | None,
) -> NDArray[np.float64]:
    r"""One-step residuals :math:`R = Ψ(Y) - Ψ(X) A^\top - U B^\top`, shape ``(N, d)``."""
    px = as_2d(psi_x, "psi_x")
    py = as_2d(psi_y, "psi_y")
    A = np.asarray(A, dtype=float)
    n, d = px.shape
    if py.shape != (n, d):
        raise ValueError(f"psi_y has shape {py.shape}, expected {(n, d)} like psi_x")
    if A.shape != (d, d):
        raise ValueError(f"A has shape {A.shape}, expected {(d, d)}")
    res = py - px @ A.T
    if u is not None and B is not None:
        uu = as_2d(u, "u")
        B = np.asarray(B, dtype=float)
        if B.ndim == 1:
            B = B[:, None]
        if uu.shape[0] != n or B.shape != (d, uu.shape[1]):
            raise ValueError(
                f"u {uu.shape} and B {B.shape} do not match psi_x {px.shape} "
                f"(expected u (N, r) and B (d, r))"
            )
        res = res - uu @ B.T
    elif (u is None) != (B is None):
        raise ValueError("give both u and B, or neither")
    return res


def accuracy_errors(
    psi_x: ArrayLike,
    psi_y: ArrayLike,
    u: ArrayLike | None,
    A: ArrayLike,
    B: ArrayLike | None,
    *,
    variant: str = "robust",
) -> NDArray[np.float64]:
    r"""Mean one-step relative error of every observable (eq. 11 and robust variants).

    Parameters
    ----------
    psi_x, psi_y : array_like, shape (N, d)
        Observables at the snapshot pairs, ``Ψ(x_i)`` and ``Ψ(y_i)``, samples as rows.
    u : array_like, shape (N, r), or None
        Inputs of the snapshot pairs (``None`` for an autonomous model, then ``B`` is ``None``).
    A : array_like, shape (d, d)
    B : array_like, shape (d, r), or None
        The fitted model ``Ψ(y) ≈ A Ψ(x) + B u``.
    variant : {"robust", "paper", "std", "rms", "mean_abs", "absolute"}
        Normalisation of the residual, see the module docstring. ``"paper"`` is eq. (11):
        :math:`ε_l = \frac1N\sum_i |R_{il}| / \max(|ψ_l(y_i)|, \text{PAPER\_EPS})`, erratic where
        :math:`ψ_l` crosses zero. ``"robust"`` (= ``"std"``) is
        :math:`ε_l = \frac1N\sum_i |R_{il}| / \operatorname{std}_i ψ_l(y_i)`.

    Returns
    -------
    numpy.ndarray, shape (d,)
        :math:`ε_l`, finite and non-negative for finite inputs.
    """
    check_choice(variant, VARIANTS, "pruning variant")
    res = np.abs(one_step_residuals(psi_x, psi_y, u, A, B))
    py = as_2d(psi_y, "psi_y")
    if res.shape[0] == 0:
        raise ValueError("no snapshot pairs: cannot compute accuracy errors")
    if variant == "paper":
        with np.errstate(over="ignore"):  # r / 1e-300 may overflow for large r: inf is the truth
            return np.mean(res / np.maximum(np.abs(py), PAPER_EPS), axis=0)
    mean_res = res.mean(axis=0)
    if variant == "absolute":
        return mean_res
    if variant in ("robust", "std"):
        scale = py.std(axis=0)
    elif variant == "rms":
        scale = np.sqrt(np.mean(py**2, axis=0))
    else:  # mean_abs
        scale = np.mean(np.abs(py), axis=0)
    # A (numerically) constant observable has no spread to relate to: use its absolute error.
    ref = max(float(np.max(np.abs(py))), 1.0)
    tiny = scale <= 1e-12 * ref
    out = mean_res / np.where(tiny, 1.0, scale)
    return out


def order_one_mask(indices: ArrayLike) -> NDArray[np.bool_]:
    r"""Rows of a multi-index set that are order-one univariate elements, :math:`\|α\|_1 = 1`.

    Parameters
    ----------
    indices : array_like of int, shape (d, m)

    Returns
    -------
    numpy.ndarray of bool, shape (d,)
    """
    alpha = np.asarray(indices)
    if alpha.ndim != 2:
        raise ValueError(f"indices must be (d, m), got shape {alpha.shape}")
    return np.abs(alpha).sum(axis=1) == 1


def _protected_mask(protected: ArrayLike, d: int) -> NDArray[np.bool_]:
    prot = np.asarray(protected)
    if prot.dtype == bool:
        if prot.shape != (d,):
            raise ValueError(f"protected mask has shape {prot.shape}, expected {(d,)}")
        return prot.copy()
    idx = prot.astype(int).ravel()
    if idx.size and (idx.min() < -d or idx.max() >= d):
        raise ValueError(f"protected index out of range for {d} observables: {idx}")
    mask = np.zeros(d, dtype=bool)
    mask[idx] = True
    return mask


def pruning_threshold(errors: ArrayLike, protected: ArrayLike) -> float:
    r"""Threshold of eq. (12): :math:`\bar ε = \max\{ε_l : \|α_l\|_1 = 1\}`.

    Parameters
    ----------
    errors : array_like, shape (d,)
    protected : array_like of bool, shape (d,), or of int
        The order-one univariate elements (a mask or their positions).
    """
    err = np.asarray(errors, dtype=float).ravel()
    prot = _protected_mask(protected, err.size)
    if not prot.any():
        raise ValueError(
            "no protected (order-one) observables: the threshold of eq. 12 is undefined"
        )
    vals = err[prot]
    if np.all(np.isnan(vals)):
        raise ValueError("every protected observable has a NaN error")
    return float(np.nanmax(vals))


def prune_mask(
    errors: ArrayLike,
    protected: ArrayLike,
    *,
    constant_index: int | None = 0,
) -> NDArray[np.bool_]:
    r"""Observables kept by polynomial-accuracy pruning (eqs. 12-13).

    .. math:: \bar ε = \max\{ε_l : l \in \text{protected}\}, \qquad
              \text{keep}_l = (ε_l \le \bar ε) \lor l \in \text{protected} \lor l = l_0 .

    Parameters
    ----------
    errors : array_like, shape (d,)
        Per-observable errors from :func:`accuracy_errors`. NaN errors are dropped (unless the
        observable is protected or the constant).
    protected : array_like of bool, shape (d,), or of int
        The order-one univariate elements (see :func:`order_one_mask`); always kept.
    constant_index : int or None, default 0
        Position of the constant observable, always kept (``None``: no constant).

    Returns
    -------
    numpy.ndarray of bool, shape (d,)
    """
    err = np.asarray(errors, dtype=float).ravel()
    prot = _protected_mask(protected, err.size)
    thr = pruning_threshold(err, prot)
    with np.errstate(invalid="ignore"):
        keep = err <= thr  # NaN compares False: dropped
    keep |= prot
    if constant_index is not None:
        keep[constant_index] = True
    return keep


# -- The pruning step of a fit (``prune="robust" | "paper"``).


def prune_and_refit(
    fit: LinearFit,
    fac: QRFactorization,
    psi_x: np.ndarray,
    psi_y: np.ndarray,
    inputs: np.ndarray,
    alpha_set: np.ndarray,
    constant_full: int,
    variant: str,
    alpha: float,
    fit_info: dict[str, Any],
) -> tuple[LinearFit, np.ndarray]:
    """Prune ``fit`` once and refit on the kept observables.

    ``psi_x`` / ``psi_y`` hold the full basis; the errors and the threshold go to ``fit_info``
    (``"pruning_errors"``, ``"pruning_threshold"``). Returns the (re)fit and the pruned
    multi-indices, shape ``(j, m)``.
    """
    kept = fit.kept
    order1 = np.abs(alpha_set).sum(axis=1) == 1
    px, py = psi_x[:, kept], psi_y[:, kept]
    u_reg, b_reg = inputs, fit.b
    if fac.bilinear:  # the products u_i ψ_j are inputs of the one-step residual
        assert fit.n is not None
        u_reg = bilinear_regressors(px, inputs, fit.constant)
        b_reg = stack_input_matrix(fit.b, fit.n, fit.constant)
    errors = accuracy_errors(px, py, u_reg, fit.a, b_reg, variant=variant)
    prot_k = order1[kept]
    mask = prune_mask(errors, prot_k, constant_index=fit.constant)
    fit_info["pruning_errors"] = errors
    fit_info["pruning_threshold"] = pruning_threshold(errors, prot_k)
    if mask.all():
        return fit, np.zeros((0, alpha_set.shape[1]), dtype=np.int64)
    pruned = alpha_set[kept[~mask]]
    return solve_on(fac, kept[mask], constant_full, alpha), pruned
