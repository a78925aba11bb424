"""Tests of the SOC stable fit (koopman_models.fit.stability)."""

from __future__ import annotations

import numpy as np

from koopman_models.fit.stability import spectral_radius, stable_fit, stable_fit_soc


def _data(seed: int, top: float):
    """Observables [1, x] of a noisy linear system whose fastest mode has modulus ``top``."""
    rng = np.random.default_rng(seed)
    k = 5
    q, _ = np.linalg.qr(rng.normal(size=(k, k)))
    a = q @ np.diag(np.linspace(0.5, top, k)) @ q.T + 0.05 * rng.normal(size=(k, k))
    a *= top / np.max(np.abs(np.linalg.eigvals(a)))
    x = np.zeros((400, k))
    u = rng.normal(size=(399, 1))
    x[0] = rng.normal(size=k)
    for t in range(399):
        x[t + 1] = a @ x[t] + 0.3 * u[t, 0] + 0.02 * rng.normal(size=k)
    psi = np.hstack([np.ones((400, 1)), x])
    return psi[:-1], psi[1:], u


def test_radius_at_most_one_where_the_plain_fit_is_unstable():
    px, py, u = _data(0, 1.03)
    w, *_ = np.linalg.lstsq(np.hstack([px, u]), py, rcond=None)
    assert spectral_radius(w[:6].T, constant_index=0) > 1.0  # the plain fit is unstable
    a, b, info = stable_fit_soc(px, py, u, constant_index=0)
    assert spectral_radius(a, constant_index=0) <= 1.0 + 1e-9
    assert info["norm_bound"] <= 1.0 + 1e-9
    assert np.array_equal(a[0], np.eye(6)[0]) and np.all(b[0] == 0)
    # As accurate as today's clipped fit (one-step residual).
    ac, bc = stable_fit(px, py, u, method="clip", constant_index=0)
    res = np.mean((py - px @ a.T - u @ b.T) ** 2)
    res_clip = np.mean((py - px @ ac.T - u @ bc.T) ** 2)
    assert res <= 1.05 * res_clip
    assert info["residual"] <= info["residual_init"]


def test_stable_data_keeps_the_least_squares_solution():
    px, py, u = _data(1, 0.9)
    a, b, info = stable_fit_soc(px, py, u, constant_index=0)
    assert info["init"] == "lstsq"
    w, *_ = np.linalg.lstsq(np.hstack([px, u]), py, rcond=None)
    res = np.mean((py - px @ a.T - u @ b.T) ** 2)
    res_ls = np.mean((py - np.hstack([px, u]) @ w) ** 2)
    assert res <= res_ls * (1 + 1e-3)
    assert spectral_radius(a, constant_index=0) <= 1.0
