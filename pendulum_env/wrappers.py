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
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from pendulum_env.estimation import (
    DEFAULT_JERK_INTENSITY,
    DEFAULT_MEASUREMENT_STD,
    ConstantAccelerationKalman,
    ProcessModel,
)

__all__ = ["EncoderNoise", "KalmanVelocityEstimator", "SinusoidalExcitation"]

Range = float | tuple[float, float]


def _range(name: str, value: Range, lower: float | None) -> tuple[float, float]:
    """``(low, high)`` from a float (fixed value) or a pair, checked."""
    if np.ndim(value) == 0:
        low = high = float(value)  # type: ignore[arg-type]
    else:
        pair = np.asarray(value, dtype=float)
        if pair.shape != (2,):
            raise ValueError(f"{name} must be a float or a (low, high) pair, got {value!r}")
        low, high = float(pair[0]), float(pair[1])
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low > high:
        raise ValueError(f"{name} range must satisfy low <= high, got {value!r}")
    if lower is not None and low < lower:
        raise ValueError(f"{name} must be >= {lower}, got {value!r}")
    return low, high


def _nonnegative(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return value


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
        amplitude: Range = (0.1, 1.0),
        omega: Range = (math.pi, 3.0 * math.pi),
        phase: Range = (0.0, 2.0 * math.pi),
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
        self.amplitude_range = _range("amplitude", amplitude, 0.0)
        self.omega_range = _range("omega", omega, 0.0)
        self.phase_range = _range("phase", phase, None)
        self.additive = bool(additive)
        self.dt = float(env.unwrapped.dt)
        self._low = float(env.action_space.low[0])
        self._high = float(env.action_space.high[0])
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
        options = dict(options) if options is not None else {}
        given = options.pop("excitation", None) or {}
        unknown = set(given) - {"amplitude", "omega", "phase"}
        if unknown:
            raise ValueError(f"options['excitation'] has unknown keys {sorted(unknown)}")
        obs, info = self.env.reset(seed=seed, options=options or None)
        rng = self.np_random
        # Always draw all three, so a given value does not shift the others' random stream.
        drawn = {
            "amplitude": float(rng.uniform(*self.amplitude_range)),
            "omega": float(rng.uniform(*self.omega_range)),
            "phase": float(rng.uniform(*self.phase_range)),
        }
        for key, value in given.items():
            drawn[key] = float(value)
            if not math.isfinite(drawn[key]):
                raise ValueError(f"options['excitation'][{key!r}] must be finite, got {value!r}")
        self._excitation = drawn
        self._k = 0
        info = dict(info)
        info["excitation"] = dict(drawn)
        return obs, info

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


#: Encoder defaults (assumptions; the paper gives none): 0.1 mm and 4096 counts per turn,
#: noise σ 0.5 mm and 1 mrad.
DEFAULT_RESOLUTION: tuple[float, float] = (1e-4, 2.0 * math.pi / 4096.0)
DEFAULT_NOISE_STD: tuple[float, float] = (5e-4, 1e-3)


def encoder_reading(
    positions: ArrayLike, resolution: ArrayLike, std: ArrayLike, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Encoder readings of true ``[x, θ]`` (shape ``(..., 2)``): quantized, plus Gaussian noise.

    ``round(p / res) · res + σ · N(0, 1)`` per channel (eq. 18 with quantization); a resolution of
    0 leaves that channel unquantized. Both normals are always drawn, so that the random stream
    does not depend on which std is zero.
    """
    p = np.asarray(positions, dtype=np.float64)
    res = np.asarray(resolution, dtype=np.float64)
    quantized = np.where(res > 0.0, np.round(p / np.where(res > 0.0, res, 1.0)) * res, p)
    return quantized + np.asarray(std, dtype=np.float64) * rng.standard_normal(p.shape)


def encoder_error_std(resolution: ArrayLike, std: ArrayLike) -> NDArray[np.float64]:
    """Std of the reading error per channel, noise and round-off: ``sqrt(σ² + res²/12)``."""
    res = np.asarray(resolution, dtype=np.float64)
    return np.sqrt(np.asarray(std, dtype=np.float64) ** 2 + res**2 / 12.0)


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
        self.resolution = np.array(
            [
                _nonnegative("position_resolution", position_resolution),
                _nonnegative("angle_resolution", angle_resolution),
            ]
        )
        self.std = np.array(
            [_nonnegative("position_std", position_std), _nonnegative("angle_std", angle_std)]
        )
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
        return encoder_error_std(self.resolution, self.std)

    def measure(self, state: ArrayLike) -> NDArray[np.float64]:
        """Encoder reading ``[x, θ]`` of a true state ``[x, v, θ, ω]`` (draws the noise)."""
        p = np.asarray(state, dtype=np.float64)[[0, 2]]
        y = encoder_reading(p, self.resolution, self.std, self.np_random)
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
        gym.utils.RecordConstructorArgs.__init__(
            self,
            measurement_std=measurement_std,
            jerk_intensity=jerk_intensity,
            process_model=process_model,
            steady_state=steady_state,
            initial_covariance=initial_covariance,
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
                # With no encoder error at all, a tiny r keeps the Riccati equation regular.
                measurement_std = np.maximum(encoder.measurement_std, 1e-6)
        self.kalman = ConstantAccelerationKalman(
            float(env.unwrapped.dt),
            measurement_std,
            jerk_intensity,
            process_model=process_model,
            steady_state=steady_state,
            initial_covariance=initial_covariance,
            n_channels=2,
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
        estimate = z[:, :2].reshape(4)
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
