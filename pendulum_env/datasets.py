"""Data collection for identification: sinusoidally excited rollouts from hanging at rest.

:func:`collect_excitation_rollouts` runs the paper's protocol (sections 2 and 4): each rollout
starts hanging at rest, ``[0, 0, π, 0]``, and is driven by ``u = A sin(ω t + φ)`` with ``A``,
``ω``, ``φ`` drawn uniformly per rollout (eq. 21). Two measurement modes:

``measurement=None`` (simulation, section 2)
    the model sees the true state.
``measurement="encoder"`` (simulated rig, section 4)
    the readings ``[x, θ]`` of :class:`~pendulum_env.wrappers.EncoderNoise` (quantized and noisy),
    filtered online by :class:`~pendulum_env.wrappers.KalmanVelocityEstimator` into estimates of
    ``[x, v, θ, ω]``; the model is fitted on these, and the true states come along for testing.

For a given seed, both modes draw the same excitations and the same true trajectories (the
encoder noise has its own stream), so a measured data set is the simulated one seen through the
encoders, as in the paper ("the training and testing sets correspond with the ones that are used
in the simulation results").

The paper says its ranges keep the cart inside the track; with our track (±0.5 m, an assumption)
a few draws do not. A rollout that terminates early (the cart leaves the track) is discarded and
redrawn from the same random stream; the number of discarded draws is reported on each rollout.

This module does not import :mod:`koopman_models`; each rollout gives ``(states, inputs, dt)``
with :meth:`ExcitationRollout.as_tuple`, which ``koopman_models.Trajectory`` accepts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["ExcitationRollout", "as_tuples", "collect_excitation_rollouts"]

Range = float | tuple[float, float]

#: Excitation ranges of the paper (eq. 21): A (normalized command), ω [rad/s], φ [rad].
PAPER_AMPLITUDE: tuple[float, float] = (0.1, 1.0)
PAPER_OMEGA: tuple[float, float] = (math.pi, 3.0 * math.pi)
PAPER_PHASE: tuple[float, float] = (0.0, 2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class ExcitationRollout:
    """One excited rollout.

    Attributes
    ----------
    states : ndarray, shape (T+1, 4)
        What a model is fitted on: the true states (``measurement=None``) or the Kalman
        estimates of ``[x, v, θ, ω]`` (``measurement="encoder"``).
    inputs : ndarray, shape (T, 1)
        Applied commands ``u_0 … u_{T-1}`` (``u_k`` acts between ``states[k]`` and
        ``states[k+1]``).
    dt : float
        Sampling period [s].
    true_states : ndarray, shape (T+1, 4)
        The simulator's true states (equal to ``states`` without measurement).
    measurements : ndarray, shape (T+1, 2) or None
        Encoder readings ``[x, θ]`` (``None`` without measurement).
    excitation : dict
        ``{"amplitude", "omega", "phase"}`` of this rollout.
    seed : int
        Seed of the env reset that produced it (replays it exactly).
    rejected : int
        Draws discarded before this one because the cart left the track.
    """

    states: NDArray[np.float64]
    inputs: NDArray[np.float64]
    dt: float
    true_states: NDArray[np.float64]
    measurements: NDArray[np.float64] | None = None
    excitation: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    rejected: int = 0

    @property
    def n_samples(self) -> int:
        """Number of steps ``T`` (= snapshot pairs, = inputs)."""
        return int(self.inputs.shape[0])

    def as_tuple(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """``(states, inputs, dt)``, the form ``koopman_models.Trajectory`` accepts."""
        return self.states, self.inputs, self.dt

    def true_tuple(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """``(true_states, inputs, dt)``: the same rollout with the simulator's true states."""
        return self.true_states, self.inputs, self.dt


def as_tuples(
    rollouts: Sequence[ExcitationRollout], *, true: bool = False
) -> list[tuple[NDArray[np.float64], NDArray[np.float64], float]]:
    """``(states, inputs, dt)`` of each rollout (``true=True``: with the true states)."""
    return [r.true_tuple() if true else r.as_tuple() for r in rollouts]


def _pair(name: str, value: Range) -> tuple[float, float]:
    if np.ndim(value) == 0:
        low = high = float(value)  # type: ignore[arg-type]
    else:
        low, high = (float(v) for v in value)  # type: ignore[union-attr]
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise ValueError(f"{name} must be a finite float or (low, high) with low <= high")
    return low, high


def _make_env(
    n_samples: int,
    env_id: str,
    env_kwargs: Mapping[str, Any],
    measurement: str | None,
    encoder_kwargs: Mapping[str, Any],
    kalman_kwargs: Mapping[str, Any],
) -> gym.Env:
    import pendulum_env  # noqa: F401  (registers the ids)
    from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator, SinusoidalExcitation

    env: gym.Env = gym.make(env_id, max_episode_steps=n_samples, **dict(env_kwargs))
    env = SinusoidalExcitation(env)
    if measurement == "encoder":
        env = KalmanVelocityEstimator(EncoderNoise(env, **dict(encoder_kwargs)), **kalman_kwargs)
    return env


def collect_excitation_rollouts(
    n_rollouts: int,
    n_samples: int,
    *,
    seed: int,
    env_id: str = "pendulum_env/CartPendulum-v0",
    measurement: Literal["encoder"] | None = None,
    amplitude: Range = PAPER_AMPLITUDE,
    omega: Range = PAPER_OMEGA,
    phase: Range = PAPER_PHASE,
    env_kwargs: Mapping[str, Any] | None = None,
    encoder_kwargs: Mapping[str, Any] | None = None,
    kalman_kwargs: Mapping[str, Any] | None = None,
    max_rejections: int = 1000,
) -> list[ExcitationRollout]:
    """Collect rollouts from hanging at rest under ``u = A sin(ω t + φ)`` (paper eq. 21).

    Parameters
    ----------
    n_rollouts : int
        Number of rollouts (>= 1).
    n_samples : int
        Steps per rollout ``T`` (>= 1): each rollout has ``T`` inputs and ``T + 1`` states, i.e.
        ``T`` snapshot pairs (the paper's 1110 training samples are 5 rollouts of 222).
    seed : int
        Root seed. The same seed gives the same rollouts, bit for bit, in both measurement modes
        (same excitations, same true states).
    env_id : str
        A registered cart-pendulum id whose task starts hanging at rest (the default).
    measurement : {None, "encoder"}
        ``None``: ``states`` are the true states. ``"encoder"``: ``states`` are the Kalman
        estimates from the encoder readings (see the module docstring).
    amplitude, omega, phase : float or (float, float)
        Ranges of ``A`` (normalized command), ``ω`` [rad/s] and ``φ`` [rad], drawn uniformly per
        rollout; a float fixes the value. Defaults: the paper's (0.1, 1), (π, 3π), (0, 2π).
    env_kwargs : dict, optional
        Keywords of ``gym.make`` (physical parameters, ``track_limit``, ...).
    encoder_kwargs, kalman_kwargs : dict, optional
        Keywords of :class:`~pendulum_env.wrappers.EncoderNoise` and
        :class:`~pendulum_env.wrappers.KalmanVelocityEstimator` (their defaults otherwise).
    max_rejections : int
        Give up after this many draws in all that leave the track.

    Returns
    -------
    list of ExcitationRollout

    Raises
    ------
    ValueError
        On invalid counts, ranges or measurement mode.
    RuntimeError
        When more than ``max_rejections`` draws leave the track (the ranges are too aggressive).

    Notes
    -----
    Randomness: a ``numpy.random.default_rng(seed)`` stream gives, per draw, ``A``, ``ω``, ``φ``
    and a reset seed for the env (which drives the encoder noise); the excitation is passed to
    :class:`~pendulum_env.wrappers.SinusoidalExcitation` through ``reset(options=...)``.

    Examples
    --------
    >>> rollouts = collect_excitation_rollouts(2, 50, seed=0)
    >>> r = rollouts[0]
    >>> r.states.shape, r.inputs.shape, r.dt
    ((51, 4), (50, 1), 0.01)
    >>> bool(np.allclose(r.states[0], [0.0, 0.0, np.pi, 0.0]))
    True
    """
    if isinstance(n_rollouts, bool) or int(n_rollouts) != n_rollouts or n_rollouts < 1:
        raise ValueError(f"n_rollouts must be an integer >= 1, got {n_rollouts!r}")
    if isinstance(n_samples, bool) or int(n_samples) != n_samples or n_samples < 1:
        raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
    if measurement not in (None, "encoder"):
        raise ValueError(f"measurement must be None or 'encoder', got {measurement!r}")
    ranges = {
        "amplitude": _pair("amplitude", amplitude),
        "omega": _pair("omega", omega),
        "phase": _pair("phase", phase),
    }
    env = _make_env(
        int(n_samples),
        env_id,
        env_kwargs or {},
        measurement,
        encoder_kwargs or {},
        kalman_kwargs or {},
    )
    rng = np.random.default_rng(seed)
    rollouts: list[ExcitationRollout] = []
    rejected_total = 0
    rejected_here = 0
    try:
        dt = float(env.unwrapped.dt)
        while len(rollouts) < n_rollouts:
            excitation = {
                k: float(rng.uniform(*ranges[k])) for k in ("amplitude", "omega", "phase")
            }
            reset_seed = int(rng.integers(2**31 - 1))
            out = _rollout(env, int(n_samples), excitation, reset_seed, measurement)
            if out is None:
                rejected_total += 1
                rejected_here += 1
                if rejected_total > max_rejections:
                    raise RuntimeError(
                        f"{rejected_total} excitation draws left the track; narrow the amplitude "
                        f"{ranges['amplitude']} or raise the omega range {ranges['omega']}"
                    )
                continue
            states, inputs, true_states, measurements = out
            rollouts.append(
                ExcitationRollout(
                    states=states,
                    inputs=inputs,
                    dt=dt,
                    true_states=true_states,
                    measurements=measurements,
                    excitation=excitation,
                    seed=reset_seed,
                    rejected=rejected_here,
                )
            )
            rejected_here = 0
    finally:
        env.close()
    return rollouts


def _rollout(
    env: gym.Env,
    n_samples: int,
    excitation: dict[str, float],
    reset_seed: int,
    measurement: str | None,
) -> tuple[NDArray, NDArray, NDArray, NDArray | None] | None:
    """One rollout, or ``None`` when it ends before ``n_samples`` steps (left the track)."""
    obs, info = env.reset(seed=reset_seed, options={"excitation": excitation})
    obs_list = [np.asarray(obs, dtype=np.float64)]
    true_list = [np.asarray(info["state"], dtype=np.float64)]
    meas_list = [np.asarray(info["measurement"])] if measurement else []
    inputs = np.empty((n_samples, 1))
    action = np.zeros(1, dtype=np.float32)  # ignored by SinusoidalExcitation (additive=False)
    for k in range(n_samples):
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or (truncated and k < n_samples - 1):
            return None
        inputs[k, 0] = info["excitation_input"]
        obs_list.append(np.asarray(obs, dtype=np.float64))
        true_list.append(np.asarray(info["state"], dtype=np.float64))
        if measurement:
            meas_list.append(np.asarray(info["measurement"]))
    true_states = np.array(true_list)
    states = np.array(obs_list) if measurement else true_states.copy()
    measurements = np.array(meas_list) if measurement else None
    return states, inputs, true_states, measurements
