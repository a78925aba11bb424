"""Closed-loop evaluation of controllers on the nonlinear cart-pendulum, batched over starts.

Every function here simulates ``N`` closed loops at once with the batched RK4 of
:func:`pendulum_env.dynamics.rk4_step` (no Python loop over starts, one call of the controller's
batched ``predict`` per step), so a region-of-attraction grid of a few hundred starts over 10 s
takes about a second. The env path of the same evaluation (SB3 envs, for the RL agents) is
:func:`agents.rl.evaluation.evaluate_agent`; both judge a run with a
:class:`agents.success.SuccessCriterion`.

Success criterion (:func:`simulate`, ``criterion=``)
    Default :data:`agents.success.BALANCE_SETTLED`: a start is *balanced* when, over the whole
    horizon (default 10 s), the cart stays within the track (``|x| ≤ 0.5 m``), the rod never falls
    below the horizontal (``|wrap(θ)| < π/2``), every state stays finite, and over the last 1 s
    the rod is upright within 0.1 rad. :data:`agents.success.SWINGUP_CAUGHT` judges a swing-up
    from hanging.

Measurement in the loop (``noise=True`` or a :class:`Measurement`)
    The controller then sees, instead of the true state, the estimate of two steady-state
    constant-acceleration Kalman filters
    (:class:`pendulum_env.estimation.ConstantAccelerationKalman`, the filter of
    :class:`pendulum_env.wrappers.KalmanVelocityEstimator`) fed with encoder readings
    ``y = res · round([x, θ] / res) + w`` (the model of
    :class:`pendulum_env.wrappers.EncoderNoise`, same defaults), batched over the starts.

The plots of these results are the lqr job's (:mod:`koopman_pendulum.lqr.figures`); the library
imports no matplotlib.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.policy import Policy
from agents.success import BALANCE_SETTLED, FAILURE_REASONS, SuccessCriterion
from pendulum_env.dynamics import CartPendulumParams, rk4_step, wrap_angle
from pendulum_env.estimation import state_estimate
from pendulum_env.measurement import MeasurementModel

__all__ = [
    "ClosedLoopResult",
    "Measurement",
    "RegionOfAttraction",
    "evaluate_controller",
    "region_of_attraction",
    "simulate",
]


#: The encoder + Kalman measurement model of the wrappers, batched (one definition, in
#: :mod:`pendulum_env.measurement`); kept under this name for the evaluation's callers.
Measurement = MeasurementModel


@dataclass
class ClosedLoopResult:
    """Outcome of :func:`simulate` for ``N`` starts.

    Attributes
    ----------
    success : ndarray of bool, shape (N,)
    failed_step : ndarray of int, shape (N,)
        First step at which a start failed (``steps`` if it never did).
    final_states : ndarray, shape (N, 4)
    cost : ndarray, shape (N,)
        ``Σ_k (sᵀ Q s + R u²) dt`` over the steps before failure, with the evaluation weights
        ``Q = diag(1, 0.1, 10, 0.1)``, ``R = 1`` (wrapped angle; comparable between controllers).
    states, inputs : ndarray or None
        ``(steps+1, N, 4)`` and ``(steps, N)`` when recorded (a failed loop is frozen at its
        last valid state).
    dt : float
    reason : ndarray of str, shape (N,)
        ``""`` (success), ``"track"``, ``"fell"`` (below the horizontal), ``"nonfinite"`` or
        ``"unsettled"`` (not within the settle band in the final window).
    """

    success: NDArray[np.bool_]
    failed_step: NDArray[np.int64]
    final_states: NDArray[np.float64]
    cost: NDArray[np.float64]
    states: NDArray[np.float64] | None = None
    inputs: NDArray[np.float64] | None = None
    dt: float = 0.01
    reason: NDArray[np.str_] | None = None

    @property
    def success_rate(self) -> float:
        """Share of the starts that succeeded."""
        return float(np.mean(self.success))


_EVAL_Q = np.array([1.0, 0.1, 10.0, 0.1])


def _as_starts(starts: ArrayLike) -> NDArray[np.float64]:
    s = np.atleast_2d(np.asarray(starts, dtype=float))
    if s.ndim != 2 or s.shape[1] != 4 or not np.all(np.isfinite(s)):
        raise ValueError(f"starts must be finite states of shape (N, 4), got {np.shape(starts)}")
    return s


def _actions(controller: Policy, obs: NDArray[np.float64], state: Any, first: bool) -> Any:
    episode_start = np.full(obs.shape[0], first)
    action, state = controller.predict(obs, state=state, episode_start=episode_start)
    u = np.asarray(action, dtype=float).reshape(obs.shape[0], -1)[:, 0]
    return np.clip(np.nan_to_num(u), -1.0, 1.0), state


def simulate(
    controller: Policy,
    starts: ArrayLike,
    *,
    criterion: SuccessCriterion = BALANCE_SETTLED,
    params: CartPendulumParams | None = None,
    duration: float = 10.0,
    dt: float = 0.01,
    substeps: int = 1,
    noise: bool | Measurement = False,
    seed: int | None = 0,
    record: bool = False,
) -> ClosedLoopResult:
    """Run ``N`` closed loops of a controller on the nonlinear plant, judged by ``criterion``.

    Parameters
    ----------
    controller : Policy
        Batched ``predict(obs (N, 4), state=None, episode_start=None) -> (actions, state)``
        (SB3 policies, :mod:`agents.lqr`, :mod:`agents.swingup`, :mod:`agents.rl.agent`).
    starts : array_like, shape (N, 4)
        Start states ``[x [m], v [m/s], θ [rad], ω [rad/s]]``.
    criterion : SuccessCriterion
        Success rule (default :data:`agents.success.BALANCE_SETTLED`; module docstring).
    params : CartPendulumParams, optional
        Test plant (a mismatch study passes other parameters than the design's).
    duration : float
        Horizon [s].
    dt : float
        Control period [s] (zero-order hold).
    substeps : int
        RK4 sub-steps per ``dt``.
    noise : bool or Measurement
        Put encoder readings and Kalman estimates in the loop.
    seed : int or None
        Seed of the measurement noise.
    record : bool
        Keep the whole trajectories (memory ``(steps+1) N 4`` floats).

    Returns
    -------
    ClosedLoopResult
    """
    s = _as_starts(starts)
    params = CartPendulumParams() if params is None else params
    if not (duration > 0 and dt > 0):
        raise ValueError("duration and dt must be > 0")
    steps = round(duration / dt)
    settle_from = steps - criterion.window_steps(dt)
    n = s.shape[0]
    meas = Measurement() if noise is True else (noise or None)
    rng = np.random.default_rng(seed)
    kf = z = None
    if meas is not None:
        kf = meas.kalman_filter(dt)  # the wrapper's filter, run batched over the N loops
        z = kf.start(meas.read(s, rng))
    alive = np.ones(n, dtype=bool)
    failed = np.full(n, steps, dtype=np.int64)
    cost = np.zeros(n)
    states = np.empty((steps + 1, n, 4)) if record else None
    inputs = np.empty((steps, n)) if record else None
    if states is not None:
        states[0] = s
    ctrl_state: Any = None
    code = np.zeros(n, dtype=np.int8)
    unsettled_code = FAILURE_REASONS.index("unsettled")
    for k in range(steps):
        obs = s if z is None else state_estimate(z)
        u, ctrl_state = _actions(controller, obs, ctrl_state, k == 0)
        u = np.where(alive, u, 0.0)
        with np.errstate(all="ignore"):
            s_new = rk4_step(s, u, dt, substeps, params)
        why = criterion.failures(s_new)
        if k + 1 > settle_from:
            why = np.where((why == 0) & ~criterion.upright(s_new), unsettled_code, why)
        ok = why == 0
        newly = alive & ~ok
        code[newly] = why[newly]
        failed[newly] = k + 1
        dev = np.column_stack([s[:, 0], s[:, 1], wrap_angle(s[:, 2]), s[:, 3]])
        cost += np.where(alive, (dev**2 @ _EVAL_Q + u**2) * dt, 0.0)
        alive &= ok
        # Failed loops are frozen at their last valid state (no overflow, no wasted work).
        s = np.where(alive[:, None], s_new, s)
        if z is not None:
            z = kf.step(z, meas.read(s, rng))
        if states is not None:
            states[k + 1] = s
            inputs[k] = u
    reason = np.asarray(FAILURE_REASONS, dtype="<U9")[code]
    return ClosedLoopResult(alive.copy(), failed, s.copy(), cost, states, inputs, dt, reason)


@dataclass
class RegionOfAttraction:
    """A success map over a grid of starts (``success[i, j]`` at ``second[i]``, ``theta[j]``).

    Attributes
    ----------
    theta : ndarray, shape (nθ,)
        Start angles [rad].
    second : ndarray, shape (ns,)
        Values of the second axis (``"x"`` [m] or ``"omega"`` [rad/s]).
    axis : str
    success : ndarray of bool, shape (ns, nθ)
    area : float
        Area of the success region: successful cells × cell area [rad·m or rad²/s].
    fraction : float
        Share of the grid that succeeds.
    small_angle_rate : float
        Success rate over the grid points with ``|θ0| ≤ 0.2 rad``.
    cost : ndarray, shape (ns, nθ)
    """

    theta: NDArray[np.float64]
    second: NDArray[np.float64]
    axis: str
    success: NDArray[np.bool_]
    area: float
    fraction: float
    small_angle_rate: float
    cost: NDArray[np.float64]
    fixed: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures."""
        ok = self.success
        return {
            "axis": self.axis,
            "area": self.area,
            "fraction": self.fraction,
            "small_angle_rate": self.small_angle_rate,
            "n_starts": int(ok.size),
            "n_success": int(ok.sum()),
            "mean_cost_success": float(self.cost[ok].mean()) if ok.any() else None,
            "theta_range": [float(self.theta[0]), float(self.theta[-1])],
            "second_range": [float(self.second[0]), float(self.second[-1])],
            "fixed": self.fixed,
        }

    def extent(self) -> tuple[float, float, float, float]:
        """Edges ``(θ_min, θ_max, second_min, second_max)`` of the grid's cells (for a map)."""
        dth, dse = _cell(self.theta) / 2, _cell(self.second) / 2
        return (
            self.theta[0] - dth,
            self.theta[-1] + dth,
            self.second[0] - dse,
            self.second[-1] + dse,
        )


def _cell(values: NDArray[np.float64]) -> float:
    return float(np.mean(np.diff(values))) if values.size > 1 else 1.0


def _grid_starts(
    theta: NDArray[np.float64], second: NDArray[np.float64], axis: str, x0: float, omega0: float
) -> tuple[NDArray[np.float64], dict[str, float]]:
    if theta.ndim != 1 or second.ndim != 1 or theta.size < 1 or second.size < 1:
        raise ValueError("theta and second must be non-empty 1-d sequences")
    if axis not in ("x", "omega"):
        raise ValueError(f"axis must be 'x' or 'omega', got {axis!r}")
    tt, ss = np.meshgrid(theta, second)
    starts = np.zeros((tt.size, 4))
    starts[:, 2] = tt.ravel()
    if axis == "x":
        starts[:, 0] = ss.ravel()
        starts[:, 3] = omega0
        return starts, {"v0": 0.0, "omega0": float(omega0)}
    starts[:, 0] = x0
    starts[:, 3] = ss.ravel()
    return starts, {"x0": float(x0), "v0": 0.0}


def _roa(
    theta: NDArray[np.float64],
    second: NDArray[np.float64],
    axis: str,
    success: NDArray[np.bool_],
    cost: NDArray[np.float64],
    fixed: dict[str, float],
) -> RegionOfAttraction:
    ok = success.reshape(second.size, theta.size)
    small = np.abs(theta) <= 0.2 + 1e-12
    rate = float(ok[:, small].mean()) if small.any() else float("nan")
    return RegionOfAttraction(
        theta=theta,
        second=second,
        axis=axis,
        success=ok,
        area=float(ok.sum()) * _cell(theta) * _cell(second),
        fraction=float(ok.mean()),
        small_angle_rate=rate,
        cost=cost.reshape(ok.shape),
        fixed=fixed,
    )


def region_of_attraction(
    controller: Policy,
    theta: Sequence[float] | NDArray[np.float64],
    second: Sequence[float] | NDArray[np.float64],
    *,
    axis: str = "x",
    x0: float = 0.0,
    omega0: float = 0.0,
    **simulate_kw: Any,
) -> RegionOfAttraction:
    """Success map of starts on a grid (all starts simulated in one batch).

    Parameters
    ----------
    controller : object
        Batched ``predict`` (see :func:`simulate`).
    theta : sequence of float
        Start angles [rad] (evenly spaced).
    second : sequence of float
        Start cart positions [m] (``axis="x"``, at rest or with ``omega0``) or start angular
        velocities [rad/s] (``axis="omega"``, at ``x0``).
    axis : {"x", "omega"}
    x0, omega0 : float
        The fixed coordinate of the other axis.
    **simulate_kw
        Passed to :func:`simulate` (``params``, ``noise``, ``duration``, ...).

    Returns
    -------
    RegionOfAttraction
    """
    th = np.asarray(theta, dtype=float)
    sec = np.asarray(second, dtype=float)
    starts, fixed = _grid_starts(th, sec, axis, x0, omega0)
    res = simulate(controller, starts, **simulate_kw)
    return _roa(th, sec, axis, res.success, res.cost, fixed)


def evaluate_controller(
    controller: Policy,
    theta: Sequence[float] | NDArray[np.float64],
    x_values: Sequence[float] | NDArray[np.float64],
    omega_values: Sequence[float] | NDArray[np.float64],
    *,
    small_angles: Sequence[float] | NDArray[np.float64] | None = None,
    **simulate_kw: Any,
) -> dict[str, Any]:
    """Both success maps and the small-angle rate of one controller, in a single batch.

    Returns
    -------
    dict
        ``"x_map"`` (θ0 × x0 at rest), ``"omega_map"`` (θ0 × ω0 at the centre), both
        :class:`RegionOfAttraction`, and ``"small_angle_rate"``: success from rest at the centre
        for ``small_angles`` (default 21 angles in [−0.2, 0.2] rad).
    """
    th = np.asarray(theta, dtype=float)
    xs = np.asarray(x_values, dtype=float)
    om = np.asarray(omega_values, dtype=float)
    small = np.linspace(-0.2, 0.2, 21) if small_angles is None else np.asarray(small_angles)
    s1, f1 = _grid_starts(th, xs, "x", 0.0, 0.0)
    s2, f2 = _grid_starts(th, om, "omega", 0.0, 0.0)
    s3 = np.zeros((small.size, 4))
    s3[:, 2] = small
    res = simulate(controller, np.concatenate([s1, s2, s3]), **simulate_kw)
    a, b = len(s1), len(s1) + len(s2)
    return {
        "x_map": _roa(th, xs, "x", res.success[:a], res.cost[:a], f1),
        "omega_map": _roa(th, om, "omega", res.success[a:b], res.cost[a:b], f2),
        "small_angle_rate": float(res.success[b:].mean()),
    }
