"""The benchmark's linear DMD baseline: exact on a linear system, ridge as its closed form."""

from __future__ import annotations

import numpy as np

from koopman_pendulum.bench.methods import dmd_fit, dmd_predictor


def _linear_rollouts(rng, A, B, c, n=4, T=60):
    out = []
    for _ in range(n):
        u = rng.uniform(-1, 1, (T, B.shape[1]))
        x = np.empty((T + 1, A.shape[0]))
        x[0] = rng.uniform(-1, 1, A.shape[0])
        for k in range(T):
            x[k + 1] = A @ x[k] + B @ u[k] + c
        out.append((x, u, 0.01))
    return out


def test_dmd_recovers_a_linear_system_and_its_ridge_is_the_closed_form():
    rng = np.random.default_rng(0)
    A = np.array([[0.9, 0.1], [-0.2, 0.8]])
    B = np.array([[0.0], [0.5]])
    c = np.array([0.01, -0.02])
    rolls = _linear_rollouts(rng, A, B, c)
    W = dmd_fit(rolls, 0.0)
    np.testing.assert_allclose(W, np.column_stack([c, A, B]), atol=1e-12)
    x, u, _ = rolls[0]
    np.testing.assert_allclose(dmd_predictor(W)(x[0], u), x, atol=1e-10)
    phi = np.vstack([np.column_stack([np.ones(len(u)), s[:-1], u]) for s, u, _ in rolls])
    y = np.vstack([s[1:] for s, _, _ in rolls])
    for alpha in (1e-6, 1e-2, 10.0):
        G = phi.T @ phi / len(y) + alpha * np.eye(phi.shape[1])
        ref = np.linalg.solve(G, phi.T @ y / len(y)).T  # the reference the fit must equal
        np.testing.assert_allclose(dmd_fit(rolls, alpha), ref, rtol=1e-9, atol=1e-12)
    assert np.abs(dmd_fit(rolls, 10.0)).sum() < np.abs(W).sum()  # the ridge shrinks


def test_mirrored_training_data_keep_the_angle_beside_the_data():
    """--symmetry mirror: every baseline is fitted on the rollouts and their mirror images, the
    angle put on the branch of the data, so that a linear DMD around hanging (θ ≈ π) sees the
    mirror at 2π - θ and comes out symmetric about the hanging rest."""
    from koopman_pendulum.bench.methods import with_mirrors
    from koopman_pendulum.bench.protocols import protocol_data
    from pendulum_env.constants import MIRROR_SYMMETRY as MIRROR

    train = protocol_data("paper", 0, quick=True)["train"]
    both = with_mirrors(train, MIRROR)
    assert len(both) == 2 * len(train) and with_mirrors(train, None) == list(train)
    for (s, u, dt), (sm, um, dtm) in zip(train, both[len(train) :], strict=True):
        np.testing.assert_allclose(sm[:, [0, 1, 3]], -s[:, [0, 1, 3]])
        np.testing.assert_allclose(sm[:, 2], 2 * np.pi - s[:, 2])
        np.testing.assert_allclose(um, -u)
        assert dtm == dt
    W = dmd_fit(train, 0.0, MIRROR)
    np.testing.assert_allclose(W, dmd_fit(both, 0.0), atol=1e-12)
    rest = np.array([0.0, 0.0, np.pi, 0.0])
    np.testing.assert_allclose(W[:, 0] + W[:, 1:5] @ rest, rest, atol=1e-9)  # a fixed point
