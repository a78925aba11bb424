r"""Constrained Koopman MPC for swing-up and balance, one OSQP solve per control step.

The plan ``U`` (one command per block of ``block`` control steps, ``horizon`` steps in all:
move blocking) minimises, over the learned model's predicted states ``x_1 … x_H``,

.. math::

    \sum_{k=1}^{H} \big[q_x x_k^2 + q_v v_k^2 + q_\theta (1 - \cos\theta_k) + q_\omega \omega_k^2
    + R u_k^2\big] \;+\; V_f(x_H) \;+\; \rho \sum_j (U_j - \bar U_j)^2 \;+\; w_\sigma \sigma

subject to :math:`|U_j| \le 1` (the command range) and :math:`|x_k| \le x_{max} + \sigma`,
:math:`\sigma \ge 0` at the block ends (the track, ``x_max = track_limit − margin``; one slack
with an exact L1 penalty keeps the QP feasible when the cart cannot stop in time, and is zero
whenever the constraint can be met).

Cost. :math:`1 - \cos\theta` is the swing-up cost in the lifted observables: with the trig
embedding ``cos θ`` is one of the model's variables. It is symmetric in the swing direction
(a quadratic cost on ``θ − θ_ref`` instead penalises every swing to the far side and stalls the
pumping at about 1.4 rad from hanging, measured even with the exact plant as the model). In the
QP it enters to second order around the nominal trajectory with its curvature
:math:`q_\theta\cos\theta` clipped at 0 (convex below the horizontal, exact above it).
:math:`V_f` is the model's own discrete LQR cost-to-go at the upright (:meth:`terminal_cost`:
DARE on its linearisation there, in ``[x, v, θ − θ_ref, ω]``), applied when the nominal plan
ends within ``terminal_angle`` of an upright ``θ_ref``; near the upright the controller is
the Koopman LQR with constraints. An offset-free correction near the upright
(:meth:`update_disturbance`) removes the steady bias of a model that has seen little of the
upright.

Dynamics: :class:`agents.koopman_dynamics.KoopmanDynamics`, the re-lifted one-step map of the
model (linear or bilinear inputs). Each control step is one real-time SQP iteration (Diehl's
RTI): the previous plan, shifted by one step, is rolled out on the model from the measured
state; the predicted states are linearised around that nominal trajectory (an LTV model, exact
derivatives of the bilinear term included), condensed to the block inputs, and the QP is solved
by OSQP. The QP's sparsity pattern is fixed (dense Hessian upper triangle, dense constraint
columns), so the solver is set up once and only its numbers are updated; it is warm-started
with the previous solution. ``rho`` is a trust region (the linearisation is valid near the
nominal plan).

Timing (defaults: horizon 120 steps = 1.2 s in 24 blocks, d = 20-50 bilinear model): median
control step **5.1 ms CPU on one core** (:data:`MEASURED_STEP_TIME`; target ≤ 10 ms met, goal
≤ 1 ms not met; 3.4 ms measured earlier on a less loaded machine). Of one step, about 1.4 ms is
the sequential re-lifted rollout (120 steps of ~12 µs of numpy calls), 0.5 ms the Jacobians,
0.5 ms the condensing and 0.8 ms OSQP; the 1 ms goal would need a compiled rollout or a
shorter horizon.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray

from agents.koopman_dynamics import KoopmanDynamics
from agents.policy import StatePolicy

__all__ = ["MEASURED_STEP_TIME", "ConstrainedKoopmanMPC", "MPCPlan"]

#: Median control-step time [s] of the defaults on one core: CPU time of the control thread
#: (``time.thread_time``), the median over the MPC episodes of the 15 benchmark runs of
#: :func:`agents.learn_swingup` (nominal, encoders + Kalman, other rig; seeds 0-4; 2026-12-20;
#: per-run medians 3.0-6.5 ms). Measured on a 2-core machine shared with 3-4 other jobs (load
#: 4-6), where one step's CPU time rises with the contention (3.4 ms on 2026-12-15 under a lighter
#: load) and its wall time reached about 11 ms. Target ≤ 10 ms: met; goal ≤ 1 ms: not met (the
#: module docstring says where the time goes).
MEASURED_STEP_TIME = 5.1e-3

_INF = 1e20
#: Which state weights enter quadratically (x, v, ω); θ enters through 1 − cos θ.
_QUADRATIC = np.array([1.0, 1.0, 0.0, 1.0])


class MPCPlan:
    """Recurrent state of one closed loop: the fine input plan ``(H,)`` and the solver's last
    primal/dual solution (warm start)."""

    def __init__(self, horizon: int) -> None:
        self.u = np.zeros(horizon)
        self.x: NDArray[np.float64] | None = None
        self.y: NDArray[np.float64] | None = None
        self.predicted: NDArray[np.float64] | None = None
        self.expected: NDArray[np.float64] | None = None
        self.disturbance = np.zeros(4)
        self.status = ""


class ConstrainedKoopmanMPC(StatePolicy):
    """Constrained MPC on a learned Koopman model (module docstring), SB3 ``predict``.

    Parameters
    ----------
    model : koopman_models.PQEDMD (fitted, one input, state ``[x, v, θ, ω]``)
    track_limit : float
        Half travel of the track [m] (a fact of the task, not a physical parameter).
    margin : float
        Safety distance [m] to the track end: the constraint is ``|x| ≤ track_limit − margin``.
    horizon : int
        Prediction horizon in control steps (``horizon · dt`` seconds).
    block : int
        Control steps per decision variable (move blocking); must divide ``horizon``.
    state_weights : 4 floats
        Stage weights ``Q = diag(q_x, q_v, q_θ, q_ω)`` per control step (SI units).
    input_weight : float
        ``R`` per control step (command normalized to [−1, 1]).
    move_weight : float
        Trust-region weight ``ρ`` on ``U − Ū`` per block.
    terminal_weights : 4 floats, optional
        ``Q`` of the terminal LQR (default ``state_weights``).
    slack_weight : float
        L1 penalty of the track-constraint slack.
    terminal_angle : float
        The terminal LQR cost applies when the nominal plan ends within this angle [rad] of an
        upright.
    disturbance_gain, disturbance_angle : float
        Offset-free correction (:meth:`update_disturbance`): filter gain per step (0: off) and
        the angle band [rad] around upright where it adapts.
    max_iter : int
        OSQP iteration cap per step (a real-time bound; the warm start makes it rarely bind).
    tolerance : float
        OSQP's absolute and relative tolerance.

    Raises
    ------
    ValueError
        On a non-positive track limit after the margin, a horizon not divisible by ``block``,
        negative weights.
    """

    def __init__(
        self,
        model: Any,
        *,
        track_limit: float,
        margin: float = 0.08,
        horizon: int = 120,
        block: int = 5,
        state_weights: tuple[float, float, float, float] = (1.0, 0.1, 2.0, 0.01),
        input_weight: float = 0.02,
        move_weight: float = 0.5,
        terminal_weights: tuple[float, float, float, float] | None = None,
        slack_weight: float = 1e4,
        terminal_angle: float = 0.6,
        start_input: float = 0.0,
        disturbance_gain: float = 0.1,
        disturbance_angle: float = 0.5,
        max_iter: int = 200,
        tolerance: float = 1e-4,
    ) -> None:
        #: The constructor keywords (all but the model): what a saved controller is rebuilt from.
        self.options_ = {k: v for k, v in locals().items() if k not in ("self", "model")}
        self.track_limit, self.margin = float(track_limit), float(margin)
        self.x_max = self.track_limit - self.margin
        if not (math.isfinite(self.x_max) and self.x_max > 0):
            raise ValueError(f"track_limit − margin must be > 0 m, got {self.x_max!r}")
        if horizon < 1 or block < 1 or horizon % block:
            raise ValueError(f"horizon ({horizon}) must be a positive multiple of block ({block})")
        q = np.asarray(state_weights, dtype=float)
        if q.shape != (4,) or (q < 0).any() or input_weight < 0 or move_weight < 0:
            raise ValueError("state_weights (4 values), input_weight, move_weight must be >= 0")
        self.dynamics = KoopmanDynamics(model)
        self.model = model
        self.horizon, self.block = int(horizon), int(block)
        self.n_blocks = self.horizon // self.block
        self.q = q
        self.r = float(input_weight)
        self.rho = float(move_weight)
        self.slack_weight = float(slack_weight)
        self.terminal_angle = float(terminal_angle)
        self.start_input = float(start_input)
        self.disturbance_gain = float(disturbance_gain)
        self.disturbance_angle = float(disturbance_angle)
        self.terminal = self.terminal_cost(
            q if terminal_weights is None else np.asarray(terminal_weights, float)
        )
        # Block membership of each fine step, as a (H, nb) 0/1 matrix.
        self.blocks = np.repeat(np.eye(self.n_blocks), self.block, axis=0)
        self._solver: Any = None
        self._max_iter = int(max_iter)
        self.tolerance = float(tolerance)
        #: Wall and CPU (this thread) seconds of every control step.
        self.step_times: list[float] = []
        self.step_cpu_times: list[float] = []

    # -- design ------------------------------------------------------------------------------

    def terminal_cost(self, q_terminal: NDArray[np.float64]) -> NDArray[np.float64]:
        """The model's discrete LQR cost-to-go ``P`` at the upright (``Q = diag(q_terminal)``,
        ``R`` = :attr:`r`); ``10·diag(q_terminal)`` when the model's upright linearization is
        not stabilisable (a model that has not seen the upright yet)."""
        fx, fu = self.dynamics.linearization(np.zeros(4))
        qm = np.diag(q_terminal)
        try:
            p = scipy.linalg.solve_discrete_are(fx, fu, qm, np.array([[max(self.r, 1e-6)]]))
            if not np.all(np.isfinite(p)) or np.linalg.eigvalsh(0.5 * (p + p.T)).min() < 0:
                raise ValueError("no stabilising solution")
            self.terminal_is_lqr = True
            return 0.5 * (p + p.T)
        except (ValueError, np.linalg.LinAlgError):
            self.terminal_is_lqr = False
            return 10.0 * qm

    # -- one QP --------------------------------------------------------------------------------

    def _setup(self, hess: NDArray[np.float64], a_dense: NDArray[np.float64], *bounds: Any) -> None:
        """Set OSQP up once, with the fixed patterns of :meth:`_patterns`."""
        import osqp

        p_mask, a_mask = self._patterns()
        self._p_mask_t, self._a_mask_t = p_mask.T, a_mask.T
        p_csc = sp.csc_matrix(p_mask.astype(float))
        p_csc.data = self._p_values(hess)
        a_csc = sp.csc_matrix(a_mask.astype(float))
        a_csc.data = self._a_values(a_dense)
        self._solver = osqp.OSQP()
        self._solver.setup(
            p_csc, bounds[0], a_csc, bounds[1], bounds[2], verbose=False, warm_starting=True,
            polishing=False, eps_abs=self.tolerance, eps_rel=self.tolerance,
            max_iter=self._max_iter, adaptive_rho=True, check_termination=5,
        )  # fmt: skip

    def _patterns(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Stored entries of the Hessian (its whole upper triangle) and of the constraint matrix
        (the box identity, the slack column and the dense track rows)."""
        nb = self.n_blocks
        p_mask = np.triu(np.ones((nb + 1, nb + 1), dtype=bool))
        a_mask = np.zeros((3 * nb + 1, nb + 1), dtype=bool)
        a_mask[: nb + 1, : nb + 1] = np.eye(nb + 1, dtype=bool)
        a_mask[nb + 1 :] = True
        return p_mask, a_mask

    def _p_values(self, hess: NDArray[np.float64]) -> NDArray[np.float64]:
        """CSC data of the Hessian's upper triangle (column-major order of the pattern)."""
        return hess.T[self._p_mask_t]

    def _a_values(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        """CSC data of the constraint matrix."""
        return a.T[self._a_mask_t]

    def qp(
        self,
        x0: NDArray[np.float64],
        u_nominal: NDArray[np.float64],
        disturbance: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """The condensed QP at state ``x0`` around the fine nominal inputs ``u_nominal (H,)``.

        Returns
        -------
        (hess, grad, a, lower, upper) in a dict, and the nominal trajectory: the problem
        ``min ½ zᵀ hess z + gradᵀ z`` s.t. ``lower ≤ a z ≤ upper`` over ``z = [U (nb), σ]``.
        """
        f = self.dynamics
        h, nb = self.horizon, self.n_blocks
        xs = f.rollout(x0, u_nominal, disturbance)  # (H+1, 4)
        fx, fu = f.jacobians(xs[:-1], u_nominal)
        # Sensitivities of x_1..x_H to the block inputs.
        sens = np.empty((h, 4, nb))
        s_k = np.zeros((4, nb))
        for k in range(h):
            s_k = fx[k] @ s_k
            s_k[:, k // self.block] += fu[k]
            sens[k] = s_k
        u_bar = self.blocks.T @ u_nominal / self.block  # block means of the nominal
        # Quadratic terms on x, v, ω (reference 0): ξ_k = S_k U + dev_k.
        dev = xs[1:] - sens @ u_bar  # (H, 4)
        q_quad = self.q * _QUADRATIC
        weighted = (sens * q_quad[:, None]).reshape(-1, nb)  # Q S_k stacked, (4H, nb)
        hess = 2.0 * (sens.reshape(-1, nb).T @ weighted)
        grad = 2.0 * (weighted.T @ dev.ravel())
        # Angle: q_θ (1 − cos θ), second order around the nominal with the curvature clipped
        # at 0 (convex where the rod is below the horizontal, exact above it).
        th = xs[1:, 2]
        s_th = sens[:, 2, :]  # (H, nb)
        g_th = self.q[2] * np.sin(th)
        h_th = self.q[2] * np.maximum(np.cos(th), 0.0) + 1e-6
        h_ang = s_th.T @ (s_th * h_th[:, None])
        hess += h_ang
        grad += s_th.T @ g_th - h_ang @ u_bar
        # Terminal LQR cost-to-go when the nominal ends near an upright.
        s_h = sens[-1]
        theta_ref = 2 * np.pi * np.round(xs[-1, 2] / (2 * np.pi))
        if abs(xs[-1, 2] - theta_ref) < self.terminal_angle:
            d_h = xs[-1] - np.array([0.0, 0.0, theta_ref, 0.0]) - s_h @ u_bar
            hess += 2.0 * (s_h.T @ self.terminal @ s_h)
            grad += 2.0 * (s_h.T @ self.terminal @ d_h)
        hess[np.diag_indices(nb)] += 2.0 * (self.r * self.block + self.rho)
        grad -= 2.0 * self.rho * u_bar
        hess = np.block([[hess, np.zeros((nb, 1))], [np.zeros((1, nb)), np.full((1, 1), 1e-6)]])
        grad = np.concatenate([grad, [self.slack_weight]])
        # Constraints: U box, σ ≥ 0, and x_k ± σ within ±x_max at the block ends.
        sx = sens[self.block - 1 :: self.block, 0, :]  # (nb, nb)
        cx = xs[self.block :: self.block, 0] - sx @ u_bar
        h = nb
        a = np.zeros((nb + 1 + 2 * h, nb + 1))
        a[:nb, :nb] = np.eye(nb)
        a[nb, nb] = 1.0
        a[nb + 1 : nb + 1 + h, :nb] = sx
        a[nb + 1 : nb + 1 + h, nb] = -1.0
        a[nb + 1 + h :, :nb] = sx
        a[nb + 1 + h :, nb] = 1.0
        lower = np.concatenate([-np.ones(nb), [0.0], np.full(h, -_INF), -self.x_max - cx])
        upper = np.concatenate([np.ones(nb), [_INF], self.x_max - cx, np.full(h, _INF)])
        problem = {"hess": hess, "grad": grad, "a": a, "lower": lower, "upper": upper}
        return xs, problem

    def solve(self, problem: dict[str, Any], plan: MPCPlan) -> NDArray[np.float64]:
        """Solve the QP with OSQP (set up at the first call, updated and warm-started after)."""
        hess, a = problem["hess"], problem["a"]
        # A new closed loop sets the solver up afresh: its first step does not depend on the
        # last loop's solution or step size (runs are independent of their order).
        if self._solver is None or plan.x is None:
            self._setup(hess, a, problem["grad"], problem["lower"], problem["upper"])
        else:
            self._solver.update(
                q=problem["grad"], l=problem["lower"], u=problem["upper"],
                Px=self._p_values(hess), Ax=self._a_values(a),
            )  # fmt: skip
            self._solver.warm_start(x=plan.x, y=plan.y)
        res = self._solver.solve(raise_error=False)
        plan.status = str(res.info.status)
        z = np.asarray(res.x, dtype=float)
        if not np.all(np.isfinite(z)):  # solver failure: keep the nominal plan
            return np.clip(self.blocks.T @ plan.u / self.block, -1.0, 1.0)
        plan.x, plan.y = z, np.asarray(res.y, dtype=float)
        return np.clip(z[: self.n_blocks], -1.0, 1.0)

    # -- the control law -----------------------------------------------------------------------

    def control(self, x0: NDArray[np.float64], plan: MPCPlan) -> float:
        """One RTI step from the measured state ``x0``: updates ``plan``, returns ``u_0``."""
        t0, c0 = time.perf_counter(), time.thread_time()
        x0 = np.asarray(x0, dtype=float)
        self.update_disturbance(x0, plan)
        nominal = np.concatenate([plan.u[1:], plan.u[-1:]])  # the previous plan, shifted
        xs, problem = self.qp(x0, nominal, plan.disturbance)
        blocks = self.solve(problem, plan)
        plan.u = self.blocks @ blocks
        plan.predicted = xs
        plan.expected = self.dynamics.step(x0, float(plan.u[0]))  # for the offset estimate
        self.step_times.append(time.perf_counter() - t0)
        self.step_cpu_times.append(time.thread_time() - c0)
        return float(plan.u[0])

    def update_disturbance(self, x0: NDArray[np.float64], plan: MPCPlan) -> None:
        """Offset-free correction near the upright: the one-step prediction error of the last
        step, filtered (gain :attr:`disturbance_gain`), while ``|wrap θ| <
        disturbance_angle``; it decays to zero outside (large swings are no steady offset)."""
        if plan.expected is None or self.disturbance_gain == 0:
            return
        near = abs((x0[2] + np.pi) % (2 * np.pi) - np.pi) < self.disturbance_angle
        if near:
            error = x0 - plan.expected
            plan.disturbance += self.disturbance_gain * (error - plan.disturbance)
        else:
            plan.disturbance *= 1.0 - self.disturbance_gain

    def new_plan(self) -> MPCPlan:
        """The recurrent state of a new closed loop: its nominal plan is :attr:`start_input`
        over the first block, then 0. At rest hanging the plan ``u = 0`` is a stationary point
        of the swing-up cost (its gradient vanishes, its curvature is clipped to 0), so a zero
        nominal never starts the swing; a nonzero one tilts the first linearisation."""
        plan = MPCPlan(self.horizon)
        plan.u[: self.block] = self.start_input
        return plan

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        """Commands for a batch of states; ``state`` is a list of :class:`MPCPlan` (one per
        closed loop), reset where ``episode_start`` is true."""
        n = len(states)
        starts = np.ones(n, bool) if episode_start is None else np.asarray(episode_start, bool)
        starts = np.broadcast_to(starts, (n,))
        if state is None or len(state) != n:
            state = [self.new_plan() for _ in range(n)]
        state = [self.new_plan() if s else p for p, s in zip(state, starts, strict=True)]
        u = np.array([self.control(s, p) for s, p in zip(states, state, strict=True)])
        return u, state
