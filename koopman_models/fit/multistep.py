r"""Multi-step refinement of a lifted predictor ``[A B N]``.

The one-step least squares fits :math:`z_{k+1} \approx A z_k + B u_k + \sum_i u_{k,i} N_i z_k`
on snapshot pairs; its open-loop rollouts can still drift. :func:`refine_multistep` starts from
that solution and minimises the error of the *recovered outputs* :math:`C z` over H-step
open-loop windows of the training rollouts.

Windows
    From every training rollout, windows start at ``k0 = 0, stride, 2·stride, …`` with
    ``k0 + H <= T`` (``T`` inputs). Each window starts from the lifted *true* state,
    :math:`z_0 = \Psi(x_{k_0})`, and runs :math:`z_{j+1} = A z_j + B u_{k_0+j} +
    \sum_i u_{k_0+j,i} N_i z_j` for ``j = 0 … H-1``.

Cost
    .. math::

        J(\theta) = \frac{E(\theta)}{E(\theta_1)}
                    + \lambda\,\|\theta - \theta_1\|_F^2,
        \qquad
        E(\theta) = \frac{1}{W H}\sum_{w=1}^{W}\sum_{j=1}^{H}
                    \big\| s \odot \operatorname{wrap}(C z_j^{(w)} - y_{k_0+j}^{(w)})\big\|^2,

    with :math:`\theta = [A\ B\ N]` (the free entries), :math:`\theta_1` the one-step solution,
    ``s`` per-output scales (default ``1 / std`` of the training outputs), ``wrap`` to
    :math:`(-\pi, \pi]` on the angle outputs and ``W`` the number of windows. Dividing by
    :math:`E(\theta_1)` makes ``J(θ₁) = 1``; the entries of θ are dimensionless (the
    observables are scaled polynomials), so ``λ = 1`` prices a change of 0.1 in one entry at
    1 % of the cost. The row of the constant observable (``A[c] = e_c``, ``B[c] = 0``,
    ``N[:, c, :] = 0``) and the constant column of ``N``
    (``u_i · 1`` duplicates ``B``) stay pinned at their one-step values.

Gradient
    Exact, by the adjoint recursion, vectorised over the windows (only the ``H`` steps loop):
    :math:`\lambda_H = g_H`, :math:`\lambda_j = g_j + (A + \sum_i u_{j,i} N_i)^\top
    \lambda_{j+1}`, :math:`\partial E / \partial [A\,B\,N] = \sum_j \lambda_{j+1}
    [z_j;\ u_j;\ u_j \otimes z_j]^\top`, with :math:`g_j = \partial E / \partial z_j`.

Stopping rule
    ``scipy.optimize.minimize(method="L-BFGS-B")`` with ``maxiter=max_iter`` (default 50) and
    ``gtol`` (default 1e-6, on the projected gradient of ``J``), or scipy's relative-decrease
    test (``ftol``, default 2.2e-9).

Acceptance
    The refinement is kept only if it lowers ``criterion(A, B, N)`` (lower is better, e.g. the
    full-length open-loop error of the training rollouts, the default, or of held-out rollouts:
    :func:`open_loop_criterion`) by more than ``min_gain`` relative. Otherwise, or when the
    cost or the criterion becomes non-finite (a diverging refinement), the one-step solution is
    returned with a ``RuntimeWarning`` and ``info["accepted"] = False``, ``info["reason"]``.

In ``PQEDMD.fit`` the refinement comes after the one-step solve and pruning
(:func:`refined_multistep`, its problem in a :class:`MultistepSetup`); ``C`` is known by then
(it is data-only). Measured on pendulum data (``docs/benchmarks.md``, "Multi-step refinement"):
without the acceptance test the refinement made the 245-step validation ε worse in 4 of 6
cases; with it, no accepted refinement made validation worse.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize as so

from koopman_models.checks import is_integer
from koopman_models.fit.least_squares import LinearFit
from koopman_models.fit.stability import spectral_radius
from koopman_models.predict.relift import ReliftedStep, StepLifter, wrap_angle

__all__ = [
    "DEFAULT_GTOL",
    "DEFAULT_MAX_ITER",
    "DEFAULT_REG",
    "MultistepSetup",
    "open_loop_criterion",
    "open_loop_error",
    "refine_multistep",
    "refined_multistep",
    "relifted_criterion",
    "window_cost_and_gradient",
]

#: Tikhonov weight λ of the pull towards the one-step solution (dimensionless, see the cost).
DEFAULT_REG: float = 1.0
#: L-BFGS-B iteration cap.
DEFAULT_MAX_ITER: int = 50
#: L-BFGS-B projected-gradient tolerance on the normalised cost ``J``.
DEFAULT_GTOL: float = 1e-6

Criterion = Callable[[np.ndarray, np.ndarray, np.ndarray], float]


def _wrap(e: np.ndarray) -> np.ndarray:
    return (e + np.pi) % (2.0 * np.pi) - np.pi


def _check_horizon(horizon: Any) -> int:
    if not is_integer(horizon, strict=True) or int(horizon) < 1:
        raise ValueError(f"multistep horizon H must be an integer >= 1, got {horizon!r}")
    return int(horizon)


def _as_list(name: str, seq: Any, ndim: int = 2) -> list[np.ndarray]:
    if isinstance(seq, np.ndarray) and seq.ndim == ndim:
        seq = [seq]
    out = [np.asarray(a, dtype=float) for a in seq]
    for i, a in enumerate(out):
        if a.ndim != ndim:
            raise ValueError(f"{name}[{i}] must be {ndim}-D, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}[{i}] has non-finite values")
    return out


class _Problem:
    """The windows and the cost / adjoint gradient of the H-step recursion."""

    def __init__(self, c_mat, z0, y_win, u_win, scales, angles):
        self.c = c_mat  # (n_out, d)
        self.z0 = z0  # (W, d)
        self.y = y_win  # (H, W, n_out): targets of z_1 … z_H
        self.u = u_win  # (H, W, r)
        self.w2 = scales**2  # (n_out,)
        self.angles = list(angles)

    def forward(self, a, b, n_flat):
        """Regressors φ_j = [z_j, u_j, u_j ⊗ z_j] (H, W, p) and outputs errors (H, W, n_out)."""
        h, w, r = self.u.shape
        d = a.shape[0]
        k = np.hstack([a, b, n_flat])  # (d, p)
        phi = np.empty((h, w, d + r + (r * d if n_flat.size else 0)))
        z = self.z0
        err = np.empty_like(self.y)
        with np.errstate(all="ignore"):
            for j in range(h):
                uj = self.u[j]
                phi[j, :, :d] = z
                phi[j, :, d : d + r] = uj
                if n_flat.size:
                    phi[j, :, d + r :] = (uj[:, :, None] * z[:, None, :]).reshape(w, r * d)
                z = phi[j] @ k.T
                err[j] = z @ self.c.T - self.y[j]
            if self.angles:
                err[..., self.angles] = _wrap(err[..., self.angles])
        return phi, err

    def error(self, a, b, n_flat) -> float:
        _, err = self.forward(a, b, n_flat)
        with np.errstate(all="ignore"):
            return float(np.mean(np.sum(err**2 * self.w2, axis=-1)))

    def error_and_grad(self, a, b, n_flat):
        """``E`` and ``∂E/∂[A B N_flat]`` (d, p) by the adjoint recursion."""
        phi, err = self.forward(a, b, n_flat)
        h, w, r = self.u.shape
        d = a.shape[0]
        with np.errstate(all="ignore"):
            e_val = float(np.mean(np.sum(err**2 * self.w2, axis=-1)))
        if not np.isfinite(e_val):
            return e_val, None
        g = (2.0 / (h * w)) * (err * self.w2) @ self.c  # (H, W, d): ∂E/∂z_{j+1}
        lam_all = np.empty((h, w, d))
        lam = np.zeros((w, d))
        for j in range(h - 1, -1, -1):
            lam = lam + g[j]  # total ∂E/∂z_{j+1}
            lam_all[j] = lam
            if j > 0:  # propagate to z_j through A + Σ_i u_{j,i} N_i
                back = lam @ a
                if n_flat.size:
                    back += np.einsum("wi,wid->wd", self.u[j], (lam @ n_flat).reshape(w, r, d))
                lam = back
        grad = lam_all.reshape(h * w, d).T @ phi.reshape(h * w, -1)
        return e_val, grad


def _windows(z, y, u, horizon: int, stride: int):
    """Stack the windows of every rollout: z0 (W, d), targets (H, W, n_out), inputs (H, W, r)."""
    z0s, ys, us = [], [], []
    steps = np.arange(horizon)
    for zi, yi, ui in zip(z, y, u, strict=True):
        starts = np.arange(0, ui.shape[0] - horizon + 1, stride)
        if starts.size == 0:
            continue
        idx = starts[:, None] + steps[None, :]  # (Wi, H)
        z0s.append(zi[starts])
        ys.append(yi[idx + 1].transpose(1, 0, 2))
        us.append(ui[idx].transpose(1, 0, 2))
    if not z0s:
        raise ValueError(
            f"no window of {horizon} steps fits in the training rollouts (longest has "
            f"{max(ui.shape[0] for ui in u)} inputs): lower the multistep horizon"
        )
    return np.concatenate(z0s), np.concatenate(ys, axis=1), np.concatenate(us, axis=1)


def window_cost_and_gradient(
    a: np.ndarray,
    b: np.ndarray,
    n: np.ndarray | None,
    c_mat: np.ndarray,
    z: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    u: Sequence[np.ndarray],
    *,
    horizon: int,
    stride: int = 1,
    scales: np.ndarray | None = None,
    angle_outputs: Sequence[int] = (),
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None]:
    """The window error ``E`` of the module docstring and its exact gradient (adjoint).

    Returns ``(E, dE/dA, dE/dB, dE/dN)`` (``dE/dN`` of shape ``(r, d, d)``, ``None`` when
    ``n`` is None); no entry is pinned here. ``E`` is ``inf`` (gradients ``None``) on divergence.
    """
    horizon = _check_horizon(horizon)
    a, b = np.asarray(a, float), np.asarray(b, float)
    d, r = b.shape
    z, y, u = _as_list("z", z), _as_list("y", y), _as_list("u", u)
    s = np.ones(c_mat.shape[0]) if scales is None else np.asarray(scales, float)
    prob = _Problem(np.asarray(c_mat, float), *_windows(z, y, u, horizon, stride), s, angle_outputs)
    n_flat = (
        np.zeros((d, 0)) if n is None else np.asarray(n, float).transpose(1, 0, 2).reshape(d, -1)
    )
    e_val, grad = prob.error_and_grad(a, b, n_flat)
    if grad is None:
        return float("inf"), None, None, None
    g_n = None if n is None else grad[:, d + r :].reshape(d, r, d).transpose(1, 0, 2)
    return e_val, grad[:, :d], grad[:, d : d + r], g_n


def open_loop_error(
    a: np.ndarray,
    b: np.ndarray,
    n: np.ndarray | None,
    c_mat: np.ndarray,
    z: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    u: Sequence[np.ndarray],
    *,
    scales: np.ndarray | None = None,
    angle_outputs: Sequence[int] = (),
    kind: str = "mse",
) -> float:
    r"""Full-length open-loop error of rollouts from their first lifted state.

    :math:`z_0 = z[0]` of each rollout, the bilinear recursion over all its inputs, then
    ``kind="mse"``: mean of :math:`\|s \odot \operatorname{wrap}(C z_k - y_k)\|^2` over
    ``k = 1 … T``; ``kind="mae"``: mean :math:`|C z_k - y_k|` over every output and sample,
    ``k = 0 … T`` (the project's ε, unscaled). ``inf`` when a rollout diverges. Rollouts of
    equal length are run together.
    """
    z = _as_list("z", z)
    y = _as_list("y", y)
    u = _as_list("u", u)
    d = a.shape[0]
    n_mat = np.zeros((b.shape[1], d, d)) if n is None else np.asarray(n, float)
    n_flat = n_mat.transpose(1, 0, 2).reshape(d, -1) if n is not None else np.zeros((d, 0))
    s = np.ones(c_mat.shape[0]) if scales is None else np.asarray(scales, float)
    total, count = 0.0, 0
    for length in sorted({ui.shape[0] for ui in u}):
        sel = [i for i, ui in enumerate(u) if ui.shape[0] == length]
        prob = _Problem(
            c_mat,
            np.stack([z[i][0] for i in sel]),
            np.stack([y[i][1:] for i in sel], axis=1),
            np.stack([u[i] for i in sel], axis=1),
            s,
            angle_outputs,
        )
        _, err = prob.forward(a, b, n_flat)
        with np.errstate(all="ignore"):
            if kind == "mse":
                total += float(np.sum(err**2 * s**2))
                count += err.shape[0] * err.shape[1]
            elif kind == "mae":
                e0 = np.stack([c_mat @ z[i][0] - y[i][0] for i in sel])
                if angle_outputs:
                    e0[:, list(angle_outputs)] = _wrap(e0[:, list(angle_outputs)])
                total += float(np.sum(np.abs(err)) + np.sum(np.abs(e0)))
                count += (err.shape[0] + 1) * err.shape[1] * err.shape[2]
            else:
                raise ValueError(f"kind must be 'mse' or 'mae', got {kind!r}")
    value = total / max(count, 1)
    return value if np.isfinite(value) else float("inf")


def open_loop_criterion(
    c_mat: np.ndarray,
    z: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    u: Sequence[np.ndarray],
    *,
    scales: np.ndarray | None = None,
    angle_outputs: Sequence[int] = (),
) -> Criterion:
    """``criterion(A, B, N)`` for :func:`refine_multistep`: :func:`open_loop_error` (mse)."""
    z, y, u = _as_list("z", z), _as_list("y", y), _as_list("u", u)

    def criterion(a: np.ndarray, b: np.ndarray, n: np.ndarray) -> float:
        return open_loop_error(a, b, n, c_mat, z, y, u, scales=scales, angle_outputs=angle_outputs)

    return criterion


def refine_multistep(
    a: np.ndarray,
    b: np.ndarray,
    n: np.ndarray | None,
    c_mat: np.ndarray,
    z: Sequence[np.ndarray],
    y: Sequence[np.ndarray],
    u: Sequence[np.ndarray],
    *,
    horizon: int,
    constant_index: int | None,
    stride: int | None = None,
    angle_outputs: Sequence[int] = (),
    scales: np.ndarray | None = None,
    reg: float = DEFAULT_REG,
    max_iter: int = DEFAULT_MAX_ITER,
    gtol: float = DEFAULT_GTOL,
    criterion: Criterion | None = None,
    min_gain: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    r"""Refine the one-step ``[A B N]`` on H-step open-loop windows (module docstring).

    Parameters
    ----------
    a, b : ndarray, shapes (d, d), (d, r)
        One-step solution.
    n : ndarray, shape (r, d, d), or None
        Bilinear input matrices; ``None`` for linear inputs (``N`` then stays absent).
    c_mat : ndarray, shape (n_out, d)
        Recovery of the outputs ``y ≈ C z`` (fixed).
    z, y, u : sequences of arrays, shapes (T_i + 1, d), (T_i + 1, n_out), (T_i, r)
        Per training rollout: lifted true states Ψ(x_k), true outputs, inputs.
    horizon : int
        H >= 1, steps per window.
    constant_index : int or None
        Row of the constant observable (pinned), ``None`` if there is none.
    stride : int, optional
        Window spacing (default ``max(1, H // 2)``).
    angle_outputs : sequence of int
        Output columns compared modulo 2π.
    scales : ndarray (n_out,), optional
        Per-output weights ``s`` (default ``1 / std`` of the stacked training outputs).
    reg : float
        λ >= 0 of the pull towards the one-step solution.
    max_iter, gtol : int, float
        L-BFGS-B stopping rule.
    criterion : callable ``(A, B, N) -> float``, optional
        Held-out acceptance criterion, lower is better (``N`` is zeros for linear inputs).
        Default: :func:`open_loop_error` of the full training rollouts.
    min_gain : float
        Required relative decrease of the criterion (default 0: any decrease).

    Returns
    -------
    A, B, N, info
        ``N`` is ``None`` when given ``None``. ``info``: ``"accepted"``, ``"reason"``,
        ``"cost_before"``, ``"cost_after"`` (window error ``E``), ``"criterion_before"``,
        ``"criterion_after"``, ``"iterations"``, ``"message"``, ``"time"`` (s), ``"horizon"``,
        ``"stride"``, ``"n_windows"``, ``"reg"``.

    Raises
    ------
    ValueError
        On a bad horizon / stride / reg, inconsistent shapes, or when no window fits.
    """
    t0 = time.perf_counter()
    horizon = _check_horizon(horizon)
    stride = max(1, horizon // 2) if stride is None else stride
    if not is_integer(stride, strict=True) or int(stride) < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    stride = int(stride)
    if not (np.isfinite(reg) and reg >= 0):
        raise ValueError(f"reg must be a finite number >= 0, got {reg!r}")
    a, b, n_mat, c_mat = _checked_matrices(a, b, n, c_mat)
    d, r = b.shape
    bilinear = n is not None
    z, y, u = _checked_rollouts(z, y, u, d, c_mat.shape[0], r)
    if scales is None:
        std = np.std(np.concatenate(y), axis=0)
        scales = 1.0 / np.where(std > 0, std, 1.0)
    scales = np.asarray(scales, dtype=float)
    angles = [int(i) for i in angle_outputs]

    z0, y_win, u_win = _windows(z, y, u, horizon, stride)
    prob = _Problem(c_mat, z0, y_win, u_win, scales, angles)

    # Free entries of K = [A B N_flat]: everything but the constant's row and N's constant column.
    n_flat0 = n_mat.transpose(1, 0, 2).reshape(d, r * d)
    k0 = np.hstack([a, b, n_flat0]) if bilinear else np.hstack([a, b])
    free = np.ones(k0.shape, dtype=bool)
    if constant_index is not None:
        free[constant_index] = False
        if bilinear:
            free[:, d + r + constant_index :: d] = False
    theta1 = k0[free]

    def split(kmat):
        nf = kmat[:, d + r :] if bilinear else np.zeros((d, 0))
        return kmat[:, :d], kmat[:, d : d + r], nf

    e1 = prob.error(*split(k0))
    if not np.isfinite(e1) or e1 <= 0:
        return _reject(a, b, n, t0, "the one-step windows' error is not finite and positive", {})

    def fun(theta):
        kmat = k0.copy()
        kmat[free] = theta
        e_val, grad = prob.error_and_grad(*split(kmat))
        if grad is None or not np.all(np.isfinite(grad)):
            return 1e30, np.zeros_like(theta)
        diff = theta - theta1
        j_val = e_val / e1 + reg * float(diff @ diff)
        j_grad = grad[free] / e1 + (2.0 * reg) * diff
        return j_val, j_grad

    res = so.minimize(
        fun, theta1, jac=True, method="L-BFGS-B", options={"maxiter": int(max_iter), "gtol": gtol}
    )
    k_new = k0.copy()
    k_new[free] = res.x
    a2, b2, nf2 = split(k_new)
    n2 = nf2.reshape(d, r, d).transpose(1, 0, 2) if bilinear else np.zeros((r, d, d))
    e2 = prob.error(a2, b2, nf2)
    crit = criterion or open_loop_criterion(c_mat, z, y, u, scales=scales, angle_outputs=angles)
    c_before = float(crit(a, b, n_mat))
    c_after = float(crit(a2, b2, n2))
    info: dict[str, Any] = {
        "cost_before": e1,
        "cost_after": e2,
        "criterion_before": c_before,
        "criterion_after": c_after,
        "iterations": int(res.nit),
        "message": str(res.message),
        "horizon": horizon,
        "stride": stride,
        "n_windows": int(z0.shape[0]),
        "reg": float(reg),
    }
    if not (np.isfinite(e2) and np.isfinite(c_after)):
        return _reject(a, b, n, t0, "the refinement diverged (non-finite cost)", info)
    if not c_after < c_before * (1.0 - min_gain):
        why = f"the held-out criterion did not decrease ({c_before:.4g} -> {c_after:.4g})"
        return _reject(a, b, n, t0, why, info)
    info.update(accepted=True, reason="criterion decreased", time=time.perf_counter() - t0)
    return a2, b2, (n2 if bilinear else None), info


def _checked_matrices(
    a: Any, b: Any, n: Any, c_mat: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``A``, ``B``, ``N`` (zeros when None) and ``C`` as float arrays of matching shapes."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    d, r = b.shape
    if a.shape != (d, d):
        raise ValueError(f"A must have shape ({d}, {d}) to match B {b.shape}, got {a.shape}")
    n_mat = np.zeros((r, d, d)) if n is None else np.asarray(n, dtype=float)
    if n_mat.shape != (r, d, d):
        raise ValueError(f"N must have shape ({r}, {d}, {d}), got {n_mat.shape}")
    return a, b, n_mat, np.asarray(c_mat, dtype=float)


def _checked_rollouts(
    z: Any, y: Any, u: Any, d: int, n_out: int, r: int
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """The rollouts as lists of arrays; ValueError naming the first one of a wrong shape."""
    z, y, u = _as_list("z", z), _as_list("y", y), _as_list("u", u)
    for i, (zi, yi, ui) in enumerate(zip(z, y, u, strict=True)):
        ok = zi.shape[1] == d and yi.shape[1] == n_out and ui.shape[1] == r
        if not ok or not zi.shape[0] == yi.shape[0] == ui.shape[0] + 1:
            raise ValueError(
                f"rollout {i}: z {zi.shape}, y {yi.shape}, u {ui.shape} do not match "
                f"d={d}, n_out={n_out}, r={r} and T+1, T+1, T samples"
            )
    return z, y, u


def _reject(a, b, n, t0, reason, info):
    warnings.warn(
        f"multistep refinement not kept: {reason}; the one-step solution is used",
        RuntimeWarning,
        stacklevel=3,
    )
    info = dict(info, accepted=False, reason=reason, time=time.perf_counter() - t0)
    return a, b, n, info


# -- The multi-step refinement step of a fit (``multistep=H``).


def relifted_criterion(
    lifter: StepLifter, c_mat: np.ndarray, trajs: Sequence[Any], angles: Sequence[int]
) -> Criterion:
    """``criterion(A, B, N)``: mean squared error of the re-lifted rollouts of ``trajs`` (from
    their first states, all at once), per state scaled by ``1 / std`` of the training states,
    ``angles`` (state indices) wrapped; ``inf`` when a rollout is not finite."""
    n_max = max(t.n_steps for t in trajs)
    x0 = np.stack([t.states[0] for t in trajs])
    u = np.zeros((len(trajs), n_max, trajs[0].n_inputs))
    for i, t in enumerate(trajs):
        u[i, : t.n_steps] = t.inputs
    true = np.concatenate([t.states[1:] for t in trajs])
    std = np.std(true, axis=0)
    w2 = 1.0 / np.where(std > 0, std, 1.0) ** 2
    angles = list(angles)

    def criterion(a: np.ndarray, b: np.ndarray, n: np.ndarray) -> float:
        stepper = ReliftedStep(lifter, a, b, n, c_mat)
        e = stepper.start(x0)
        xs = np.empty((n_max, x0.shape[0], x0.shape[1]))
        for k in range(n_max):
            y, e = stepper.step(e, u[:, k])
            xs[k] = stepper.states(y).T
        pred = np.concatenate([xs[: t.n_steps, i] for i, t in enumerate(trajs)])
        with np.errstate(all="ignore"):
            err = pred - true
            err[:, angles] = wrap_angle(err[:, angles])
            value = float(np.mean(np.sum(err**2 * w2, axis=1)))
        return value if np.isfinite(value) else float("inf")

    return criterion


@dataclass(frozen=True)
class MultistepSetup:
    """What the multi-step refinement of a fit needs besides the fit and its basis values.

    ``outputs`` (N_all, n_out): what ``C`` recovers at every training state, rollouts stacked;
    ``inputs`` (N, r): the inputs of the snapshot pairs, stacked; ``lengths``: the number of
    inputs of each rollout; ``c_mat``: the recovery of the kept observables; ``horizon`` H
    [steps]; ``options``: :data:`koopman_models.params.MULTISTEP_OPTIONS`; ``angle_outputs``:
    outputs wrapped to (-π, π]; ``max_radius``: the spectral bound a refinement must keep
    (None: no bound); ``criterion``: the acceptance criterion (None: the lifted full-length
    error of the training rollouts).
    """

    outputs: np.ndarray
    inputs: np.ndarray
    lengths: Sequence[int]
    c_mat: np.ndarray
    horizon: int
    options: Mapping[str, Any]
    angle_outputs: Sequence[int]
    bilinear: bool
    max_radius: float | None = None
    criterion: Criterion | None = None


def refined_multistep(
    fit: LinearFit, psi_all: np.ndarray, setup: MultistepSetup, fit_info: dict[str, Any]
) -> LinearFit:
    """``fit`` refined on H-step windows (module docstring); diagnostics in
    ``fit_info["multistep"]`` (the info of ``refine_multistep`` plus ``"solution"``:
    ``"multistep"`` or ``"one-step"``, and ``"radius"`` before / after).

    ``psi_all`` (N_all, d0): the full basis at every training state, rollouts stacked.
    """
    outputs, inputs, lengths = setup.outputs, setup.inputs, setup.lengths
    max_radius, bilinear = setup.max_radius, setup.bilinear
    s_starts = np.cumsum([0, *[t + 1 for t in lengths[:-1]]])
    u_starts = np.cumsum([0, *lengths[:-1]])
    kept = fit.kept
    z = [psi_all[s : s + t + 1][:, kept] for s, t in zip(s_starts, lengths, strict=True)]
    y = [outputs[s : s + t + 1] for s, t in zip(s_starts, lengths, strict=True)]
    u = [inputs[s : s + t] for s, t in zip(u_starts, lengths, strict=True)]
    a, b, n_mat, info = refine_multistep(
        fit.a, fit.b, fit.n if bilinear else None, setup.c_mat, z, y, u,
        horizon=setup.horizon, constant_index=fit.constant,
        angle_outputs=list(setup.angle_outputs), criterion=setup.criterion,
        **dict(setup.options),
    )  # fmt: skip
    info = dict(info)
    info["radius_before"] = float(spectral_radius(fit.a, constant_index=fit.constant))
    info["radius"] = float(spectral_radius(a, constant_index=fit.constant))
    if info["accepted"] and max_radius is not None and info["radius"] > max_radius:
        reason = (
            f"the refinement raised the spectral radius to {info['radius']:.6g} > "
            f"{max_radius:g}, the bound of the stable fit"
        )
        warnings.warn(
            f"multistep refinement not kept: {reason}; the stable one-step solution is used",
            RuntimeWarning,
            stacklevel=3,
        )
        info.update(accepted=False, reason=reason, radius=info["radius_before"])
    info["solution"] = "multistep" if info["accepted"] else "one-step"
    fit_info["multistep"] = info
    if not info["accepted"]:
        return fit
    n_out = fit.n if n_mat is None else np.ascontiguousarray(n_mat, dtype=float)
    return LinearFit(
        np.ascontiguousarray(a, dtype=float),
        np.ascontiguousarray(b, dtype=float),
        kept,
        fit.constant,
        n_out,
    )
