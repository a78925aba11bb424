"""Unit tests of the constant-acceleration Kalman filter (paper eqs. 19-20), without the env."""

from __future__ import annotations

import control
import numpy as np
import pytest

from pendulum_env.estimation import (
    DEFAULT_JERK_INTENSITY,
    DEFAULT_MEASUREMENT_STD,
    ConstantAccelerationKalman,
    constant_acceleration_model,
    kalman_velocity,
    steady_state_gain,
)

DT = 0.01


def _noisy_sines(T: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth [x, θ] paths with their exact velocities, plus encoder-like noise."""
    t = np.arange(T) * DT
    x = 0.2 * np.sin(5.0 * t) + 0.05 * np.sin(9.0 * t + 1.0)
    v = 1.0 * np.cos(5.0 * t) + 0.45 * np.cos(9.0 * t + 1.0)
    th = np.pi + 1.0 * np.sin(6.0 * t + 0.3)
    w = 6.0 * np.cos(6.0 * t + 0.3)
    rng = np.random.default_rng(seed)
    y = np.column_stack([x, th]) + rng.normal(0.0, DEFAULT_MEASUREMENT_STD, (T, 2))
    return y, np.column_stack([v, w])


def test_model_matrices() -> None:
    F, H, Q = constant_acceleration_model(DT, 2.0, "white")
    np.testing.assert_allclose(F, [[1, DT, DT**2 / 2], [0, 1, DT], [0, 0, 1]])
    np.testing.assert_array_equal(H, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(Q[2, 2], 2.0 * DT)
    np.testing.assert_allclose(Q[0, 0], 2.0 * DT**5 / 20)
    assert np.all(np.linalg.eigvalsh(Q) > 0)  # white jerk: full rank
    _, _, Qp = constant_acceleration_model(DT, 2.0, "piecewise")
    gamma = np.array([DT**3 / 6, DT**2 / 2, DT])
    np.testing.assert_allclose(Qp, 2.0 * np.outer(gamma, gamma))
    assert np.linalg.matrix_rank(Qp) == 1


@pytest.mark.parametrize("model", ["white", "piecewise"])
def test_steady_gain_matches_dlqe_and_riccati(model: str) -> None:
    r_std, q = 1e-3, 400.0 if model == "white" else 1e5
    K, P = steady_state_gain(DT, r_std, q, model)
    F, H, Q = constant_acceleration_model(DT, q, model)
    r = r_std**2
    # The DARE of the prior covariance: P = F (P - P Hᵀ (H P Hᵀ + r)⁻¹ H P) Fᵀ + Q.
    post = P - np.outer(P[:, 0], P[0, :]) / (P[0, 0] + r)
    np.testing.assert_allclose(F @ post @ F.T + Q, P, rtol=1e-9, atol=1e-18)
    # dlqe's predictor gain L = F K.
    L, _, _ = control.dlqe(F, np.eye(3), H[None, :], Q, [[r]])
    np.testing.assert_allclose(np.asarray(L).ravel(), F @ K, rtol=1e-9)
    # The closed loop of the correction form is stable.
    Ac = (np.eye(3) - np.outer(K, H)) @ F
    assert np.max(np.abs(np.linalg.eigvals(Ac))) < 1.0


@pytest.mark.parametrize("model", ["white", "piecewise"])
def test_time_varying_gain_converges_to_steady_state(model: str) -> None:
    q = DEFAULT_JERK_INTENSITY if model == "white" else (3e5, 4e6)
    kf = ConstantAccelerationKalman(
        DT, DEFAULT_MEASUREMENT_STD, q, process_model=model, steady_state=False
    )
    gains = kf.gains(2000)
    # Early gains differ (the filter trusts its zero-velocity start less over time) ...
    assert not np.allclose(gains[0], kf.steady_gain, rtol=1e-2)
    # ... and the recursion's limit is the Riccati solution.
    np.testing.assert_allclose(gains[-1], kf.steady_gain, rtol=1e-8)
    # The online covariance recursion gives the same gains.
    kf.reset([0.0, np.pi])
    for _ in range(2000):
        kf.update([0.0, np.pi])
    P_prior = kf.transition @ kf.covariance @ kf.transition.T + kf._Q
    K_next = P_prior[:, :, 0] / (P_prior[:, 0, 0] + kf.measurement_std**2)[:, None]
    np.testing.assert_allclose(K_next, kf.steady_gain, rtol=1e-8)


@pytest.mark.parametrize("steady", [True, False])
def test_offline_equals_online(steady: bool) -> None:
    y, _ = _noisy_sines(300)
    kf = ConstantAccelerationKalman(
        DT, DEFAULT_MEASUREMENT_STD, DEFAULT_JERK_INTENSITY, steady_state=steady
    )
    online = [kf.reset(y[0])] + [kf.update(row) for row in y[1:]]
    online = np.array(online)
    # Round-off only (seen: 2.7e-12 on one machine; a wrong gain or ordering gives ~1e-3).
    np.testing.assert_allclose(kf.filter(y, method="loop"), online, rtol=1e-10, atol=1e-10)
    est = kalman_velocity(y, DT, steady_state=steady)
    np.testing.assert_allclose(est, online[:, :, :2].reshape(-1, 4), rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(est[0], [y[0, 0], 0.0, y[0, 1], 0.0])


def test_lfilter_equals_loop() -> None:
    y, _ = _noisy_sines(3000, seed=3)
    fast = kalman_velocity(y, DT, method="lfilter")
    slow = kalman_velocity(y, DT, method="loop")
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(kalman_velocity(y, DT), fast)  # "auto" picks lfilter


def test_channels_are_independent() -> None:
    y, _ = _noisy_sines(200)
    both = ConstantAccelerationKalman(DT, [1e-3, 2e-3], [50.0, 500.0]).filter(y)
    for i, (r, q) in enumerate([(1e-3, 50.0), (2e-3, 500.0)]):
        single = ConstantAccelerationKalman(DT, r, q).filter(y[:, i : i + 1])
        np.testing.assert_allclose(both[:, i], single[:, 0], rtol=1e-12, atol=1e-12)


def test_exact_on_constant_acceleration_without_noise() -> None:
    # The model is exact for a parabola, so the steady-state error vanishes.
    t = np.arange(800) * DT
    x = 0.1 + 0.3 * t - 0.7 * t**2
    est = kalman_velocity(np.column_stack([x, 2.0 * x]), DT)
    np.testing.assert_allclose(est[-1, 1], 0.3 - 1.4 * t[-1], atol=1e-6)
    np.testing.assert_allclose(est[-1, 3], 2.0 * (0.3 - 1.4 * t[-1]), atol=1e-6)


def test_beats_backward_differences_on_synthetic_noise() -> None:
    # Causal against causal: the filter sees the same readings as a backward difference. (The
    # comparison with central differences, on the excitation the defaults are tuned for, is in
    # test_wrappers.py.)
    y, vel = _noisy_sines(1000, seed=7)
    est = kalman_velocity(y, DT)[:, [1, 3]]
    backward = np.diff(y, axis=0) / DT
    skip = 30  # start-up transient: the filters start at zero velocity
    rms_kf = np.sqrt(np.mean((est[skip:] - vel[skip:]) ** 2, axis=0))
    rms_bd = np.sqrt(np.mean((backward[skip - 1 :] - vel[skip:]) ** 2, axis=0))
    print(f"synthetic RMS  Kalman {rms_kf}  backward differences {rms_bd}")
    assert np.all(rms_kf < 0.6 * rms_bd)


def test_bad_inputs() -> None:
    y, _ = _noisy_sines(50)
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        kalman_velocity(y[:, :1], DT)
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        kalman_velocity(y[0], DT)
    bad = y.copy()
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match=r"sample 17 \(column 1\)"):
        kalman_velocity(bad, DT)
    bad[17, 1] = np.inf
    with pytest.raises(ValueError, match="sample 17"):
        kalman_velocity(bad, DT, method="loop")
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        kalman_velocity(y, 0.0)
    with pytest.raises(ValueError, match="measurement_std must be finite and > 0"):
        kalman_velocity(y, DT, measurement_std=(0.0, 1e-3))
    with pytest.raises(ValueError, match="jerk_intensity must be finite and > 0"):
        kalman_velocity(y, DT, jerk_intensity=np.nan)
    with pytest.raises(ValueError, match="process_model must be"):
        kalman_velocity(y, DT, process_model="brownian")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="method must be"):
        kalman_velocity(y, DT, method="fft")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs steady_state=True"):
        kalman_velocity(y, DT, steady_state=False, method="lfilter")
    with pytest.raises(ValueError, match=r"initial_covariance must have shape \(3, 3\)"):
        kalman_velocity(y, DT, steady_state=False, initial_covariance=np.eye(2))
    with pytest.raises(ValueError, match="positive semi-definite"):
        kalman_velocity(y, DT, steady_state=False, initial_covariance=-np.eye(3))
    with pytest.raises(ValueError, match="do not agree on the number of channels"):
        ConstantAccelerationKalman(DT, [1e-3, 1e-3], [1.0, 2.0, 3.0])
    kf = ConstantAccelerationKalman(DT, [1e-3, 1e-3], 1.0)
    with pytest.raises(RuntimeError, match="call reset"):
        kf.update([0.0, 0.0])
    with pytest.raises(ValueError, match=r"reset: measurement must have shape \(2,\)"):
        kf.reset([0.0])
    kf.reset([0.0, 0.0])
    with pytest.raises(ValueError, match="update: measurement must be finite"):
        kf.update([0.0, np.nan])
