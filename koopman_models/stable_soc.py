r"""Stable least-squares fit by the SOC parameterisation (issue 10, item 3).

Mamakoukas, Abraham, Murphey, "Learning stable models for prediction and control", IEEE T-RO
2023: every matrix with spectral radius ≤ 1 is (up to the boundary) similar to a contraction,
:math:`A = S^{-1} O C S` with ``O`` orthogonal and ``C`` symmetric PSD with ``‖C‖ ≤ 1``; ``O C``
is the polar form of any ``M`` with ``‖M‖₂ ≤ 1``. So the fit optimises ``(S, M)`` with
:math:`\rho(A) \le \|M\|_2 \le 1` **by construction**:

.. math::

    \min_{S,\ \|M\|_2 \le 1}\ \tfrac1N
    \|W_y - S^{-1} M S\, W_x - c\,\mathbf 1^\top - \tilde B U\|_F^2

in the whitened, centred coordinates of the training data (the non-constant observables;
``c`` and ``B̃`` are eliminated by projecting off ``span[1, u]``, as in
:func:`koopman_models.stability.stable_fit`), by projected gradient with backtracking
(the projection of ``M`` clips its singular values at 1: the projection onto ``‖C‖ ≤ 1``).
Initialisation: the least-squares solution if it is stable, else the Schur-clipped one
(``stable_fit(method="clip")``), with ``S`` from its discrete Lyapunov equation (so
``‖S A S⁻¹‖ < 1``). The constant's row is ``e_c`` and its column holds the affine term;
``c`` and ``B`` are refitted by least squares once ``A`` is fixed.

Stopping rule: ``max_iter`` iterations (default 300) or a relative decrease of the cost below
``tol`` (1e-9) over one iteration.

Wiring in ``PQEDMD.fit`` (``stabilize="soc"``; same place as ``"clip"`` in
``stabilize_step.stabilized``)::

    from koopman_models.stable_soc import stable_fit_soc
    a_mat, b_mat, st_info = stable_fit_soc(
        psi_x[:, kept], psi_y[:, kept], inputs, alpha=alpha, constant_index=const, **kw
    )
    fit_info["stability"] = st_info

Bilinear regressors are not supported here (``N`` would enter the stability condition through
``A + Σ u_i N_i``); fit ``N`` by least squares on the residual if needed.

Measured: see :data:`MEASURED`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.linalg

from koopman_models.checks import as_2d
from koopman_models.stability import stable_fit, whiten_snapshots

__all__ = ["MEASURED", "stable_fit_soc"]

#: Measured comparison with ``stabilize="clip"`` (2026-12-15).
MEASURED: str = """
Project data collect_excitation_rollouts(11, 245, seed=S), 5 train rollouts (222 steps), 3
validation rollouts (245 steps), trig=[2] append, the plain basis of PQEDMD(...).fit(train);
one-step residual = mean squared lifted residual; ε = 245-step validation mean |x̂ - x|:

seed basis           d  plain ρ / ε        clip res / ρ / ε / s        soc res / ρ / ε / s
7  legendre p3 q1    27 1.008 / 0.0395     7.10e-5 .9990 0.0420 0.8    7.08e-5 .9999 0.0418 2.0
7  chebyshev p4 .7   51 1.019 / 0.0421     1.47e-4 .9990 0.0530 3.1    1.47e-4 .9990 0.0547 60
7  hermite p3 1.3    79 1.289 / 5.4e20     6.34e-4 .9990 0.0559 2.6    6.33e-4 .9990 0.0560 77
7  legendre p4 q1    70 1.115 / 8.8e5      4.07e-5 .9992 0.212  0.3    4.08e-5 .9990 0.212  20
8  legendre p3 q1    27 1.117 / 2.6e6      2.98e-5 .9990 0.189  0.1    2.98e-5 .9991 0.189  1.9
8  chebyshev p4 .7   53 1.112 / 8.9e5      7.16e-5 .9990 0.208  2.3    7.13e-5 .9990 0.207  16
8  hermite p3 1.3    83 1.342 / 1.5e25     3.93e-4 .9994 0.310  0.4    4.01e-4 .9991 0.307  9.7
8  legendre p4 q1    71 1.250 / 5.3e17     1.75e-5 .9997 0.167  3.0    1.82e-5 .9993 0.170  10
9  legendre p3 q1    27 1.095 / 1.5e5      5.31e-5 .9990 0.192  0.1    5.30e-5 .9991 0.192  0.8
9  chebyshev p4 .7   53 1.084 / 4.7e3      1.13e-4 .9990 0.633  0.3    1.13e-4 .9990 0.632  9.8
9  hermite p3 1.3    81 1.139 / 1.5e8      5.21e-4 .9991 0.283  0.9    5.22e-4 .9990 0.279  7.4
9  legendre p4 q1    70 1.084 / 227        3.35e-5 .9990 2.01   0.3    3.35e-5 .9990 2.01   1.7

SOC starts from the clipped solution and its projected gradient barely moves it: residual and
ε within ±3 % of clip (better in 7 of 12, worse in 5), ρ ≤ 1 in all, but 3-60x slower.
Recommendation: keep stabilize="clip" as the default everywhere; offer "soc" as the option
whose bound is certified by construction (‖M‖₂ ≤ 1) for callers who need that guarantee
(clip's guarantee relies on the Schur reconstruction, with a "norm" fallback).
"""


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
        Whitening truncation (as :func:`koopman_models.stability.stable_fit`).
    max_iter, tol : int, float
        Projected-gradient stopping rule.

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
    n, d = px.shape
    if py.shape != (n, d) or uu.shape[0] != n:
        raise ValueError(f"psi_x {px.shape}, psi_y {py.shape} and u {uu.shape} do not match")
    # Initial stable solution (also the whitening, the projection and the refit rule).
    a_init, _, init_info = stable_fit(
        px, py, uu, method="clip", max_radius=max_radius, alpha=alpha,
        constant_index=constant_index, rtol=rtol, return_info=True,
    )  # fmt: skip

    ws = whiten_snapshots(px, py, uu, constant_index, rtol)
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

    f_val, *_, g_m, g_s, a_cur = value_grad(s_mat, m_mat)
    f_start = f_val
    step = 1.0 / max(float(np.linalg.norm(h, 2)), 1e-12)
    it = 0
    for it in range(1, int(max_iter) + 1):  # noqa: B007 (reported in info)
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
