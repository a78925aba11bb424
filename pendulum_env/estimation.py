"""Constant-acceleration Kalman filters for velocity estimation from encoder readings.

The rig only measures the cart position and the rod angle (paper eq. 18). The paper recovers the
velocities with two independent Kalman filters built on kinematics alone (eqs. 19-20), so that no
model of the pendulum leaks into the data used to identify it. Each position-velocity pair is a
channel with the state ``z = [p, v, a]`` (position, velocity, acceleration) and

.. math::

    z_{k+1} = F z_k + w_k,\\qquad y_k = H z_k + n_k,\\qquad
    F = \\begin{bmatrix} 1 & \\Delta t & \\Delta t^2/2 \\\\ 0 & 1 & \\Delta t \\\\ 0 & 0 & 1
    \\end{bmatrix},\\quad H = [1, 0, 0],

with ``n_k ~ N(0, r)`` and the process noise ``w_k`` standing for the acceleration not being
constant (the jerk). Two jerk models are offered (``process_model``):

``"white"`` (default)
    continuous white jerk of power spectral density ``q = jerk_intensity`` [unit²/s⁵]
    (position unit m or rad), integrated exactly over one step:
    ``Q = q [[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]]``.
``"piecewise"``
    a jerk held constant over each step with variance ``σ_j² = jerk_intensity`` [unit²/s⁶]:
    ``Q = σ_j² Γ Γᵀ`` with ``Γ = [dt³/6, dt²/2, dt]ᵀ``.

The filter runs predict-then-correct, which is eq. 20 of the paper: ``z⁻_k = F ẑ_{k-1}``,
``ẑ_k = z⁻_k + K_k (y_k − H z⁻_k)``. (The paper scales the innovation ``e = y_k − p⁻_k`` per row,
``[e, e/Δt, e/(0.5Δt²)]``; that is the same update with a diagonal gain ``K ⊙ [1, Δt, Δt²/2]``.)
By default ``K`` is the steady-state gain from the discrete algebraic Riccati equation solved by
:func:`control.dlqe`; with ``steady_state=False`` the covariance recursion runs from
``initial_covariance`` instead (its gain converges to the steady-state one). Filters start from
the first measurement with zero velocity and acceleration
(the identification rollouts start at rest).

Default tuning
--------------
``DEFAULT_MEASUREMENT_STD`` matches the default encoder of
:class:`pendulum_env.wrappers.EncoderNoise`: Gaussian noise σ plus the variance ``res²/12`` of
round-off quantization, i.e. ``sqrt((0.5 mm)² + (0.1 mm)²/12)`` and
``sqrt((1 mrad)² + (2π/4096 rad)²/12)``.
``DEFAULT_JERK_INTENSITY`` = (30 m²/s⁵, 400 rad²/s⁵) was tuned by a grid search (half-decade
steps, then refined) for the smallest velocity RMS error of the steady-state filter on 40 simulated
3 s rollouts of the default cart-pendulum from rest hanging, under the paper's excitation
``u = A sin(ωt + φ)``, ``A ∈ (0.1, 1)``, ``ω ∈ (π, 3π)``, read through the default encoder. The
optimum is flat (within 5 % of the best RMS over a factor of about 3 either way); there the
errors were 0.022 m/s and 0.065 rad/s, against 0.035 / 0.077 for central and 0.072 / 0.16 for
backward differences of the same readings. Faster motions (swing-up, large excitation) want a
larger intensity (a causal filter trades noise against lag).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import Literal

import control
import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DEFAULT_ENCODER_NOISE_STD, DEFAULT_ENCODER_RESOLUTION
from pendulum_env.views import copied_view

__all__ = [
    "DEFAULT_INITIAL_STD",
    "DEFAULT_JERK_INTENSITY",
    "DEFAULT_MEASUREMENT_STD",
    "ConstantAccelerationKalman",
    "ProcessModel",
    "constant_acceleration_model",
    "kalman_velocity",
    "smoothed_velocity",
    "state_estimate",
    "steady_state_gain",
]

ProcessModel = Literal["white", "piecewise"]

#: Measurement noise std of [x, θ] (m, rad) for the default encoder: noise σ and quantization.
DEFAULT_MEASUREMENT_STD: tuple[float, float] = (
    float(np.sqrt(DEFAULT_ENCODER_NOISE_STD[0] ** 2 + DEFAULT_ENCODER_RESOLUTION[0] ** 2 / 12.0)),
    float(np.sqrt(DEFAULT_ENCODER_NOISE_STD[1] ** 2 + DEFAULT_ENCODER_RESOLUTION[1] ** 2 / 12.0)),
)
#: White-jerk spectral density of [x, θ] (m²/s⁵, rad²/s⁵), tuned on the paper's excitation.
DEFAULT_JERK_INTENSITY: tuple[float, float] = (30.0, 400.0)
#: Initial std of (velocity, acceleration) for the time-varying filter, in unit/s and unit/s².
DEFAULT_INITIAL_STD: tuple[float, float] = (1.0, 10.0)

_H = np.array([1.0, 0.0, 0.0])


def _positive(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a scalar or a 1-d array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return arr


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    return dt


def constant_acceleration_model(
    dt: float, jerk_intensity: float, process_model: ProcessModel = "white"
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Discrete constant-acceleration model of one channel (paper eq. 19).

    Parameters
    ----------
    dt : float
        Sampling period [s].
    jerk_intensity : float
        White-jerk spectral density [unit²/s⁵] (``"white"``) or piecewise-constant jerk variance
        [unit²/s⁶] (``"piecewise"``); ``unit`` is m for the cart, rad for the rod.
    process_model : {"white", "piecewise"}
        Jerk model, see the module docstring.

    Returns
    -------
    F : ndarray, shape (3, 3)
        State transition of ``[p, v, a]``.
    H : ndarray, shape (3,)
        Measurement row (position only).
    Q : ndarray, shape (3, 3)
        Process noise covariance.

    Examples
    --------
    >>> F, H, Q = constant_acceleration_model(0.01, 1.0)
    >>> float(F[0, 2])  # dt²/2
    5e-05
    >>> bool(np.allclose(Q, Q.T))
    True
    """
    dt = _check_dt(dt)
    q = float(_positive("jerk_intensity", jerk_intensity))
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    if process_model == "white":
        Q = q * np.array(
            [
                [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                [dt**3 / 6.0, dt**2 / 2.0, dt],
            ]
        )
    elif process_model == "piecewise":
        gamma = np.array([dt**3 / 6.0, dt**2 / 2.0, dt])
        Q = q * np.outer(gamma, gamma)
    else:
        raise ValueError(f"process_model must be 'white' or 'piecewise', got {process_model!r}")
    return F, _H.copy(), Q


def steady_state_gain(
    dt: float,
    measurement_std: float,
    jerk_intensity: float,
    process_model: ProcessModel = "white",
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Steady-state measurement-update gain of one channel, from :func:`control.dlqe`.

    Parameters
    ----------
    dt : float
        Sampling period [s].
    measurement_std : float
        Std of the position measurement noise [m or rad].
    jerk_intensity : float
        See :func:`constant_acceleration_model`.
    process_model : {"white", "piecewise"}
        Jerk model.

    Returns
    -------
    K : ndarray, shape (3,)
        Gain of the correction ``ẑ = z⁻ + K (y − p⁻)``.
    P : ndarray, shape (3, 3)
        Steady-state prior (predicted) covariance, the Riccati solution.

    Notes
    -----
    ``control.dlqe`` returns the *predictor* gain ``L = F P Hᵀ (H P Hᵀ + r)⁻¹`` of
    ``x̂⁺ = F x̂ + L (y − H x̂)``; the correction (filter) gain of eq. 20 is
    ``K = P Hᵀ (H P Hᵀ + r)⁻¹ = F⁻¹ L``, computed here from ``P``.

    Examples
    --------
    >>> K, P = steady_state_gain(0.01, 5e-4, 1e3)
    >>> K.shape, bool(0.0 < K[0] < 1.0)
    ((3,), True)
    """
    r = float(_positive("measurement_std", measurement_std)) ** 2
    K, P = _riccati_gain(float(dt), r, float(jerk_intensity), process_model)
    return K.copy(), P.copy()


@functools.lru_cache(maxsize=64)
def _riccati_gain(
    dt: float, r: float, jerk_intensity: float, process_model: ProcessModel
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`steady_state_gain` from the noise variance ``r``, kept per argument: an offline
    estimate filters every rollout of a log with one gain, and the Riccati solve is most of
    the time of filtering a 500-sample rollout."""
    F, H, Q = constant_acceleration_model(dt, jerk_intensity, process_model)
    # G = I with the full Q: dlqe then solves the same Riccati equation for both jerk models.
    _, P, _ = control.dlqe(F, np.eye(3), H[None, :], Q, np.array([[r]]))
    P = np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    K = P[:, 0] / (P[0, 0] + r)
    return K, P


class ConstantAccelerationKalman:
    """Independent constant-acceleration Kalman filters, one per channel, for online use.

    Parameters
    ----------
    dt : float
        Sampling period [s].
    measurement_std : float or array_like, shape (c,)
        Std of each channel's position measurement noise [m or rad].
    jerk_intensity : float or array_like, shape (c,)
        Process noise intensity per channel, see :func:`constant_acceleration_model`.
    process_model : {"white", "piecewise"}
        Jerk model (shared by all channels).
    steady_state : bool
        Use the constant steady-state gain (default) or run the covariance recursion.
    initial_covariance : array_like, shape (3, 3) or (c, 3, 3), optional
        Covariance of ``[p, v, a]`` right after :meth:`reset` (time-varying filter only; the
        steady-state filter ignores it). Default ``diag(r, 1², 10²)`` per channel, see
        :data:`DEFAULT_INITIAL_STD`.
    n_channels : int, optional
        Number of channels when both noise parameters are scalars (default 1).

    Attributes
    ----------
    n_channels : int
        Number of channels ``c``.
    estimate : ndarray, shape (c, 3)
        Current ``[p, v, a]`` per channel (a copy).
    covariance : ndarray, shape (c, 3, 3)
        Current posterior covariance (the steady-state posterior for ``steady_state=True``).
    steady_gain : ndarray, shape (c, 3)
        Steady-state gain per channel.
    transition : ndarray, shape (3, 3)
        The constant-acceleration transition ``F`` of ``[p, v, a]`` over ``dt`` (eq. 19), shared
        by all channels (read-only by convention).

    Notes
    -----
    Two ways to run it: online, one reading at a time (:meth:`reset`, :meth:`update`, what
    :class:`~pendulum_env.wrappers.KalmanVelocityEstimator` does), or batched over many
    independent loops with the steady-state gain (:meth:`start`, :meth:`step`, where the caller
    holds the estimates ``z`` of shape ``(N, c, 3)``, e.g. a closed-loop evaluation of ``N``
    starts). Both do the same floating-point operations.

    Examples
    --------
    >>> kf = ConstantAccelerationKalman(0.01, measurement_std=[1e-3, 1e-3], jerk_intensity=1e3)
    >>> kf.reset([0.0, np.pi]).shape
    (2, 3)
    >>> est = kf.update([0.001, np.pi])
    >>> est[:, 1].shape  # velocity estimates, m/s and rad/s
    (2,)
    """

    def __init__(
        self,
        dt: float,
        measurement_std: ArrayLike = 1e-3,
        jerk_intensity: ArrayLike = 1e3,
        *,
        process_model: ProcessModel = "white",
        steady_state: bool = True,
        initial_covariance: ArrayLike | None = None,
        n_channels: int | None = None,
    ) -> None:
        self.dt = _check_dt(dt)
        std = _positive("measurement_std", measurement_std)
        q = _positive("jerk_intensity", jerk_intensity)
        try:
            shape = np.broadcast_shapes(
                std.shape, q.shape, () if n_channels is None else (n_channels,)
            )
        except ValueError:
            raise ValueError(
                f"measurement_std {std.shape}, jerk_intensity {q.shape} and n_channels "
                f"{n_channels} do not agree on the number of channels"
            ) from None
        self.n_channels = int(shape[0]) if shape else 1
        c = self.n_channels
        self.measurement_std = np.broadcast_to(std, (c,)).copy()
        self.jerk_intensity = np.broadcast_to(q, (c,)).copy()
        self.process_model = process_model
        self.steady_state = bool(steady_state)

        self.transition, _, _ = constant_acceleration_model(self.dt, 1.0, process_model)
        # Old private name, still read by agents/evaluation.py until it uses `transition`.
        self._Q = np.empty((c, 3, 3))
        self.steady_gain = np.empty((c, 3))
        self._steady_post = np.empty((c, 3, 3))
        self._r = self.measurement_std**2
        for i in range(c):
            _, _, self._Q[i] = constant_acceleration_model(
                self.dt, self.jerk_intensity[i], process_model
            )
            K, P = steady_state_gain(
                self.dt, self.measurement_std[i], self.jerk_intensity[i], process_model
            )
            self.steady_gain[i] = K
            self._steady_post[i] = P - np.outer(K, K) * (P[0, 0] + self._r[i])

        if initial_covariance is None:
            v0, a0 = DEFAULT_INITIAL_STD
            P0 = np.zeros((c, 3, 3))
            P0[:, 0, 0] = self._r
            P0[:, 1, 1] = v0**2
            P0[:, 2, 2] = a0**2
        else:
            P0 = np.asarray(initial_covariance, dtype=float)
            if P0.shape not in ((3, 3), (c, 3, 3)):
                raise ValueError(
                    f"initial_covariance must have shape (3, 3) or ({c}, 3, 3), got {P0.shape}"
                )
            P0 = np.broadcast_to(P0, (c, 3, 3)).copy()
            if not np.all(np.isfinite(P0)) or not np.allclose(P0, np.swapaxes(P0, 1, 2)):
                raise ValueError("initial_covariance must be finite and symmetric")
            if np.any(np.linalg.eigvalsh(P0) < -1e-12 * np.abs(P0).max(initial=1.0)):
                raise ValueError("initial_covariance must be positive semi-definite")
        self._P0 = P0
        self._z = np.zeros((c, 3))
        self._P = self._steady_post.copy() if self.steady_state else P0.copy()
        self._started = False

    estimate = copied_view(
        "_z", "The current estimates ``(channels, 3)``: position, velocity, acceleration."
    )
    covariance = copied_view("_P", "Their covariances ``(channels, 3, 3)``.")

    def _measurement(self, value: ArrayLike, where: str) -> NDArray[np.float64]:
        y = np.asarray(value, dtype=float)
        c = self.n_channels
        if y.shape not in ((c,), ()) or (y.ndim == 0 and c != 1):
            raise ValueError(f"{where}: measurement must have shape ({c},), got {y.shape}")
        y = y.reshape(c)
        if not np.all(np.isfinite(y)):
            raise ValueError(f"{where}: measurement must be finite, got {y}")
        return y

    def reset(self, first_measurement: ArrayLike) -> NDArray[np.float64]:
        """Start every channel at ``[y₀, 0, 0]``.

        Parameters
        ----------
        first_measurement : array_like, shape (c,)
            First position reading per channel [m or rad].

        Returns
        -------
        ndarray, shape (c, 3)
            The initial estimate ``[p, v, a]`` per channel.
        """
        y = self._measurement(first_measurement, "reset")
        self._z = np.zeros((self.n_channels, 3))
        self._z[:, 0] = y
        self._P = self._steady_post.copy() if self.steady_state else self._P0.copy()
        self._started = True
        return self._z.copy()

    def update(self, measurement: ArrayLike) -> NDArray[np.float64]:
        """Predict one step and correct with a new reading.

        Parameters
        ----------
        measurement : array_like, shape (c,)
            Position reading per channel [m or rad].

        Returns
        -------
        ndarray, shape (c, 3)
            The updated estimate ``[p, v, a]`` per channel.
        """
        if not self._started:
            raise RuntimeError("call reset(first_measurement) before update()")
        y = self._measurement(measurement, "update")
        F = self.transition
        z_prior = self._z @ F.T
        if self.steady_state:
            K = self.steady_gain
        else:
            P_prior = F @ self._P @ F.T + self._Q
            S = P_prior[:, 0, 0] + self._r
            K = P_prior[:, :, 0] / S[:, None]
            # K S Kᵀ form keeps P exactly symmetric.
            self._P = P_prior - K[:, :, None] * K[:, None, :] * S[:, None, None]
        self._z = _correct(z_prior, K, y)
        return self._z.copy()

    # --- batched steady-state filtering (the caller holds the estimates) ---------------------
    def start(self, first_measurements: ArrayLike) -> NDArray[np.float64]:
        """Initial estimates ``[y₀, 0, 0]`` of a batch, as :meth:`reset` does for one loop.

        Parameters
        ----------
        first_measurements : array_like, shape (..., c)
            First readings [m or rad], e.g. ``(N, c)`` for ``N`` loops.

        Returns
        -------
        ndarray, shape (..., c, 3)
        """
        y = np.asarray(first_measurements, dtype=float)
        if y.shape[-1:] != (self.n_channels,):
            raise ValueError(
                f"measurements must have shape (..., {self.n_channels}), got {y.shape}"
            )
        z = np.zeros((*y.shape, 3))
        z[..., 0] = y
        return z

    def step(self, estimates: ArrayLike, measurements: ArrayLike) -> NDArray[np.float64]:
        """One predict-correct step of a batch with the steady-state gain (a new array).

        ``z⁻ = z Fᵀ``, ``z ← z⁻ + K (y − p⁻)``: for a single loop, exactly :meth:`update` of the
        steady-state filter. No checks (it runs in simulation loops): readings must be finite.

        Parameters
        ----------
        estimates : ndarray, shape (..., c, 3)
            ``[p, v, a]`` per loop and channel (from :meth:`start` or a previous step).
        measurements : ndarray, shape (..., c)
            New readings [m or rad].

        Returns
        -------
        ndarray, shape (..., c, 3)
        """
        prior = np.asarray(estimates) @ self.transition.T
        return _correct(prior, self.steady_gain, np.asarray(measurements))

    def gains(self, n_steps: int) -> NDArray[np.float64]:
        """Gains of the first ``n_steps`` updates after a reset, shape (n_steps, c, 3).

        For the steady-state filter every row is :attr:`steady_gain`. The gains do not depend on
        the data, so offline filtering computes them once.
        """
        if self.steady_state:
            return np.broadcast_to(self.steady_gain, (n_steps, self.n_channels, 3)).copy()
        out = np.empty((n_steps, self.n_channels, 3))
        for k, (K, _) in zip(range(n_steps), self._covariance_updates(), strict=False):
            out[k] = K
        return out

    def _covariance_updates(self) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """``(K_k, P_k)``, the gain and posterior covariance of each reading k = 0, 1, ... of
        the recursion from the start covariance (an endless generator)."""
        P = self._P0.copy()
        F, Q, r = self.transition, self._Q, self._r
        while True:
            P_prior = F @ P @ F.T + Q
            S = P_prior[:, 0, 0] + r
            K = P_prior[:, :, 0] / S[:, None]
            P = P_prior - K[:, :, None] * K[:, None, :] * S[:, None, None]
            yield K, P

    def filter(
        self, measurements: ArrayLike, method: Literal["auto", "lfilter", "loop"] = "auto"
    ) -> NDArray[np.float64]:
        """Filter a recorded array from a fresh start; does not touch the online state.

        Parameters
        ----------
        measurements : array_like, shape (T, c)
            Position readings, one row per sample [m or rad].
        method : {"auto", "lfilter", "loop"}
            ``"lfilter"`` runs the steady-state filter as the LTI system it is, with
            :func:`scipy.signal.lfilter` (fast); ``"loop"`` is the plain recursion (needed for the
            time-varying filter). ``"auto"`` picks ``"lfilter"`` when ``steady_state``.

        Returns
        -------
        ndarray, shape (T, c, 3)
            Estimates ``[p, v, a]``; row k equals the online estimate after the k-th reading.
        """
        c = self.n_channels
        y = np.asarray(measurements, dtype=float)
        if y.ndim != 2 or y.shape[1] != c or y.shape[0] < 1:
            raise ValueError(f"measurements must have shape (T, {c}) with T >= 1, got {y.shape}")
        _check_finite_rows(y)
        if method == "auto":
            method = "lfilter" if self.steady_state else "loop"
        if method == "lfilter":
            if not self.steady_state:
                raise ValueError("method='lfilter' needs steady_state=True")
            return self._filter_lfilter(y)
        if method != "loop":
            raise ValueError(f"method must be 'auto', 'lfilter' or 'loop', got {method!r}")
        T = y.shape[0]
        K = self.gains(T - 1)
        out = np.empty((T, c, 3))
        z = np.zeros((c, 3))
        z[:, 0] = y[0]
        out[0] = z
        Ft = self.transition.T
        for k in range(1, T):
            zp = z @ Ft
            z = _correct(zp, K[k - 1], y[k])
            out[k] = z
        return out

    def _filter_lfilter(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        # ẑ_k = A_c ẑ_{k-1} + K y_k with A_c = (I - K H) F and ẑ_0 = [y_0, 0, 0]. By superposition
        # ẑ_k = (forced response to y_1..y_k from rest) + A_c^k ẑ_0; the second sequence obeys the
        # recursion of det(zI - A_c) (Cayley-Hamilton), so it is the impulse response of b/a with
        # b fitted to its first three terms.
        T, c = y.shape
        out = np.empty((T, c, 3))
        u = y.copy()
        u[0] = 0.0
        impulse = np.zeros(T)
        impulse[0] = 1.0
        for i in range(c):
            K = self.steady_gain[i]
            Ac = (np.eye(3) - np.outer(K, _H)) @ self.transition
            # State s_k = ẑ_{k-1}, input y_k, output ẑ_k = A_c s_k + K y_k.
            num, den = scipy.signal.ss2tf(Ac, K[:, None], Ac, K[:, None])
            free = np.empty((3, 3))
            e = np.array([1.0, 0.0, 0.0])
            for j in range(3):
                free[j] = e
                e = Ac @ e
            for m in range(3):
                forced = scipy.signal.lfilter(num[m], den, u[:, i])
                b_free = np.convolve(den, free[:, m])[:3]
                out[:, i, m] = forced + y[0, i] * scipy.signal.lfilter(b_free, den, impulse)
        return out

    def posterior_covariances(self, n_steps: int) -> NDArray[np.float64]:
        """Covariances of the estimates after a reset and ``n_steps − 1`` updates,
        ``(n_steps, c, 3, 3)``: the start's (:attr:`covariance` after :meth:`reset`), then each
        update's. For the steady-state filter every one is the steady-state posterior (a fixed
        point of the Riccati recursion, which :meth:`reset` starts from)."""
        if self.steady_state:
            return np.broadcast_to(self._steady_post, (n_steps, self.n_channels, 3, 3)).copy()
        out = np.empty((n_steps, self.n_channels, 3, 3))
        out[0] = self._P0
        for k, (_, P) in zip(range(1, n_steps), self._covariance_updates(), strict=False):
            out[k] = P
        return out

    def smooth(
        self, measurements: ArrayLike, method: Literal["auto", "lfilter", "loop"] = "auto"
    ) -> NDArray[np.float64]:
        """Rauch-Tung-Striebel smoothing of a recorded array: the estimates of every sample
        given all readings, before and after it (offline; the online state is not touched).

        The forward pass is :meth:`filter`; the backward pass is
        ``ẑˢ_k = ẑ_k + G_k (ẑˢ_{k+1} − F ẑ_k)``, ``G_k = P_k Fᵀ (F P_k Fᵀ + Q)⁻¹`` with the
        filter's posterior covariances :meth:`posterior_covariances`. The smoothed estimates have
        no lag: the causal filter's velocity trails a fast motion, the smoother's does not.

        Parameters
        ----------
        measurements : array_like, shape (T, c)
            Position readings [m or rad], one row per sample.
        method : {"auto", "lfilter", "loop"}
            Forward pass, see :meth:`filter`.

        Returns
        -------
        ndarray, shape (T, c, 3)
            Smoothed ``[p, v, a]``; the last row equals the filter's.
        """
        zf = self.filter(measurements, method=method)
        T = zf.shape[0]
        post = self.posterior_covariances(T)
        F = self.transition
        prior = F @ post[:-1] @ F.T + self._Q  # (T-1, c, 3, 3): covariance of z_{k+1} given 0..k
        # G_k = P_k Fᵀ prior⁻¹ (prior is symmetric): solve prior G_kᵀ = F P_k.
        gains = np.swapaxes(np.linalg.solve(prior, F @ post[:-1]), -1, -2)
        zs = zf.copy()
        for k in range(T - 2, -1, -1):  # the backward recursion is sequential in time
            innovation = zs[k + 1] - zf[k] @ F.T  # (c, 3)
            zs[k] = zf[k] + np.einsum("cij,cj->ci", gains[k], innovation)
        return zs


def _correct(
    prior: NDArray[np.float64], gain: NDArray[np.float64], y: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Correction ``z⁻ + K (y − p⁻)`` of priors ``(..., c, 3)`` with readings ``(..., c)``."""
    return prior + gain * (y - prior[..., 0])[..., None]


def state_estimate(estimates: ArrayLike) -> NDArray[np.float64]:
    """``[x, v, θ, ω]`` from the two channels' ``[p, v, a]`` estimates, shape (..., 2, 3).

    Returns
    -------
    ndarray, shape (..., 4)
        The positions and velocities of the cart and rod channels, in state order.
    """
    z = np.asarray(estimates)
    if z.shape[-2:] != (2, 3):
        raise ValueError(f"estimates must have shape (..., 2, 3), got {z.shape}")
    return z[..., :2].reshape(*z.shape[:-2], 4)


def _check_finite_rows(y: NDArray[np.float64]) -> None:
    bad = ~np.isfinite(y)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise ValueError(
            f"measurements must be finite: sample {int(k)} (column {int(j)}) is {y[k, j]}"
        )


def kalman_velocity(
    measurements: ArrayLike,
    dt: float = 0.01,
    *,
    measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD,
    jerk_intensity: ArrayLike = DEFAULT_JERK_INTENSITY,
    process_model: ProcessModel = "white",
    steady_state: bool = True,
    initial_covariance: ArrayLike | None = None,
    method: Literal["auto", "lfilter", "loop"] = "auto",
) -> NDArray[np.float64]:
    """Estimate ``[x, v, θ, ω]`` from logged ``[x, θ]`` readings (offline, paper eqs. 19-20).

    Parameters
    ----------
    measurements : array_like, shape (T, 2)
        Cart position [m] and rod angle [rad] per sample, ``dt`` apart.
    dt : float
        Sampling period [s] (0.01 on the rig).
    measurement_std : float or array_like, shape (2,)
        Measurement noise std of x [m] and θ [rad]; default :data:`DEFAULT_MEASUREMENT_STD`.
    jerk_intensity : float or array_like, shape (2,)
        Process noise of each channel, see :func:`constant_acceleration_model`; default
        :data:`DEFAULT_JERK_INTENSITY` (tuned for the white-jerk model).
    process_model : {"white", "piecewise"}
        Jerk model.
    steady_state : bool
        Steady-state gain (``control.dlqe``) or time-varying filter from ``initial_covariance``.
    initial_covariance : array_like, shape (3, 3) or (2, 3, 3), optional
        See :class:`ConstantAccelerationKalman`.
    method : {"auto", "lfilter", "loop"}
        See :meth:`ConstantAccelerationKalman.filter`.

    Returns
    -------
    ndarray, shape (T, 4)
        Estimated ``[x, v, θ, ω]``; row 0 is ``[x₀, 0, θ₀, 0]``. Equals the observations of
        :class:`pendulum_env.wrappers.KalmanVelocityEstimator` fed the same readings.

    Raises
    ------
    ValueError
        On a wrong shape, or a non-finite reading (the message names the sample index).

    Examples
    --------
    >>> t = np.arange(200) * 0.01
    >>> y = np.column_stack([0.1 * np.sin(2 * t), np.pi + 0.2 * np.sin(3 * t)])
    >>> est = kalman_velocity(y, 0.01)
    >>> est.shape
    (200, 4)
    >>> bool(abs(est[-1, 1] - 0.2 * np.cos(2 * t[-1])) < 0.01)
    True
    """
    y, kf = _readings_and_filter(
        measurements, dt, measurement_std, jerk_intensity, process_model, steady_state,
        initial_covariance,
    )  # fmt: skip
    return state_estimate(kf.filter(y, method=method))


def _readings_and_filter(
    measurements: ArrayLike,
    dt: float,
    measurement_std: ArrayLike,
    jerk_intensity: ArrayLike,
    process_model: ProcessModel,
    steady_state: bool,
    initial_covariance: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], ConstantAccelerationKalman]:
    """The logged ``[x, θ]`` readings, shape-checked, and the two-channel filter of the offline
    estimates."""
    y = np.asarray(measurements, dtype=float)
    if y.ndim != 2 or y.shape[1] != 2 or y.shape[0] < 1:
        raise ValueError(f"measurements must have shape (T, 2) of [x, theta], got {y.shape}")
    kf = ConstantAccelerationKalman(
        dt,
        measurement_std,
        jerk_intensity,
        process_model=process_model,
        steady_state=steady_state,
        initial_covariance=initial_covariance,
        n_channels=2,
    )
    return y, kf


def smoothed_velocity(
    measurements: ArrayLike,
    dt: float = 0.01,
    *,
    measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD,
    jerk_intensity: ArrayLike = DEFAULT_JERK_INTENSITY,
    process_model: ProcessModel = "white",
    steady_state: bool = True,
) -> NDArray[np.float64]:
    """``[x, v, θ, ω]`` from logged ``[x, θ]`` readings, smoothed (Rauch-Tung-Striebel over the
    filter of :func:`kalman_velocity` with the same settings,
    :meth:`ConstantAccelerationKalman.smooth`).

    Returns
    -------
    ndarray, shape (T, 4)

    Raises
    ------
    ValueError
        On a wrong shape or a non-finite reading.
    """
    y, kf = _readings_and_filter(
        measurements, dt, measurement_std, jerk_intensity, process_model, steady_state
    )
    return state_estimate(kf.smooth(y))
