"""Gymnasium wrappers for the paper's experiment: excitation, encoder readings, velocity filters.

The three wrappers reproduce section 4 of the paper and compose with any of the tasks::

    env = gym.make("pendulum_env/CartPendulum-v0")
    env = SinusoidalExcitation(env)     # u = A sin(ω t + φ), A, ω, φ drawn per episode (eq. 21)
    env = EncoderNoise(env)             # observation: the encoder reading [x, θ] (eq. 18)
    env = KalmanVelocityEstimator(env)  # observation: filtered [x, v, θ, ω] (eqs. 19-20)

Every random number comes from the environment's seeded generator (``self.np_random``, which a
wrapper shares with the env it wraps), so ``reset(seed=...)`` makes a whole wrapped rollout
reproducible and gymnasium's ``check_env`` determinism checks pass. The true state stays in
``info["state"]`` all the way up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import (
    DEFAULT_ENCODER_NOISE_STD,
    DEFAULT_ENCODER_RESOLUTION,
    PAPER_AMPLITUDE,
    PAPER_OMEGA,
    PAPER_PHASE,
)
from pendulum_env.estimation import (
    DEFAULT_JERK_INTENSITY,
    DEFAULT_MEASUREMENT_STD,
    ConstantAccelerationKalman,
    ProcessModel,
)
from pendulum_env.measurement import (
    MeasurementModel,
    encoder_error_std,
    encoder_reading,
    state_estimate,
)
from pendulum_env.validation import Range, check_range

__all__ = [
    "DEFAULT_NOISE_STD",
    "DEFAULT_RESOLUTION",
    "EncoderNoise",
    "KalmanVelocityEstimator",
    "SinusoidalExcitation",
    "encoder_error_std",
    "encoder_reading",
]

#: Encoder defaults, :data:`pendulum_env.constants.DEFAULT_ENCODER_RESOLUTION` and
#: ``DEFAULT_ENCODER_NOISE_STD`` under their older names.
DEFAULT_RESOLUTION = DEFAULT_ENCODER_RESOLUTION
DEFAULT_NOISE_STD = DEFAULT_ENCODER_NOISE_STD


class SinusoidalExcitation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Drive the env with the paper's excitation ``u = A sin(ω t + φ)`` (eq. 21).

    At each reset, ``A``, ``ω`` and ``φ`` are drawn uniformly from their ranges with the env's
    seeded generator (after the env has drawn its start state). The ``k``-th step after a reset
    (``k = 0, 1, ...``) applies ``u_k = A sin(ω t_k + φ)`` with ``t_k = k·dt``, held over
    ``[t_k, t_k + dt)`` like a sampled digital controller (zero-order hold).

    Parameters
    ----------
    env : gymnasium.Env
        Any cart-pendulum task (``env.unwrapped.dt`` gives the step [s]).
    amplitude : float or (float, float)
        Range of ``A`` (normalized command, >= 0); a float fixes it. Default (0.1, 1.0).
    omega : float or (float, float)
        Range of ``ω`` [rad/s], >= 0. Default (π, 3π).
    phase : float or (float, float)
        Range of ``φ`` [rad]. Default (0, 2π).
    additive : bool
        ``False`` (default): the agent's action is ignored (it is still checked to be finite and
        of the action shape) and the action space is unchanged, so any agent fits.
        ``True``: ``u = clip(A sin(ω t + φ) + a, -1, 1)``, the excitation acts as a disturbance.

    Notes
    -----
    ``info`` (reset and step) carries ``"excitation"``: ``{"amplitude", "omega", "phase"}`` of the
    episode; step ``info`` also has ``"excitation_input"``, the command actually applied (after
    clipping to the action bounds), and ``"excitation_time"``, ``t_k`` [s].
    ``reset(options={"excitation": {"amplitude": ..., "omega": ..., "phase": ...}})`` replays a
    given excitation (missing keys are drawn); the other options go to the env.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import pendulum_env
    >>> env = SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0"))
    >>> obs, info = env.reset(seed=1)
    >>> obs, r, term, trunc, info = env.step(env.action_space.sample())
    >>> exc = info["excitation"]
    >>> bool(info["excitation_input"] == exc["amplitude"] * np.sin(exc["phase"]))
    True
    """

    def __init__(
        self,
        env: gym.Env,
        amplitude: Range = PAPER_AMPLITUDE,
        omega: Range = PAPER_OMEGA,
        phase: Range = PAPER_PHASE,
        additive: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, amplitude=amplitude, omega=omega, phase=phase, additive=additive
        )
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.Box) or env.action_space.shape != (1,):
            raise ValueError(
                f"SinusoidalExcitation needs a Box action space of shape (1,), got "
                f"{env.action_space}"
            )
        self._low = float(env.action_space.low[0])
        self._high = float(env.action_space.high[0])
        # (lower, upper) of A, ω, φ, for the constructor and reset(options=...) alike: a larger
        # amplitude than the action bound would only saturate the command.
        self._bounds: dict[str, tuple[float | None, float | None]] = {
            "amplitude": (0.0, max(abs(self._low), abs(self._high))),
            "omega": (0.0, None),
            "phase": (None, None),
        }
        self.amplitude_range = check_range("amplitude", amplitude, *self._bounds["amplitude"])
        self.omega_range = check_range("omega", omega, *self._bounds["omega"])
        self.phase_range = check_range("phase", phase, *self._bounds["phase"])
        self.additive = bool(additive)
        self.dt = float(env.unwrapped.dt)
        self._excitation: dict[str, float] | None = None
        self._k = 0

    @property
    def excitation(self) -> dict[str, float]:
        """``{"amplitude", "omega", "phase"}`` of the current episode (a copy)."""
        if self._excitation is None:
            raise RuntimeError("call reset() first")
        return dict(self._excitation)

    def input_at(self, k: int | ArrayLike) -> float | NDArray[np.float64]:
        """Excitation ``A sin(ω k dt + φ)`` at step(s) ``k`` of this episode, before clipping."""
        e = self.excitation
        return e["amplitude"] * np.sin(e["omega"] * (np.asarray(k) * self.dt) + e["phase"])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        options = dict(options) if options is not None else {}
        given = options.pop("excitation", None) or {}
        if not isinstance(given, Mapping):
            raise ValueError(f"options['excitation'] must be a dict, got {given!r}")
        unknown = set(given) - set(self._bounds)
        if unknown:
            raise ValueError(f"options['excitation'] has unknown keys {sorted(unknown)}")
        replay = {key: self._replayed(key, value) for key, value in given.items()}
        obs, info = self.env.reset(seed=seed, options=options or None)
        rng = self.np_random
        # Always draw all three, so a given value does not shift the others' random stream.
        drawn = {
            "amplitude": float(rng.uniform(*self.amplitude_range)),
            "omega": float(rng.uniform(*self.omega_range)),
            "phase": float(rng.uniform(*self.phase_range)),
        }
        drawn.update(replay)
        self._excitation = drawn
        self._k = 0
        info = dict(info)
        info["excitation"] = dict(drawn)
        return obs, info

    def _replayed(self, key: str, value: Any) -> float:
        """A value of ``options["excitation"]``, checked as the constructor checks its ranges."""
        name = f"options['excitation'][{key!r}]"
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a number, got {value!r}")
        return check_range(name, value, *self._bounds[key])[0]

    def step(self, action: ArrayLike) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._excitation is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.size != 1 or a.ndim > 1:
            raise ValueError(f"action must have shape (1,), got shape {a.shape}")
        a = float(a.reshape(()))
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action!r}")
        e = self._excitation
        t = self._k * self.dt
        u = e["amplitude"] * math.sin(e["omega"] * t + e["phase"])
        if self.additive:
            u += a
        u = min(max(u, self._low), self._high)
        obs, reward, terminated, truncated, info = self.env.step(np.array([u]))
        self._k += 1
        info = dict(info)
        info["excitation_input"] = u
        info["excitation_time"] = t
        info["excitation"] = dict(e)
        return obs, reward, terminated, truncated, info


class EncoderNoise(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Observe what the rig's encoders give: ``y = [x, θ]`` quantized, plus Gaussian noise (eq. 18).

    ``y = q(s_true) + w`` with ``q(p) = res · round(p / res)`` per channel and
    ``w ~ N(0, diag(σx², σθ²))`` drawn from the env's seeded generator.

    Why this order: an optical encoder counts lines of the true motion, so its own error is the
    round-off to one count (rounding to nearest, i.e. a zero-mean error of variance ``res²/12``,
    taking the count origin half a line from the home position); the Gaussian term of eq. 18 stands
    for everything the count does not see (shaft compliance, play, vibration, timing jitter of the
    reading), which adds to the count. Quantizing ``true + noise`` instead would make the noise
    itself come in whole counts, which an encoder does not do. With the defaults σ ≫ res, so both
    models have nearly the same statistics; this one keeps ``std = 0`` readings exactly on the
    grid and the noise std exactly as configured.

    Parameters
    ----------
    env : gymnasium.Env
        A cart-pendulum env (or a wrapper of one) whose ``info["state"]`` is the true state.
    position_resolution : float
        Cart encoder resolution [m]; 0 disables quantization. Default 1e-4 (0.1 mm).
    angle_resolution : float
        Angle encoder resolution [rad]; 0 disables it. Default 2π/4096 (4096 counts per turn).
    position_std : float
        Noise std on x [m]; 0 disables it. Default 5e-4 (0.5 mm).
    angle_std : float
        Noise std on θ [rad]; 0 disables it. Default 1e-3 (1 mrad).

    Notes
    -----
    The defaults are assumptions (the paper gives no encoder data): a common 4096-count (1024-line
    quadrature) angle encoder and a cart encoder of 0.1 mm per count, with noise a few counts wide.
    The observation space is ``Box((2,), float64)`` with the env's x bounds widened by
    ``res + 10 σ`` and θ unbounded; a reading is clipped into it (practically never active).
    ``info["state"]`` stays the true state.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import pendulum_env
    >>> env = EncoderNoise(gym.make("pendulum_env/CartPendulum-v0"), position_std=0, angle_std=0)
    >>> y, info = env.reset(seed=0)
    >>> y.shape, bool(np.allclose(y[1], np.round(np.pi / (2 * np.pi / 4096)) * 2 * np.pi / 4096))
    ((2,), True)
    """

    def __init__(
        self,
        env: gym.Env,
        position_resolution: float = DEFAULT_RESOLUTION[0],
        angle_resolution: float = DEFAULT_RESOLUTION[1],
        position_std: float = DEFAULT_NOISE_STD[0],
        angle_std: float = DEFAULT_NOISE_STD[1],
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            position_resolution=position_resolution,
            angle_resolution=angle_resolution,
            position_std=position_std,
            angle_std=angle_std,
        )
        gym.Wrapper.__init__(self, env)
        #: The encoder part of the shared measurement model (its ``jerk_intensity`` is unused here).
        self.model = MeasurementModel(
            position_resolution, angle_resolution, position_std, angle_std
        )
        self.resolution = self.model.resolution
        self.std = self.model.std
        base = env.unwrapped.observation_space
        if isinstance(base, spaces.Box) and base.shape == (4,):
            low = base.low[[0, 2]].astype(np.float64)
            high = base.high[[0, 2]].astype(np.float64)
        else:
            low, high = np.full(2, -np.inf), np.full(2, np.inf)
        margin = self.resolution + 10.0 * self.std
        self.observation_space = spaces.Box(low - margin, high + margin, (2,), np.float64)

    @property
    def measurement_std(self) -> NDArray[np.float64]:
        """Std of the reading error per channel, noise and round-off: ``sqrt(σ² + res²/12)``."""
        return self.model.error_std

    def measure(self, state: ArrayLike) -> NDArray[np.float64]:
        """Encoder reading ``[x, θ]`` of a true state ``[x, v, θ, ω]`` (draws the noise)."""
        y = self.model.read(state, self.np_random)
        return np.clip(y, self.observation_space.low, self.observation_space.high)

    def _true_state(self, info: dict[str, Any]) -> NDArray[np.float64]:
        state = info.get("state")
        if state is None:
            state = getattr(self.env.unwrapped, "state", None)
        if state is None:
            raise RuntimeError(
                "EncoderNoise needs the true state in info['state'] (or env.unwrapped.state)"
            )
        return np.asarray(state, dtype=np.float64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        _, info = self.env.reset(seed=seed, options=options)
        return self.measure(self._true_state(info)), info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        _, reward, terminated, truncated, info = self.env.step(action)
        return self.measure(self._true_state(info)), reward, terminated, truncated, info


def _find_encoder(env: gym.Env) -> EncoderNoise | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, EncoderNoise):
            return env
        env = env.env
    return None


class KalmanVelocityEstimator(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Estimate ``[x, v, θ, ω]`` online from encoder readings with two Kalman filters (eqs. 19-20).

    Two independent constant-acceleration filters (:mod:`pendulum_env.estimation`), one for the
    cart and one for the rod. At reset they start from the first reading with zero velocity and
    acceleration; each step corrects them with the new reading.

    Parameters
    ----------
    env : gymnasium.Env
        An env whose observation is a 2-d measurement ``[x, θ]``, e.g. :class:`EncoderNoise`.
    measurement_std : float or (float, float), optional
        Measurement noise std of x [m] and θ [rad]. Default: ``sqrt(σ² + res²/12)`` of the
        :class:`EncoderNoise` found in the stack (floored at 1e-6 when it adds no error), else
        :data:`~pendulum_env.estimation.DEFAULT_MEASUREMENT_STD`.
    jerk_intensity : float or (float, float)
        Process noise per channel (white-jerk PSD, m²/s⁵ and rad²/s⁵, by default), see
        :func:`~pendulum_env.estimation.constant_acceleration_model`. Default
        :data:`~pendulum_env.estimation.DEFAULT_JERK_INTENSITY`, tuned on the paper's excitation.
    process_model : {"white", "piecewise"}
        Jerk model.
    steady_state : bool
        Steady-state gain from ``control.dlqe`` (default) or the time-varying filter.
    initial_covariance : array_like, shape (3, 3) or (2, 3, 3), optional
        Start covariance of the time-varying filter.

    Notes
    -----
    The observation space is the base env's ``Box((4,))``; an estimate is clipped into it (never
    active in normal use) and the unclipped one is in ``info["estimate"]``. ``info["measurement"]``
    is the reading the filters were given, so ``kalman_velocity`` on the logged
    ``info["measurement"]`` rows reproduces the observations.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import pendulum_env
    >>> env = gym.make("pendulum_env/CartPendulum-v0")
    >>> env = KalmanVelocityEstimator(EncoderNoise(SinusoidalExcitation(env)))
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, info["measurement"].shape
    ((4,), (2,))
    """

    def __init__(
        self,
        env: gym.Env,
        measurement_std: ArrayLike | None = None,
        jerk_intensity: ArrayLike = DEFAULT_JERK_INTENSITY,
        *,
        process_model: ProcessModel = "white",
        steady_state: bool = True,
        initial_covariance: ArrayLike | None = None,
    ) -> None:
        filter_options = {
            "process_model": process_model,
            "steady_state": steady_state,
            "initial_covariance": initial_covariance,
        }
        gym.utils.RecordConstructorArgs.__init__(
            self, measurement_std=measurement_std, jerk_intensity=jerk_intensity, **filter_options
        )
        gym.Wrapper.__init__(self, env)
        obs_space = env.observation_space
        if not isinstance(obs_space, spaces.Box) or obs_space.shape != (2,):
            raise ValueError(
                "KalmanVelocityEstimator needs a 2-d measurement observation [x, theta] "
                f"underneath (wrap the env in EncoderNoise first), got {obs_space}"
            )
        if measurement_std is None:
            encoder = _find_encoder(env)
            if encoder is None:
                measurement_std = DEFAULT_MEASUREMENT_STD
            else:
                measurement_std = encoder.model.filter_std  # error std, floored
        self.kalman = ConstantAccelerationKalman(
            float(env.unwrapped.dt), measurement_std, jerk_intensity, n_channels=2, **filter_options
        )
        base = env.unwrapped.observation_space
        if isinstance(base, spaces.Box) and base.shape == (4,):
            low, high = base.low.astype(np.float64), base.high.astype(np.float64)
        else:
            low, high = np.full(4, -np.inf), np.full(4, np.inf)
        self.observation_space = spaces.Box(low, high, (4,), np.float64)

    def _observe(
        self, z: NDArray[np.float64], y: NDArray[np.float64], info: dict[str, Any]
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        estimate = state_estimate(z)
        info = dict(info)
        info["measurement"] = np.array(y, dtype=np.float64)
        info["estimate"] = estimate.copy()
        obs = np.clip(estimate, self.observation_space.low, self.observation_space.high)
        return obs, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        y, info = self.env.reset(seed=seed, options=options)
        return self._observe(self.kalman.reset(y), y, info)

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        y, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._observe(self.kalman.update(y), y, info)
        return obs, reward, terminated, truncated, info
