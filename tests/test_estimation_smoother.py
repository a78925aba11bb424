"""The Rauch-Tung-Striebel smoother against the closed-form posterior mean of the same Gaussian
model, and its use: no lag where the causal filter lags."""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_env.estimation import ConstantAccelerationKalman, kalman_velocity, smoothed_velocity

DT = 0.01


def _posterior_mean(kf: ConstantAccelerationKalman, y: np.ndarray, ch: int) -> np.ndarray:
    """argmin over z_0..z_{T-1} of the negative log posterior, solved as one linear system:
    prior z_0 ~ N([y_0, 0, 0], P_0), z_{k+1} = F z_k + w (cov Q), y_k = z_k[0] + n (var r)."""
    T = y.shape[0]
    F, Q, r = kf.transition, kf._Q[ch], kf._r[ch]
    P0 = kf.posterior_covariances(1)[0, ch]
    n = 3 * T
    info, vec = np.zeros((n, n)), np.zeros(n)
    P0i, Qi = np.linalg.inv(P0), np.linalg.inv(Q)
    info[:3, :3] += P0i
    vec[:3] += P0i @ np.array([y[0, ch], 0.0, 0.0])
    for k in range(T - 1):
        a, b = slice(3 * k, 3 * k + 3), slice(3 * k + 3, 3 * k + 6)
        info[a, a] += F.T @ Qi @ F
        info[a, b] -= F.T @ Qi
        info[b, a] -= Qi @ F
        info[b, b] += Qi
        info[3 * (k + 1), 3 * (k + 1)] += 1.0 / r
        vec[3 * (k + 1)] += y[k + 1, ch] / r
    return np.linalg.solve(info, vec).reshape(T, 3)


@pytest.mark.parametrize("steady", [True, False])
def test_smoother_is_the_closed_form_posterior_mean(steady: bool) -> None:
    rng = np.random.default_rng(0)
    t = np.arange(40) * DT
    y = np.column_stack([0.1 * np.sin(5 * t), np.pi + 0.5 * np.sin(7 * t)])
    y += rng.normal(0, [1e-3, 2e-3], y.shape)
    kf = ConstantAccelerationKalman(DT, [1e-3, 2e-3], [30.0, 400.0], steady_state=steady)
    zs = kf.smooth(y)
    for ch in range(2):
        np.testing.assert_allclose(zs[:, ch], _posterior_mean(kf, y, ch), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(zs[-1], kf.filter(y)[-1])  # the last sample has no future


def test_smoothed_velocity_has_no_filter_lag() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(400) * DT
    truth_w = 0.8 * 12 * np.cos(12 * t)  # a fast swing: 12 rad/s
    y = np.column_stack([0.05 * np.sin(3 * t), np.pi + 0.8 * np.sin(12 * t)])
    y += rng.normal(0, [5e-4, 1e-3], y.shape)
    filt, smooth = kalman_velocity(y, DT), smoothed_velocity(y, DT)
    inner = slice(50, -50)
    err_f = np.sqrt(np.mean((filt[inner, 3] - truth_w[inner]) ** 2))
    err_s = np.sqrt(np.mean((smooth[inner, 3] - truth_w[inner]) ** 2))
    assert err_s < 0.5 * err_f
    np.testing.assert_array_equal(smooth[:, [0, 2]].shape, (400, 2))


def test_smoothed_velocity_refuses_bad_readings() -> None:
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        smoothed_velocity(np.zeros((10, 3)))
    y = np.zeros((10, 2))
    y[4, 1] = np.nan
    with pytest.raises(ValueError, match="sample 4"):
        smoothed_velocity(y)
