"""Spectrum without the constant mode; stabilised fits keep long rollouts bounded."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from koopman_models.fit import stability
from koopman_models.predict.rollout import linear_rollout


def _affine_model(rng: np.random.Generator, d: int, c: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A with the constant's row e_c^T at position c, and its reduced block."""
    Ar = rng.normal(size=(d - 1, d - 1)) / np.sqrt(d)
    A = np.zeros((d, d))
    keep = np.arange(d) != c
    A[np.ix_(keep, keep)] = Ar
    A[keep, c] = rng.normal(size=d - 1)
    A[c, c] = 1.0
    return A, Ar


@pytest.mark.parametrize("c", [0, 3])
def test_eigenvalues_exclude_the_constant_mode(c: int) -> None:
    rng = np.random.default_rng(0)
    A, Ar = _affine_model(rng, 7, c)
    lam = stability.eigenvalues(A, constant_index=c)
    ref = np.linalg.eigvals(Ar)
    assert lam.shape == (6,)
    np.testing.assert_allclose(np.sort_complex(lam), np.sort_complex(ref), atol=1e-12)
    # spec(A) = {1} ∪ spec(A_r) (block triangular)
    full = np.sort_complex(np.linalg.eigvals(A))
    np.testing.assert_allclose(full, np.sort_complex(np.append(ref, 1.0)), atol=1e-10)
    assert np.all(np.diff(np.abs(lam)) <= 1e-15)  # sorted by decreasing modulus
    assert stability.spectral_radius(A, c) == pytest.approx(np.max(np.abs(ref)))
    assert stability.eigenvalues(A, constant_index=None).shape == (7,)


def test_eigenvalues_fallback_when_constant_row_is_not_exact() -> None:
    rng = np.random.default_rng(1)
    A, _ = _affine_model(rng, 5)
    A[0, 1] = 1e-3  # e.g. a Tikhonov-shrunk, unpinned constant row
    lam = stability.eigenvalues(A)
    full = np.linalg.eigvals(A)
    drop = np.argmin(np.abs(full - 1.0))
    np.testing.assert_allclose(
        np.sort_complex(lam), np.sort_complex(np.delete(full, drop)), atol=1e-12
    )


def test_schur_clip_moves_only_unstable_modes() -> None:
    rng = np.random.default_rng(2)
    V = rng.normal(size=(6, 6))
    lam = np.array([1.3, -1.1, 0.5, 0.2, 0.9, -0.4])
    M = V @ np.diag(lam) @ np.linalg.inv(V)
    out = stability.schur_clip(M, 0.95)
    got = np.sort(np.linalg.eigvals(out).real)
    np.testing.assert_allclose(got, np.sort([0.95, -0.95, 0.5, 0.2, 0.9, -0.4]), atol=1e-8)
    R = np.array(
        [[1.02 * np.cos(0.3), -1.02 * np.sin(0.3)], [1.02 * np.sin(0.3), 1.02 * np.cos(0.3)]]
    )
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(stability.schur_clip(R, 1.0))), 1.0)


def test_stabilize_data_free() -> None:
    rng = np.random.default_rng(3)
    A, _ = _affine_model(rng, 6)
    A[1:, 1:] *= 3.0
    for method in ("clip", "reflect"):
        out = stability.stabilize(A, method=method, max_radius=1.0)
        assert stability.spectral_radius(out) <= 1.0
        np.testing.assert_array_equal(out[0], A[0])  # constant row untouched
        np.testing.assert_array_equal(out[1:, 0], A[1:, 0])
    stable = A.copy()
    stable[1:, 1:] /= 10 * stability.spectral_radius(A)
    np.testing.assert_array_equal(stability.stabilize(stable), stable)
    with pytest.raises(ValueError, match="unknown method"):
        stability.stabilize(A, method="magic")


def test_stable_fit_equals_lstsq_when_already_stable() -> None:
    rng = np.random.default_rng(4)
    n = 300
    x = rng.normal(size=(n, 3))
    u = rng.normal(size=(n, 1))
    A_true = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.1, 0.0, 0.5]])
    y = x @ A_true.T + u @ np.array([[1.0, 0.0, -0.5]]) + 0.3
    px = np.column_stack([np.ones(n), x])
    py = np.column_stack([np.ones(n), y])
    w, *_ = scipy.linalg.lstsq(np.column_stack([px, u]), py)
    A, B, info = stability.stable_fit(px, py, u, return_info=True)
    np.testing.assert_allclose(A, w[:4].T, atol=1e-10)
    np.testing.assert_allclose(B, w[4:].T, atol=1e-10)
    assert not info["changed"] and info["rank"] == 3
    A0, B0 = stability.stable_fit(px, py, None)
    assert B0 is None and A0.shape == (4, 4)
    with pytest.raises(ValueError, match="unknown stabilisation method"):
        stability.stable_fit(px, py, u, method="magic")
    with pytest.raises(ValueError, match="shape"):
        stability.stable_fit(px, py[:10], u)


def _rollout(model, A, B, x0, u):
    """Open-loop ``C z_k`` of the lifted pair ``(A, B)`` from ``x0``, shape (T+1, n)."""
    return linear_rollout(model.lift(x0)[None], np.asarray(u)[None], A, B, model.C_)[0]


def test_stable_fit_keeps_10x_rollout_bounded_on_pendulum_trig_basis() -> None:
    """Trig Legendre p-q basis (p=4, q=0.9): the plain fit explodes, the stabilised one does not.

    Seed 1: the 10× rollouts stay inside the training range of the states (seed 0's swing
    twice as far, so every model extrapolates there).
    """
    from _pendulum_data import make_rollouts

    from koopman_models import PQEDMD
    from koopman_models.data import as_trajectories, snapshot_pairs

    train = make_rollouts(5, 1)
    long = make_rollouts(2, 3001, scale=10)  # 10× the training rollouts' length
    model = PQEDMD("legendre", 4, 0.9, trig=[2]).fit(train)
    X, Y, U = snapshot_pairs(as_trajectories(train))
    px, py = model.lift(X), model.lift(Y)
    c = model.constant_index_
    assert stability.spectral_radius(model.A_, c) > 1.05
    plain = [_rollout(model, model.A_, model.B_, s[0], u) for s, u, _ in long]
    for s, xh in zip(long, plain, strict=True):
        assert not np.all(np.isfinite(xh)) or np.abs(xh - s[0]).max() > 1e6
    # mean state predictor: the scale of a "bounded but useless" model
    mean_state = np.concatenate([s for s, _, _ in train]).mean(axis=0)
    trivial = max(np.abs(s - mean_state).max() for s, _, _ in long)
    for method in ("clip", "norm"):
        A, B = stability.stable_fit(px, py, U, method=method, constant_index=c)
        assert stability.spectral_radius(A, c) <= 1.0
        assert np.all(A[c] == np.eye(A.shape[0])[c]) and np.all(B[c] == 0)
        for s, u, _ in long:
            stab = _rollout(model, A, B, s[0], u)
            assert np.all(np.isfinite(stab))
            assert np.abs(stab - s).max() < 4 * trivial
    # the default keeps the short-horizon accuracy (validation rollouts of the normal length)
    val = make_rollouts(2, 1001)
    A, B = stability.stable_fit(px, py, U, constant_index=c)
    err = np.mean([np.abs(_rollout(model, A, B, s[0], u) - s).mean() for s, u, _ in val])
    assert err < 0.15
