r"""Large-swing excitation from hanging, sized from the rig itself: no controller needed.

A model that is to balance the rod must see ``cos θ`` change sign, i.e. swings far from hanging
(up to about 2.3 rad), yet a rig owner without a controller can only excite it from hanging.
The protocol, each step measurable on the rig:

1. **Free swing** (:func:`free_swing_frequency`): nudge the rod by hand, log ``θ`` with the
   motor off for a few periods; the small-oscillation angular frequency ``ω_n`` is ``2π`` over
   the mean interval between upward crossings of the mean angle.
2. **Frequency**: ``ω`` drawn per rollout in :data:`FREQUENCY_BAND` ``× ω_n``: just below the
   small-swing resonance, since a pendulum softens at large amplitude (its period grows).
3. **Amplitude** (:class:`AmplitudeStaircase`): the swing a given amplitude reaches depends on
   the force gain, the masses and the friction; the staircase starts small and scales the next
   rollout's amplitude by ``target / swing reached`` (at most ×2, at least ×½), the target
   swing drawn per rollout in :data:`SWING_TARGET`. A rollout that goes over
   :data:`SWING_LIMIT` or leaves the track is discarded and the amplitude cut by half; one
   below :data:`SWING_MIN` (the first probes) is discarded too.
4. **Envelope**: ``u = A r(t) sin(ω t + φ)`` with a linear ramp ``r`` over
   :data:`RAMP_PERIODS` periods: a sinusoid switched on at once gives the cart a mean velocity
   ``G A cos φ / (M ω)``, which an almost frictionless rig never loses.
5. **Duration**: :data:`ROLLOUT_PERIODS` periods of ``2π / ω_n`` (at least 5 s), so that the
   resonance builds up on slow, long poles as on short ones.

:func:`resonant_hanging_log` runs the protocol on the simulator (RK4 of
:mod:`pendulum_env.dynamics`) for a given rig, as a rig owner would on hardware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DT
from pendulum_env.dynamics import CartPendulumParams, rk4_step

__all__ = [
    "FREQUENCY_BAND",
    "RAMP_PERIODS",
    "ROLLOUT_PERIODS",
    "SWING_LIMIT",
    "SWING_MIN",
    "SWING_TARGET",
    "AmplitudeStaircase",
    "excitation_signal",
    "free_swing_frequency",
    "resonant_hanging_log",
]

#: ω / ω_n of the excitation: the nominal rig's large-swing protocol (4.6-5.2 rad/s against its
#: measured ω_n ≈ 5.3 rad/s) expressed relative to the resonance.
FREQUENCY_BAND = (0.85, 1.0)
#: Largest swing from hanging kept [rad]: 0.84 rad short of upright, the rod never goes over.
SWING_LIMIT = 2.3
#: Target swing from hanging drawn per rollout [rad]: large, so that cos θ spans past 0.
SWING_TARGET = (1.6, 2.2)
#: Smallest swing kept [rad]: the staircase's first, small probes are not data for the upright.
SWING_MIN = 1.5
#: Ramp-in of the excitation, in periods of ω_n: the cart's mean velocity shrinks with it.
RAMP_PERIODS = 2.0
#: Rollout duration in periods of ω_n (the nominal rig's 5 s are about 4 periods).
ROLLOUT_PERIODS = 5.0


def free_swing_frequency(theta: ArrayLike, dt: float) -> float:
    """Small-oscillation angular frequency [rad/s] of a free-swing log of the rod angle.

    Parameters
    ----------
    theta : array_like, shape (T,)
        Rod angle [rad] of a free swing (motor off) about hanging.
    dt : float
        Sampling period [s].

    Raises
    ------
    ValueError
        Fewer than two full periods in the log.
    """
    th = np.asarray(theta, dtype=float).ravel()
    s = th - th.mean()
    # Upward crossings of the mean only: an offset of the mean shifts them all alike.
    idx = np.flatnonzero((s[:-1] < 0.0) & (s[1:] >= 0.0))
    if idx.size < 3:
        raise ValueError(
            f"the free-swing log has {idx.size} upward crossings of its mean angle; need 3 "
            "(two periods)"
        )
    t = (idx + s[idx] / (s[idx] - s[idx + 1])) * float(dt)  # linear interpolation
    period = (t[-1] - t[0]) / (t.size - 1)
    return 2.0 * math.pi / period


def excitation_signal(
    amplitude: float, omega: float, phase: float, ramp: float, steps: int, dt: float
) -> NDArray[np.float64]:
    """``u_k = A min(1, t_k / ramp) sin(ω t_k + φ)``, ``t_k = k dt``, shape ``(steps,)``."""
    t = np.arange(int(steps)) * float(dt)
    envelope = np.minimum(1.0, t / ramp) if ramp > 0 else np.ones_like(t)
    return float(amplitude) * envelope * np.sin(float(omega) * t + float(phase))


@dataclass
class AmplitudeStaircase:
    """Amplitude of the next rollout from the swing the last one reached (module docstring)."""

    amplitude: float = 0.1  #: normalized command of the next rollout
    history: list[tuple[float, float, bool]] = field(default_factory=list)

    def update(self, swing: float, kept: bool, target: float) -> None:
        """Record a rollout (its largest swing [rad], whether it was kept) and set the next."""
        self.history.append((self.amplitude, float(swing), bool(kept)))
        if not kept:
            factor = 0.5
        else:
            factor = float(np.clip(target / max(float(swing), 1e-3), 0.5, 2.0))
        self.amplitude = float(min(1.0, self.amplitude * factor))


def _free_swing(params: CartPendulumParams, dt: float, substeps: int) -> NDArray[np.float64]:
    """θ over 10 s after the rod is let go at 0.2 rad from hanging, the motor off."""
    s = np.array([0.0, 0.0, math.pi + 0.2, 0.0])
    out = np.empty(round(10.0 / dt))
    for k in range(out.size):
        out[k] = s[2]
        s = rk4_step(s, 0.0, dt, substeps, params)
    return out


def _rollout(
    u: NDArray[np.float64], params: CartPendulumParams, track_limit: float, dt: float,
    substeps: int,
) -> tuple[NDArray[np.float64], bool]:  # fmt: skip
    """States ``(T+1, 4)`` from hanging at rest, and whether the cart stayed on the track."""
    states = np.empty((u.size + 1, 4))
    states[0] = (0.0, 0.0, math.pi, 0.0)
    for k in range(u.size):
        states[k + 1] = rk4_step(states[k], u[k], dt, substeps, params)
        if abs(states[k + 1, 0]) > track_limit:
            return states[: k + 2], False
    return states, True


def resonant_hanging_log(
    params: CartPendulumParams, track_limit: float, n_rollouts: int = 12, *, seed: int = 0,
    dt: float = DT, substeps: int = 1, max_rollouts: int = 60,
) -> tuple[list[tuple[NDArray, NDArray, float]], dict[str, object]]:  # fmt: skip
    """Run the protocol (module docstring) on the simulated rig: ``n_rollouts`` kept rollouts.

    Returns
    -------
    rollouts : list of (states (T+1, 4), inputs (T, 1), dt)
        The kept rollouts, from hanging at rest, ``SWING_MIN ≤ max |θ − π| ≤ SWING_LIMIT``.
    info : dict
        ``omega_n`` [rad/s], ``steps`` per rollout, the staircase's ``history``
        (amplitude, swing [rad], kept) and ``max_swing`` of the kept rollouts [rad].

    Raises
    ------
    RuntimeError
        When ``max_rollouts`` attempts did not give ``n_rollouts`` kept ones.
    """
    rng = np.random.default_rng(seed)
    omega_n = free_swing_frequency(_free_swing(params, dt, substeps), dt)
    period = 2.0 * math.pi / omega_n
    steps = max(round(5.0 / dt), round(ROLLOUT_PERIODS * period / dt))
    stair = AmplitudeStaircase()
    kept: list[tuple[NDArray, NDArray, float]] = []
    for _ in range(int(max_rollouts)):
        omega = omega_n * rng.uniform(*FREQUENCY_BAND)
        target = rng.uniform(*SWING_TARGET)
        phase = rng.uniform(0.0, 2.0 * math.pi)
        u = excitation_signal(stair.amplitude, omega, phase, RAMP_PERIODS * period, steps, dt)
        states, on_track = _rollout(u, params, track_limit, dt, substeps)
        swing = float(np.max(np.abs(states[:, 2] - math.pi)))
        ok = on_track and swing <= SWING_LIMIT
        stair.update(swing, ok, target)
        if ok and swing >= SWING_MIN:
            kept.append((states, u[:, None].copy(), float(dt)))
            if len(kept) == n_rollouts:
                break
    else:
        raise RuntimeError(
            f"{len(kept)} of {n_rollouts} rollouts kept after {max_rollouts} attempts "
            f"(amplitude, swing, kept: {stair.history[-5:]})"
        )
    info = {
        "omega_n": omega_n,
        "steps": steps,
        "history": stair.history,
        "max_swing": max(float(np.max(np.abs(s[:, 2] - math.pi))) for s, _, _ in kept),
    }
    return kept, info
