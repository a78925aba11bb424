"""The rig's measurement model: encoder readings of ``[x, θ]`` and the Kalman velocity filter.

One definition for everything that simulates the paper's measurement chain (section 4): the
wrappers :class:`~pendulum_env.wrappers.EncoderNoise` and
:class:`~pendulum_env.wrappers.KalmanVelocityEstimator` (one env, online) and batched
closed-loop simulations (``N`` loops at once, e.g. ``agents.evaluation``)::

    model = MeasurementModel()                  # the wrappers' defaults
    kf = model.kalman_filter(dt)                # the wrapper's steady-state filter
    z = kf.start(model.read(states, rng))       # (N, 2, 3) from true states (N, 4)
    obs = state_estimate(z)                     # (N, 4) estimates [x, v, θ, ω]
    z = kf.step(z, model.read(states, rng))     # after each plant step

Encoder model (eq. 18 with quantization): ``y = res · round(p / res) + σ · N(0, 1)`` per
channel; why this order is explained on :class:`~pendulum_env.wrappers.EncoderNoise`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DEFAULT_ENCODER_NOISE_STD, DEFAULT_ENCODER_RESOLUTION
from pendulum_env.estimation import (
    DEFAULT_JERK_INTENSITY,
    ConstantAccelerationKalman,
    state_estimate,
)
from pendulum_env.validation import check_nonnegative

__all__ = [
    "MIN_FILTER_STD",
    "MeasurementModel",
    "encoder_error_std",
    "encoder_reading",
    "state_estimate",
]

#: Floor of the filter's measurement std [m, rad]: with no encoder error at all, a tiny ``r``
#: keeps the Riccati equation regular.
MIN_FILTER_STD = 1e-6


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


@dataclass(frozen=True)
class MeasurementModel:
    """Encoder readings + steady-state Kalman velocity estimates (the wrappers' defaults).

    Parameters
    ----------
    position_resolution, angle_resolution : float
        Encoder resolutions [m], [rad], >= 0 (0 disables quantization).
    position_std, angle_std : float
        Gaussian reading noise std [m], [rad], >= 0.
    jerk_intensity : (float, float)
        Kalman process noise per channel (white-jerk PSD [m²/s⁵], [rad²/s⁵]), see
        :mod:`pendulum_env.estimation`.
    """

    position_resolution: float = DEFAULT_ENCODER_RESOLUTION[0]
    angle_resolution: float = DEFAULT_ENCODER_RESOLUTION[1]
    position_std: float = DEFAULT_ENCODER_NOISE_STD[0]
    angle_std: float = DEFAULT_ENCODER_NOISE_STD[1]
    jerk_intensity: tuple[float, float] = DEFAULT_JERK_INTENSITY

    def __post_init__(self) -> None:
        for name in ("position_resolution", "angle_resolution", "position_std", "angle_std"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))

    @property
    def resolution(self) -> NDArray[np.float64]:
        """``[x, θ]`` encoder resolutions [m, rad], shape (2,)."""
        return np.array([self.position_resolution, self.angle_resolution])

    @property
    def std(self) -> NDArray[np.float64]:
        """``[x, θ]`` reading noise std [m, rad], shape (2,)."""
        return np.array([self.position_std, self.angle_std])

    @property
    def error_std(self) -> NDArray[np.float64]:
        """Std of the reading error per channel, noise and round-off: ``sqrt(σ² + res²/12)``."""
        return encoder_error_std(self.resolution, self.std)

    @property
    def filter_std(self) -> NDArray[np.float64]:
        """The measurement std the filter is tuned with: :attr:`error_std`, floored."""
        return np.maximum(self.error_std, MIN_FILTER_STD)

    def read(self, states: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Encoder readings ``(..., 2)`` of true states ``(..., 4)`` (draws the noise from rng)."""
        p = np.asarray(states, dtype=np.float64)[..., [0, 2]]
        return encoder_reading(p, self.resolution, self.std, rng)

    def kalman_filter(self, dt: float, **kwargs: Any) -> ConstantAccelerationKalman:
        """The two-channel filter of :class:`~pendulum_env.wrappers.KalmanVelocityEstimator`.

        Tuned with :attr:`filter_std` and :attr:`jerk_intensity`; ``kwargs`` go to
        :class:`~pendulum_env.estimation.ConstantAccelerationKalman` (``process_model``, ...).
        Its :attr:`~pendulum_env.estimation.ConstantAccelerationKalman.transition`,
        ``steady_gain``, :meth:`~pendulum_env.estimation.ConstantAccelerationKalman.start` and
        :meth:`~pendulum_env.estimation.ConstantAccelerationKalman.step` run it batched.
        """
        return ConstantAccelerationKalman(
            dt, self.filter_std, self.jerk_intensity, n_channels=2, **kwargs
        )
