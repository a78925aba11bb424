r"""Koopman model predictive control with the input bound as a constraint (box-constrained QP).

:class:`KoopmanMPC` condenses the lifted predictor at the target into a small QP over blocked
inputs and solves it by accelerated projected gradient (FISTA) from the LQR design of
:class:`agents.lqr.KoopmanLQR`; :class:`agents.constrained_mpc.ConstrainedKoopmanMPC` adds the
track constraint with OSQP.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from agents.lqr import KoopmanLQR
from agents.policy import StatePolicy

__all__ = ["KoopmanMPC"]


class KoopmanMPC(StatePolicy):
    r"""Design (c): Koopman model predictive control with the input bound as a constraint.

    At every step the lifted predictor is rolled out from the re-lifted measured state,
    ``z₀ = Ψ(s)``, over ``horizon`` steps with the input held over blocks of ``block`` steps
    (move blocking: ``horizon / block`` decision variables), and

    .. math::  \min_{|U_j| \le 1}\ \sum_{k=1}^{N} e_k^\top Q e_k + e_N^\top P e_N
               + \sum_{j} \text{block}\cdot R\, U_j^2, \qquad e_k = C_x z_k - s^*

    is solved; the first input is applied (receding horizon). The prediction is linear: for a
    bilinear model it uses the operating-point model at the target, ``z⁺ = A z + B* u`` with
    ``B* = B + Σ_i N_i Ψ(s*)`` (:attr:`KoopmanLQR.B_op_`), so the QP stays convex and condensed
    (stepping ``N`` along each plan would make it a non-convex, state-dependent problem).
    ``P`` is the Riccati solution of design (a) (the model-implied linearization), the usual
    terminal cost. The problem is a small
    box-constrained QP in condensed form (``½UᵀHU + gᵀU``, ``g`` affine in ``z₀``), solved for all
    observations of a batch at once by accelerated projected gradient (FISTA, ``iterations``
    steps from the clipped unconstrained solution), so that grids of starts are evaluated
    without a Python loop over them.

    Measured (``scripts/design_lqr.py``): with horizons up to 20 steps (0.2 s) the region of
    attraction equals the LQR's; with 40-60 steps it collapses on models with spurious unstable
    modes (ρ(A) ≈ 1.16: a 40-step prediction amplifies them ~400x) but not on a model linear in
    the state. It does not enlarge the region: the input bound and the ±0.5 m track set it (from
    θ0 = 0.3 rad at rest every controller saturates and the cart reaches the track end in ~0.6 s).

    Parameters
    ----------
    model, Q, R, target, angle_states
        As in :class:`KoopmanLQR` (single input only).
    horizon : int
        Prediction horizon [steps].
    block : int
        Steps per input block (``horizon`` must be a multiple).
    iterations : int
        FISTA iterations per step.
    """

    def __init__(
        self,
        model: Any,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        target: ArrayLike | None = None,
        *,
        horizon: int = 20,
        block: int = 4,
        iterations: int = 30,
        angle_states: Sequence[int] | None = None,
    ) -> None:
        import control

        for name, val in (("horizon", horizon), ("block", block), ("iterations", iterations)):
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {val!r}")
        if horizon % block:
            raise ValueError(f"horizon ({horizon}) must be a multiple of block ({block})")
        base = KoopmanLQR(model, Q, R, target, design="linearization", angle_states=angle_states)
        if base.K_.shape[0] != 1:
            raise ValueError("KoopmanMPC supports a single input")
        self.base = base
        self.model = base.model
        self.n_states, self.target_, self.angle_states = (
            base.n_states,
            base.target_,
            base.angle_states,
        )
        self.Q, self.R = base.Q, base.R
        self.horizon, self.block, self.iterations = int(horizon), int(block), int(iterations)
        _, P, _ = control.dlqr(base.A_lin_, base.B_lin_, base.Q, base.R)
        self.P_ = np.asarray(P, dtype=float)
        A = np.asarray(self.model.A, dtype=float)
        b = base.B_op_[:, 0]  # the input matrix at the target (B for a linear model)
        Cx = base.C_x_
        n, d, N, nb = self.n_states, A.shape[0], self.horizon, self.horizon // self.block
        # Free response Φ_k = Cx A^k; forced Γ_kj = Σ_{i in block j, i<k} Cx A^{k-1-i} b.
        phi = np.empty((N, n, d))
        gam = np.zeros((N, n, nb))
        Ak = np.eye(d)
        impulse = np.empty((N, n))  # Cx A^i b
        v = b.copy()
        for i in range(N):
            impulse[i] = Cx @ v
            v = A @ v
        for k in range(N):
            Ak = A @ Ak
            phi[k] = Cx @ Ak
            for i in range(k + 1):
                gam[k, :, i // self.block] += impulse[k - i]
        weights = np.broadcast_to(self.Q, (N, n, n)).copy()
        weights[-1] = weights[-1] + self.P_
        # Cost Σ_k (φ_k z0 − s* + Γ_k U)ᵀ W_k (…) + block R ‖U‖².
        H = np.einsum("kia,kij,kjb->ab", gam, weights, gam) + self.block * float(self.R[0, 0]) * (
            np.eye(nb)
        )
        self.H_ = 0.5 * (H + H.T)
        self.G_z_ = np.einsum("kia,kij,kjd->ad", gam, weights, phi)  # g = G_z z0 − G_s s*
        self.g_ref_ = np.einsum("kia,kij,j->a", gam, weights, self.target_)
        self.H_chol_ = scipy.linalg.cho_factor(self.H_)  # H is symmetric positive definite
        self.step_ = 1.0 / float(np.linalg.eigvalsh(self.H_).max())

    def plan(self, obs: ArrayLike) -> NDArray[np.float64]:
        """Optimal blocked input sequences ``(N, horizon/block)`` for observations ``(N, n)``."""
        s, _ = self.check_observation(obs)
        if not np.all(np.isfinite(s)):
            raise ValueError("obs must be finite")
        z0 = np.asarray(self.model.lift(self.base.wrap_to_target(s)), dtype=float)
        g = z0 @ self.G_z_.T - self.g_ref_
        # Unconstrained optimum -H⁻¹ g, clipped, as the projected-gradient start.
        U = np.clip(-scipy.linalg.cho_solve(self.H_chol_, g.T).T, -1.0, 1.0)
        Y, t = U.copy(), 1.0
        for _ in range(self.iterations):
            U_new = np.clip(Y - self.step_ * (Y @ self.H_ + g), -1.0, 1.0)
            t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            Y = U_new + ((t - 1.0) / t_new) * (U_new - U)
            U, t = U_new, t_new
        return U

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        """The first input of :meth:`plan` (receding horizon; no recurrent state)."""
        return self.plan(states)[:, 0], state

    def __repr__(self) -> str:
        return (
            f"KoopmanMPC(horizon={self.horizon}, block={self.block}, "
            f"blocks={self.H_.shape[0]}, d={self.G_z_.shape[1]})"
        )
