r"""LQR balancing controllers: the classical baseline and designs on a learned Koopman model.

Both controllers act on the measured state ``s = [x [m], v [m/s], θ [rad], ω [rad/s]]`` and return
the normalized command ``u ∈ [−1, 1]``. They are :class:`agents.policy.StatePolicy` objects:
stable-baselines3's ``predict(obs, state=None, episode_start=None, deterministic=True) ->
(action, state)`` (single ``(4,)`` or batched ``(N, 4)`` observations, the
:class:`agents.policy.Policy` contract), so
:func:`stable_baselines3.common.evaluation.evaluate_policy` runs on them.

:class:`LinearizedLQR`
    The analytic linearization :func:`pendulum_env.dynamics.linearize_upright`, discretized with a
    zero-order hold (``control.c2d``) at ``dt``, and ``control.dlqr``.

:class:`KoopmanLQR`
    ``u = clip(−K (Ψ(s) − Ψ(s*)), −1, 1)`` on the re-lifted measured state, ``K`` designed from the
    lifted predictor ``z⁺ = A z + B u``, ``x = C z`` of a :class:`koopman_models.pq_edmd.PQEDMD`.
    Why not ``dlqr(A, B, CᵀQC, R)`` on the whole lifted model: with products in the basis, ``A``
    carries modes that are products of the upright's unstable mode (λ², λμ, … with λ ≈ 1.055 per
    step) and spurious unstable modes of the fit (ρ(A) of 1.1-1.6 here); the input enters
    linearly, so these are (numerically) uncontrollable and the Riccati equation has no
    stabilizing solution. They are functions of the state: when the state is re-lifted every step
    they follow it. Two designs (``design=``):

    ``"linearization"`` (a)
        LQR on the model-implied linearization at the target, ``A_x = P C A ∂Ψ/∂x(s*)``,
        ``B_x = P C B`` (``P = I``, or the pseudo-inverse of the embedding's Jacobian when
        ``C`` returns embedded variables, ``trig_mode="replace"``); ``K = K_x P C``, so
        ``u = −K_x P C (Ψ(s) − Ψ(s*))``. Always available when the linearization is stabilizable:
        the floor.
    ``"reduced"`` (b)
        LQR on a stabilizable reduction of the lifted model. The constant observable is removed
        first (exactly: its deviation is 0). Modes to drop: the non-decaying ones
        (``|λ| ≥ 1 − drop_margin``) that the state does not see. ``keep="matched"`` (default)
        keeps, for each non-decaying eigenvalue of the model-implied linearization (the upright's
        unstable mode, the marginal cart-position mode), the nearest lifted eigenvalue (one each,
        with its conjugate) and drops every other non-decaying mode (products, spurious modes);
        ``keep="controllable"`` drops those whose PBH controllability ``|wᴴB| / (‖w‖ ‖B‖)``
        (``w`` the left eigenvector) is below ``ctrb_tol``. An ordered real Schur form
        ``A = Z T Zᵀ`` puts the kept modes first: they span an ``A``-invariant subspace ``Z₁``;
        the dropped ones form the quotient ``Z₂ᵀ z`` (Kalman form). LQR on ``(T₁₁, Z₁ᵀB)`` with
        the cost ``z₁ᵀ Z₁ᵀ Cₓᵀ Q Cₓ Z₁ z₁ + ε ‖z₁‖² + uᵀ R u`` (``Cₓ = P C``; ε =
        ``lifted_weight`` × the mean diagonal of the first term keeps it detectable), and
        ``K = K₁ Z₁ᵀ``. The design is accepted only if it stabilizes the model-implied
        linearization (the state-level gain ``K ∂Ψ/∂x(s*)``), so a reduction that dropped a mode
        the state needs is refused. For a basis linear in the state (constant and order-one
        elements only) (b) coincides with (a).

    What limits (b), measured on the pendulum models of ``scripts/design_lqr.py``: the fitted
    lifted models have *controllable* spurious unstable modes (``|λ|`` 1.1-1.6, e.g. from the
    nearly collinear ``θ`` and ``sin θ`` near the upright) that PBH tests do not separate from
    the state's own modes. Kept, LQR spends large gains on them and the gains act on the
    re-lifted state along directions the true dynamics do not have (the lifted state lives on the
    manifold ``Ψ(s)``): ``keep="controllable"`` fails the linearization test or gives a region of
    attraction ~10x smaller. ``keep="matched"`` works on the selected models and then matches (a)
    (same region of attraction), but never beats it: the region is set by the input bound and
    the track (see the report of ``scripts/design_lqr.py``), not by the model.

    Bilinear models (``z⁺ = A z + B u + Σ_i u_i N_i z``, ``model.inputs == "bilinear"``): both
    designs use the input matrix at the target, ``B* = B + Σ_i N_i Ψ(s*)``
    (``model.operating_point(s*)``, the exact derivative of one lifted step in ``u`` at
    ``Ψ(s*)``; the state matrix at ``u* = 0`` is ``A``): ``B_x = P C B*`` in (a), ``(A, B*)`` in
    the reduction (b). For ``N = 0``, ``B* = B`` exactly.

    ``"auto"`` (default) tries :data:`DEFAULT_DESIGN_ORDER` and keeps the first that exists;
    when none does, a ValueError gives every design's reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from agents.policy import StatePolicy
from koopman_models.io.loading import load_model

__all__ = [
    "DEFAULT_DESIGN_ORDER",
    "DEFAULT_Q",
    "DEFAULT_R",
    "DESIGNS",
    "KoopmanLQR",
    "LinearFeedbackPolicy",
    "LinearizedLQR",
    "ModelLinearization",
    "lqr_gain",
    "model_linearization",
]

#: State weights ``diag(q_x [1/m²], q_v [s²/m²], q_θ [1/rad²], q_ω [s²/rad²])`` of the default cost
#: (chosen with the region-of-attraction evaluation of ``scripts/design_lqr.py``).
DEFAULT_Q: NDArray[np.float64] = np.diag([1.0, 0.1, 10.0, 0.1])
#: Input weight (the command is normalized, so R is dimensionless).
DEFAULT_R: NDArray[np.float64] = np.array([[1.0]])

DESIGNS: tuple[str, ...] = ("linearization", "reduced")
#: Order tried by ``design="auto"`` (the first design that exists is used). Set from the measured
#: regions of attraction of ``scripts/design_lqr.py``: on the models its sweep selects, "reduced"
#: at best equals "linearization" (keep="matched") and is often smaller or does not exist.
DEFAULT_DESIGN_ORDER: tuple[str, ...] = ("linearization", "reduced")


def _weights(
    Q: ArrayLike | None, R: ArrayLike | None, n: int, r: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Validate ``Q (n, n)`` (symmetric PSD) and ``R (r, r)`` (symmetric PD); defaults if None."""
    if Q is None:
        if n != DEFAULT_Q.shape[0]:
            raise ValueError(f"no default Q for {n} states: pass Q of shape ({n}, {n})")
        Q = DEFAULT_Q
    if R is None:
        R = DEFAULT_R if r == 1 else np.eye(r)
    q = np.atleast_2d(np.asarray(Q, dtype=float))
    rr = np.atleast_2d(np.asarray(R, dtype=float))
    if q.ndim == 2 and q.shape == (1, n) and n > 1:
        q = np.diag(q[0])  # a vector of diagonal weights
    if q.shape != (n, n):
        raise ValueError(f"Q must have shape ({n}, {n}) (or ({n},) diagonal), got {q.shape}")
    if rr.shape != (r, r):
        raise ValueError(f"R must have shape ({r}, {r}), got {rr.shape}")
    for name, mat, strict in (("Q", q, False), ("R", rr, True)):
        if not np.all(np.isfinite(mat)):
            raise ValueError(f"{name} must be finite")
        if not np.allclose(mat, mat.T, rtol=1e-10, atol=1e-12):
            raise ValueError(f"{name} must be symmetric")
        eig = np.linalg.eigvalsh(0.5 * (mat + mat.T))
        tol = 1e-12 * max(1.0, float(np.abs(eig).max()))
        if (strict and eig.min() <= tol) or (not strict and eig.min() < -tol):
            kind = "positive definite" if strict else "positive semi-definite"
            raise ValueError(f"{name} must be {kind}, eigenvalues {eig}")
    return 0.5 * (q + q.T), 0.5 * (rr + rr.T)


def lqr_gain(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Discrete LQR gain ``K`` (``u = −K x``) and closed-loop eigenvalues.

    ``P`` from :func:`scipy.linalg.solve_discrete_are` (what ``control.dlqr`` calls without
    slycot), ``K = (R + BᵀPB)⁻¹ BᵀPA``; python-control is not imported, its import costs seconds.

    Raises
    ------
    ValueError
        When the Riccati equation has no stabilizing solution (the pair is not stabilizable, or an
        unstable mode is not seen by ``Q``), with the open-loop spectral radius in the message.
    """
    import scipy.linalg

    a = np.asarray(A, dtype=float)
    b = np.asarray(B, dtype=float)
    q = np.asarray(Q, dtype=float)
    r = np.asarray(R, dtype=float)
    try:
        P = scipy.linalg.solve_discrete_are(a, b, q, r)
        btp = b.T @ P
        K = np.linalg.solve(r + btp @ b, btp @ a)
        E = np.linalg.eigvals(a - b @ K)
    except (ValueError, np.linalg.LinAlgError) as exc:
        rho = float(np.abs(np.linalg.eigvals(a)).max()) if a.size else 0.0
        raise ValueError(
            f"no stabilizing LQR solution for this {a.shape[0]}-state model (open-loop spectral "
            f"radius {rho:.4g}): it is not stabilizable, or an unstable mode is not weighted by "
            f"Q ({type(exc).__name__}: {exc})"
        ) from exc
    K = np.asarray(K, dtype=float)
    E = np.asarray(E)
    if not np.all(np.isfinite(K)) or np.abs(E).max(initial=0.0) >= 1.0:
        raise ValueError(
            f"LQR solution is not stabilizing (closed-loop spectral radius {np.abs(E).max():.4g})"
        )
    return K, E


class ModelLinearization(NamedTuple):
    """The model-implied linearization at a state ``s*`` (module docstring, design (a))."""

    A: NDArray[np.float64]  #: ``A_x = P C A ∂Ψ/∂x(s*)`` (n, n)
    B: NDArray[np.float64]  #: ``B_x = P C B*`` (n, r)
    C_x: NDArray[np.float64]  #: ``P C`` (n, d): state deviation ≈ ``C_x (z − z*)``
    J: NDArray[np.float64]  #: ``∂Ψ/∂x(s*)`` (d, n)
    B_op: NDArray[np.float64]  #: lifted input matrix at ``s*``, ``B + Σ_i N_i Ψ(s*)`` (d, r)


def model_linearization(model: Any, target: ArrayLike) -> ModelLinearization:
    """The linear state model ``e⁺ = A_x e + B_x u`` a fitted model implies at ``target``.

    ``P = I`` when ``C`` returns the states, else the pseudo-inverse of the embedding's Jacobian
    at the target (``C`` returns embedded variables, ``trig_mode="replace"``).
    """
    tgt = np.asarray(target, dtype=float)
    n = int(model.n_states_)
    J = np.asarray(model.lift_jacobian(tgt), dtype=float)  # (d, n)
    C = np.asarray(model.C, dtype=float)
    if C.shape[0] == n:
        P = np.eye(n)
    else:
        P = np.linalg.pinv(np.asarray(model.embedding_.jacobian(tgt), dtype=float))
    C_x = P @ C
    # Input matrix at the target (bilinear models; exactly B when N = 0).
    B_op = np.asarray(model.operating_point(tgt)[1], dtype=float)
    A = np.asarray(model.A, dtype=float)
    return ModelLinearization(C_x @ A @ J, C_x @ B_op, C_x, J, B_op)


class LinearFeedbackPolicy(StatePolicy):
    """Base: ``u = clip(−K (φ(s) − φ(s*)) + u*, −1, 1)``, a :class:`agents.policy.StatePolicy`.

    Subclasses define :meth:`features` (``φ``) and set ``K_``, ``target_``, ``u_ref_``.

    Attributes
    ----------
    angle_states : tuple of int
        State indices wrapped to the branch nearest the target before the feature map
        (``θ* + wrap(θ − θ*)``): a rod that turned over is the same upright.
    """

    K_: NDArray[np.float64]
    target_: NDArray[np.float64]
    angle_states: tuple[int, ...] = (2,)
    u_ref_: float = 0.0

    def features(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Feature map ``φ`` of states ``(N, n)``."""
        raise NotImplementedError

    def wrap_to_target(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """States ``(N, n)`` with the :attr:`angle_states` moved to the branch nearest the target
        (``θ* + wrap(θ − θ*)``, a copy)."""
        if not self.angle_states:
            return s
        s = s.copy()
        for i in self.angle_states:
            d = s[:, i] - self.target_[i]
            s[:, i] = self.target_[i] + (d - 2.0 * np.pi * np.round(d / (2.0 * np.pi)))
        return s

    def command(self, obs: ArrayLike) -> NDArray[np.float64]:
        """Unclipped command ``−K (φ(s) − φ(s*)) + u*`` for states ``(N, n)`` -> ``(N,)``."""
        s, _ = self.check_observation(obs)
        if not np.all(np.isfinite(s)):
            raise ValueError("obs must be finite")
        dev = self.features(self.wrap_to_target(s)) - self._feature_ref
        return self.u_ref_ - dev @ self.K_[0]

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        """:meth:`command` (memoryless: the recurrent ``state`` is passed through)."""
        return self.command(states), state

    @property
    def _feature_ref(self) -> NDArray[np.float64]:
        ref = getattr(self, "_phi_ref", None)
        if ref is None:
            ref = self.features(self.target_[None])[0]
            self._phi_ref = ref
        return ref


class LinearizedLQR(LinearFeedbackPolicy):
    """Classical LQR on the analytic upright linearization, ZOH-discretized at ``dt``.

    Parameters
    ----------
    params : CartPendulumParams, optional
        Plant parameters the design assumes (Table 1 by default).
    Q : array_like, shape (4, 4) or (4,), optional
        State weights (default :data:`DEFAULT_Q`).
    R : array_like, shape (1, 1), optional
        Input weight (default :data:`DEFAULT_R`).
    dt : float
        Sampling period [s] of the zero-order hold.

    Attributes
    ----------
    K_ : ndarray, shape (1, 4)
        Gain, ``u = −K_ (s − s*)``.
    A_d, B_d : ndarray
        Discrete model used.
    closed_loop_eigenvalues_ : ndarray
    """

    def __init__(
        self,
        params: Any = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        dt: float = 0.01,
    ) -> None:
        import control

        from pendulum_env.dynamics import CartPendulumParams, linearize_upright

        params = CartPendulumParams() if params is None else params
        if not isinstance(params, CartPendulumParams):
            raise ValueError(f"params must be a CartPendulumParams, got {type(params).__name__}")
        if not (math.isfinite(float(dt)) and float(dt) > 0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self.Q, self.R = _weights(Q, R, 4, 1)
        A_c, B_c = linearize_upright(params)
        sysd = control.c2d(control.ss(A_c, B_c, np.eye(4), np.zeros((4, 1))), self.dt, "zoh")
        self.A_d = np.asarray(sysd.A, dtype=float)
        self.B_d = np.asarray(sysd.B, dtype=float)
        self.K_, self.closed_loop_eigenvalues_ = lqr_gain(self.A_d, self.B_d, self.Q, self.R)
        self.target_ = np.zeros(4)

    def features(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        return s

    def __repr__(self) -> str:
        return f"LinearizedLQR(K={np.array2string(self.K_[0], precision=3)})"


class KoopmanLQR(LinearFeedbackPolicy):
    """LQR designed from a learned lifted predictor, acting on the re-lifted measured state.

    Parameters
    ----------
    model : PQEDMD
        A fitted model with inputs (``model.B`` of shape ``(d, r)``, ``r >= 1``), or a path saved
        by ``PQEDMD.save``.
    Q : array_like, shape (n, n) or (n,), optional
        State weights (default :data:`DEFAULT_Q` for the 4-state pendulum).
    R : array_like, shape (r, r), optional
        Input weights (default :data:`DEFAULT_R`).
    target : array_like, shape (n,), optional
        Equilibrium ``s*`` to hold (default the origin, the upright at the track centre).
    design : {"auto", "linearization", "reduced"}
        See the module docstring.
    ctrb_tol : float
        PBH controllability below which a non-decaying mode is dropped by the reduction.
    drop_margin : float
        Modes with ``|λ| ≥ 1 − drop_margin`` are candidates for dropping.
    lifted_weight : float
        Relative weight ε of the whole reduced state in the reduced cost.
    keep : {"matched", "controllable"}
        Which non-decaying modes the reduction keeps (module docstring).
    angle_states : sequence of int, optional
        States wrapped to the target's branch before lifting (default ``(2,)`` for 4 states).

    Attributes
    ----------
    K_ : ndarray, shape (r, d)
        Gain on the lifted deviation ``Ψ(s) − Ψ(s*)``.
    K_state_ : ndarray, shape (r, n)
        Its state-level equivalent ``K ∂Ψ/∂x(s*)`` (the gain of the linearized closed loop).
    design_ : str
        The design used.
    design_errors_ : dict of str to str
        Why the designs tried before it failed.
    A_lin_, B_lin_ : ndarray
        Model-implied linearization at the target.
    B_op_ : ndarray, shape (d, r)
        Lifted input matrix at the target, ``B + Σ_i N_i Ψ(s*)`` (``B`` for a linear model).
    info_ : dict
        Design details (closed-loop eigenvalues, reduced size, dropped eigenvalues).

    Raises
    ------
    ValueError
        Wrong Q/R/target shapes, a model without inputs, an unfitted model, or no design exists
        (the message states each design's reason).
    """

    def __init__(
        self,
        model: Any,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        target: ArrayLike | None = None,
        *,
        design: str = "auto",
        ctrb_tol: float = 1e-3,
        drop_margin: float = 1e-3,
        lifted_weight: float = 1e-6,
        angle_states: Sequence[int] | None = None,
        keep: str = "matched",
    ) -> None:
        model = load_model(model)
        A = np.asarray(model.A, dtype=float)
        B = np.asarray(model.B, dtype=float)
        if B.ndim != 2 or B.shape[1] < 1 or not np.any(B):
            raise ValueError(
                "KoopmanLQR needs a model with inputs (model.B of shape (d, r), r >= 1, non-zero), "
                f"got B of shape {B.shape}"
            )
        n, r = int(model.n_states_), int(B.shape[1])
        if design != "auto" and design not in DESIGNS:
            raise ValueError(f"design must be 'auto' or one of {DESIGNS}, got {design!r}")
        for name, val in (("ctrb_tol", ctrb_tol), ("drop_margin", drop_margin)):
            if not (math.isfinite(float(val)) and 0 <= float(val) < 1):
                raise ValueError(f"{name} must be in [0, 1), got {val!r}")
        if not (math.isfinite(float(lifted_weight)) and float(lifted_weight) > 0):
            raise ValueError(f"lifted_weight must be finite and > 0, got {lifted_weight!r}")
        self.model = model
        self.n_states = n
        self.Q, self.R = _weights(Q, R, n, r)
        tgt = np.zeros(n) if target is None else np.asarray(target, dtype=float)
        if tgt.shape != (n,) or not np.all(np.isfinite(tgt)):
            raise ValueError(f"target must be {n} finite numbers (shape ({n},)), got {tgt.shape}")
        self.target_ = tgt
        if angle_states is None:
            angle_states = (2,) if n == 4 else ()
        self.angle_states = tuple(int(i) for i in angle_states)
        if any(not 0 <= i < n for i in self.angle_states):
            raise ValueError(f"angle_states must be state indices in [0, {n}), got {angle_states}")
        self.ctrb_tol, self.drop_margin = float(ctrb_tol), float(drop_margin)
        self.lifted_weight = float(lifted_weight)
        if keep not in ("controllable", "matched"):
            raise ValueError(f"keep must be 'controllable' or 'matched', got {keep!r}")
        self.keep = keep

        lin = model_linearization(model, tgt)
        self.J_, self.C_x_, self.B_op_ = lin.J, lin.C_x, lin.B_op
        self.A_lin_, self.B_lin_ = lin.A, lin.B
        B = lin.B_op
        self.info_: dict[str, Any] = {}
        self.design_errors_: dict[str, str] = {}
        order = DEFAULT_DESIGN_ORDER if design == "auto" else (design,)
        for name in order:
            try:
                K, info = getattr(self, f"_design_{name}")(A, B)
            except ValueError as exc:
                self.design_errors_[name] = str(exc)
                continue
            self.K_, self.design_, self.info_ = K, name, info
            break
        else:
            reasons = "; ".join(f"{k}: {v}" for k, v in self.design_errors_.items())
            raise ValueError(f"no LQR design exists for this model ({reasons})")
        self.K_state_ = self.K_ @ self.J_
        self._phi_ref = np.asarray(model.lift(tgt), dtype=float)

    # -- designs -----------------------------------------------------------------------------

    def _design_linearization(
        self, A: NDArray[np.float64], B: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        K_x, E = lqr_gain(self.A_lin_, self.B_lin_, self.Q, self.R)
        return K_x @ self.C_x_, {"closed_loop_eigenvalues": E, "K_x": K_x}

    def _design_reduced(
        self, A: NDArray[np.float64], B: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        # The constant observable does not move (its row of A is e0ᵀ, B's entry 0) and its
        # deviation Ψ0(s) − Ψ0(s*) is identically 0: remove it exactly before any mode selection
        # (its eigenvalue 1 would otherwise be confused with the marginal cart-position mode).
        d_full = A.shape[0]
        c0 = getattr(self.model, "constant_index_", None)
        if c0 is not None and np.allclose(A[c0], np.eye(d_full)[c0]) and B[c0].any() == 0:
            rest = np.delete(np.arange(d_full), c0)
        else:
            rest = np.arange(d_full)
        A, B = A[np.ix_(rest, rest)], B[rest]
        Cx = self.C_x_[:, rest]
        lam, w = scipy.linalg.eig(A, left=True, right=False)
        bnorm = np.linalg.norm(B)
        pbh = np.linalg.norm(w.conj().T @ B, axis=1) / (np.linalg.norm(w, axis=0) * bnorm)
        slow = np.abs(lam) >= 1.0 - self.drop_margin
        drop = slow & (pbh < self.ctrb_tol)
        if self.keep == "matched":
            # Keep, of the non-decaying modes, only those the state sees: for each non-decaying
            # eigenvalue of the model-implied linearization the nearest lifted eigenvalue (one to
            # one); every other non-decaying mode (products, spurious modes) is dropped.
            keep = np.zeros(lam.size, dtype=bool)
            free = slow & ~drop
            for mu in np.linalg.eigvals(self.A_lin_):
                if abs(mu) < 1.0 - self.drop_margin or not free.any():
                    continue
                i = int(np.flatnonzero(free)[np.argmin(np.abs(lam[free] - mu))])
                keep[i], free[i] = True, False
                j = np.flatnonzero(free & np.isclose(lam, np.conj(lam[i]), rtol=0, atol=1e-12))
                keep[j] = True  # the conjugate of a complex mode goes with it
                free[j] = False
            drop = slow & ~keep
        n_drop = int(drop.sum())
        dropped = lam[drop]

        def kept(re: float, im: float = 0.0) -> bool:
            # scipy passes each eigenvalue of T; match it to the nearest computed eigenvalue.
            return not bool(drop[np.argmin(np.abs(lam - complex(re, im)))])

        # Kept modes first: they span an A-invariant subspace (Z1); the dropped ones form the
        # quotient z2 = Z2ᵀ z, whose input Z2ᵀ B is ~0 (uncontrollable). For the constant mode
        # the left eigenvector is e0, so z2 = 0 exactly on deviations Ψ(s) − Ψ(s*).
        T, Z, sdim = scipy.linalg.schur(A, output="real", sort=kept)
        if sdim != A.shape[0] - n_drop:
            raise ValueError(
                f"ordered Schur form kept {sdim} modes instead of {A.shape[0] - n_drop} "
                "(eigenvalues too close to separate the droppable modes)"
            )
        Z1 = Z[:, :sdim]
        T11 = T[:sdim, :sdim]
        B1 = Z1.T @ B
        Cx1 = Cx @ Z1
        Q1 = Cx1.T @ self.Q @ Cx1
        eps = self.lifted_weight * max(np.trace(Q1) / max(Q1.shape[0], 1), 1e-12)
        Q1 = 0.5 * (Q1 + Q1.T) + eps * np.eye(Q1.shape[0])
        K1, E = lqr_gain(T11, B1, Q1, self.R)
        K = np.zeros((K1.shape[0], d_full))
        K[:, rest] = K1 @ Z1.T
        # Accept only if the state-level closed loop of the model-implied linearization is stable.
        rho_lin = float(np.abs(np.linalg.eigvals(self.A_lin_ - self.B_lin_ @ K @ self.J_)).max())
        if rho_lin >= 1.0:
            raise ValueError(
                f"the reduced design (kept {sdim} of {A.shape[0]} non-constant modes, dropped "
                f"|λ| = {np.round(np.sort(np.abs(dropped))[::-1], 4).tolist()}) does not stabilize "
                f"the model-implied linearization (closed-loop radius {rho_lin:.4g}): a mode the "
                "state needs is not controllable"
            )
        return K, {
            "closed_loop_eigenvalues": E,
            "n_kept": int(sdim),
            "n_dropped": n_drop,
            "constant_removed": bool(rest.size < d_full),
            "dropped_eigenvalues": dropped,
            "linearized_closed_loop_radius": rho_lin,
        }

    def features(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(self.model.lift(s), dtype=float)

    def __repr__(self) -> str:
        return (
            f"KoopmanLQR(design={self.design_!r}, d={self.K_.shape[1]}, "
            f"K_state={np.array2string(self.K_state_[0], precision=3)})"
        )


def __getattr__(name: str) -> Any:
    if name == "KoopmanMPC":  # moved to agents.mpc; the old path is kept for one release
        import importlib
        import warnings

        warnings.warn("agents.lqr.KoopmanMPC moved to agents.mpc", DeprecationWarning, stacklevel=2)
        return importlib.import_module("agents.mpc").KoopmanMPC
    raise AttributeError(f"module 'agents.lqr' has no attribute {name!r}")
