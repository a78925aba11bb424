"""Rollouts around the upright for fitting models meant for balancing control.

The identification data of the paper start hanging and swing at most about ±1.5 rad around
``θ = π``: a model fitted on them knows nothing about the upright. :func:`collect_upright_rollouts`
produces data where a balancing controller acts:

Protocol
--------
1. **Starts**: uniform in a box around the upright ``[0, 0, 0, 0]`` with half-widths
   ``start_box = (x [m], v [m/s], θ [rad], ω [rad/s])`` (default ``(0.2, 0.2, 0.25, 0.5)``).
2. **Excitation** (``excitation=``):

   ``"random"`` (default)
       piecewise-constant commands, a new value ``u ~ U(−amplitude, amplitude)`` every
       ``hold_steps`` samples (default 5, i.e. 50 ms): broadband, the classical choice for
       identification of an unstable plant over short horizons.
   ``"sinusoidal"``
       the paper's ``u = A sin(ω t + φ)`` with ``A ∈ (0.1, amplitude)``, ``ω ∈ (π, 3π)`` rad/s,
       ``φ ∈ (0, 2π)`` drawn per rollout.
   ``"mixed"``
       every other rollout of each kind.

   Optionally a linear state feedback ``u = −K s + excitation`` (``feedback_gain=K``, shape
   ``(4,)`` or ``(1, 4)``), clipped to [−1, 1]: with a stabilizing ``K`` the rollouts stay near
   the upright longer (closed-loop identification; the model still regresses on the applied
   ``u``, so the data stay valid for EDMD).
3. **End**: a rollout ends at ``max_steps`` inputs, or at the first state that leaves the track
   (``|x| > track_limit``) or the angle band (``|wrap(θ)| > angle_band``); that state is kept
   (it is a genuine sample of the dynamics), later ones are not simulated. Rollouts shorter than
   ``min_steps`` are dropped (they carry too little information per start; documented count in
   the returned order: kept rollouts only).

The physics is :func:`pendulum_env.dynamics.rk4_step`, batched over all rollouts at once.
:func:`upright_rollouts` returns :class:`pendulum_env.rollouts.Rollout` objects (the rollout type
of both data modules); :func:`collect_upright_rollouts` returns the same rollouts in their tuple
form ``(states (T+1, 4), inputs (T, 1), dt)``, which :class:`koopman_models.data.Trajectory` and
:func:`koopman_models.data.as_trajectories` accept (this module does not import
:mod:`koopman_models`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DT, PAPER_AMPLITUDE, PAPER_OMEGA, PAPER_PHASE, TRACK_LIMIT
from pendulum_env.dynamics import CartPendulumParams, rk4_step, wrap_angle
from pendulum_env.rollouts import Rollout, RolloutTuple, as_tuples, split_rollouts
from pendulum_env.validation import check_integer

__all__ = [
    "DEFAULT_START_BOX",
    "Rollout",
    "RolloutTuple",
    "collect_upright_rollouts",
    "split_rollouts",
    "upright_rollouts",
]

#: Half-widths ``(x [m], v [m/s], θ [rad], ω [rad/s])`` of the uniform start box around upright.
DEFAULT_START_BOX: tuple[float, float, float, float] = (0.2, 0.2, 0.25, 0.5)

_EXCITATIONS = ("random", "sinusoidal", "mixed")


def _inputs(
    rng: np.random.Generator,
    n: int,
    steps: int,
    dt: float,
    excitation: str,
    amplitude: float,
    hold_steps: int,
) -> NDArray[np.float64]:
    """Open-loop excitation ``(n, steps)``."""
    n_hold = -(-steps // hold_steps)
    rand = rng.uniform(-amplitude, amplitude, size=(n, n_hold))
    rand = np.repeat(rand, hold_steps, axis=1)[:, :steps]
    amp = rng.uniform(min(PAPER_AMPLITUDE[0], amplitude), amplitude, size=(n, 1))
    omega = rng.uniform(*PAPER_OMEGA, size=(n, 1))
    phase = rng.uniform(*PAPER_PHASE, size=(n, 1))
    sine = amp * np.sin(omega * (np.arange(steps) * dt) + phase)
    if excitation == "random":
        return rand
    if excitation == "sinusoidal":
        return sine
    return np.where((np.arange(n) % 2 == 0)[:, None], rand, sine)


def collect_upright_rollouts(n_rollouts: int = 100, **kwargs: Any) -> list[RolloutTuple]:
    """:func:`upright_rollouts` in the tuple form: ``[(states, inputs, dt), ...]``.

    The same keywords and the same rollouts, as the tuples ``koopman_models`` accepts.
    """
    return as_tuples(upright_rollouts(n_rollouts, **kwargs))


def upright_rollouts(
    n_rollouts: int = 100,
    *,
    seed: int | None = 0,
    params: CartPendulumParams | None = None,
    dt: float = DT,
    substeps: int = 1,
    max_steps: int = 150,
    min_steps: int = 10,
    start_box: ArrayLike = DEFAULT_START_BOX,
    excitation: str = "random",
    amplitude: float = 0.5,
    hold_steps: int = 5,
    track_limit: float = TRACK_LIMIT,
    angle_band: float = 0.8,
    feedback_gain: ArrayLike | None = None,
) -> list[Rollout]:
    """Simulate short excited rollouts that start near the upright (protocol in the module doc).

    Parameters
    ----------
    n_rollouts : int
        Number of rollouts simulated (before dropping those shorter than ``min_steps``).
    seed : int or None
        Seed of the generator (starts and excitation).
    params : CartPendulumParams, optional
        Plant parameters (Table 1 by default).
    dt : float
        Sampling period [s].
    substeps : int
        RK4 sub-steps per ``dt``.
    max_steps, min_steps : int
        Longest rollout (inputs) and shortest one kept.
    start_box : array_like, shape (4,)
        Half-widths of the uniform start box ``(x [m], v [m/s], θ [rad], ω [rad/s])``.
    excitation : {"random", "sinusoidal", "mixed"}
    amplitude : float
        Largest command of the excitation, in (0, 1].
    hold_steps : int
        Samples each random level is held.
    track_limit : float
        [m]; leaving ``|x| <= track_limit`` ends a rollout.
    angle_band : float
        [rad]; leaving ``|wrap(θ)| <= angle_band`` ends a rollout.
    feedback_gain : array_like, shape (4,) or (1, 4), optional
        Linear state feedback added to the excitation, ``u = clip(−K s + e, −1, 1)``.

    Returns
    -------
    list of Rollout
        ``states (T+1, 4)``, ``inputs (T, 1)``, ``dt`` (the true states: no measurement).

    Raises
    ------
    ValueError
        On invalid sizes, box, amplitude, limits, excitation name or gain shape.
    """
    for name, value in (
        ("n_rollouts", n_rollouts),
        ("max_steps", max_steps),
        ("min_steps", min_steps),
        ("hold_steps", hold_steps),
        ("substeps", substeps),
    ):
        check_integer(name, value)
    if min_steps > max_steps:
        raise ValueError(f"min_steps ({min_steps}) must be <= max_steps ({max_steps})")
    if excitation not in _EXCITATIONS:
        raise ValueError(f"excitation must be one of {_EXCITATIONS}, got {excitation!r}")
    if not (0.0 < float(amplitude) <= 1.0):
        raise ValueError(f"amplitude must be in (0, 1], got {amplitude!r}")
    box = np.asarray(start_box, dtype=float)
    if box.shape != (4,) or not np.all(np.isfinite(box)) or np.any(box < 0):
        raise ValueError(f"start_box must be 4 finite half-widths >= 0, got {start_box!r}")
    for name, value in (("dt", dt), ("track_limit", track_limit), ("angle_band", angle_band)):
        if not (math.isfinite(float(value)) and float(value) > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    if box[0] >= track_limit or box[2] >= angle_band:
        raise ValueError("start_box must lie inside the track and the angle band")
    gain = None
    if feedback_gain is not None:
        gain = np.asarray(feedback_gain, dtype=float).reshape(-1)
        if gain.shape != (4,) or not np.all(np.isfinite(gain)):
            raise ValueError(f"feedback_gain must have shape (4,) or (1, 4), got {feedback_gain!r}")
    params = CartPendulumParams() if params is None else params

    rng = np.random.default_rng(seed)
    n, steps = int(n_rollouts), int(max_steps)
    s = rng.uniform(-box, box, size=(n, 4))
    excite = _inputs(rng, n, steps, float(dt), excitation, float(amplitude), int(hold_steps))
    states = np.empty((steps + 1, n, 4))
    inputs = np.zeros((steps, n))
    states[0] = s
    length = np.full(n, steps)  # number of inputs of each rollout
    alive = np.ones(n, dtype=bool)
    for k in range(steps):
        u = excite[:, k]
        if gain is not None:
            u = np.clip(u - s @ gain, -1.0, 1.0)
        inputs[k] = u
        s = rk4_step(s, u, float(dt), int(substeps), params)
        states[k + 1] = s
        out = (np.abs(s[:, 0]) > track_limit) | (np.abs(wrap_angle(s[:, 2])) > angle_band)
        ended = alive & out
        length[ended] = k + 1
        alive &= ~out
        if not alive.any():
            break
    return [
        Rollout(states[: length[i] + 1, i].copy(), inputs[: length[i], i, None].copy(), float(dt))
        for i in range(n)
        if length[i] >= min_steps
    ]
