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

Each rollout is a :class:`pendulum_env.rollouts.Rollout` (``ExcitationRollout`` is its old name,
kept); :func:`as_tuples` gives the ``(states, inputs, dt)`` form ``koopman_models.Trajectory``
accepts (this module does not import :mod:`koopman_models`). The excitation ranges default to the
paper's, :data:`pendulum_env.constants.PAPER_AMPLITUDE`, ``PAPER_OMEGA`` and ``PAPER_PHASE``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from pendulum_env.constants import PAPER_AMPLITUDE, PAPER_OMEGA, PAPER_PHASE
from pendulum_env.rollouts import Rollout, as_tuples
from pendulum_env.validation import Range, check_integer, check_range

__all__ = [
    "PAPER_AMPLITUDE",
    "PAPER_OMEGA",
    "PAPER_PHASE",
    "ExcitationRollout",
    "Rollout",
    "as_tuples",
    "collect_excitation_rollouts",
]

#: The old name of :class:`~pendulum_env.rollouts.Rollout` (same class).
ExcitationRollout = Rollout


def _make_env(
    n_samples: int,
    env_id: str,
    env_kwargs: Mapping[str, Any],
    measurement: str | None,
    encoder_kwargs: Mapping[str, Any],
    kalman_kwargs: Mapping[str, Any],
) -> gym.Env:
    # The ids are registered: importing this module imported the package first.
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
) -> list[Rollout]:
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
    list of Rollout
        With ``true_states``, ``measurements`` (encoder mode), ``excitation``, ``seed`` and
        ``rejected`` filled in.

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
    check_integer("n_rollouts", n_rollouts)
    check_integer("n_samples", n_samples)
    if measurement not in (None, "encoder"):
        raise ValueError(f"measurement must be None or 'encoder', got {measurement!r}")
    ranges = {
        "amplitude": check_range("amplitude", amplitude),
        "omega": check_range("omega", omega),
        "phase": check_range("phase", phase),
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
    rollouts: list[Rollout] = []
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
                Rollout(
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
