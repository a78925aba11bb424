"""Controllers on bilinear Koopman models: the input matrix at the target (agents.lqr)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluation import simulate
from agents.lqr import KoopmanLQR, lqr_gain
from agents.mpc import KoopmanMPC
from koopman_models import PQEDMD
from pendulum_env.control_data import collect_upright_rollouts


@pytest.fixture(scope="module")
def data():
    return collect_upright_rollouts(150, seed=0)


@pytest.fixture(scope="module")
def linear_model(data):
    return PQEDMD(family="legendre", p=2, q=1.0, trig=[2]).fit(data)


@pytest.fixture(scope="module")
def bilinear_model(data):
    return PQEDMD(family="legendre", p=2, q=1.0, trig=[2], inputs="bilinear").fit(data)


def _today(model):
    """A copy whose input matrix at any operating point is ``B`` (the design before ``N``)."""
    old = PQEDMD.from_state(model.get_state())
    old.operating_point = lambda x_op=None, u_op=None: (old.A, old.B)
    return old


@pytest.mark.parametrize("design", ["linearization", "reduced"])
def test_zero_n_gives_exactly_todays_gains(linear_model, design):
    assert not np.any(linear_model.N)
    new = KoopmanLQR(linear_model, design=design)
    old = KoopmanLQR(_today(linear_model), design=design)
    np.testing.assert_array_equal(new.B_op_, linear_model.B)
    np.testing.assert_array_equal(new.K_, old.K_)
    np.testing.assert_array_equal(new.K_state_, old.K_state_)


def test_zero_n_gives_exactly_todays_mpc(linear_model):
    new = KoopmanMPC(linear_model, horizon=20, block=4)
    old = KoopmanMPC(_today(linear_model), horizon=20, block=4)
    np.testing.assert_array_equal(new.H_, old.H_)
    np.testing.assert_array_equal(new.G_z_, old.G_z_)


def _one_step(model, x, u):
    return model.predict(x, [[u]], predictor="lifted")[1]


def test_bilinear_design_uses_the_operating_point_input_matrix(bilinear_model):
    model = bilinear_model
    target = np.zeros(4)
    ctrl = KoopmanLQR(model, design="linearization")
    b_op = model.B[:, 0] + model.N[0] @ model.lift(target)
    np.testing.assert_allclose(ctrl.B_op_[:, 0], b_op, rtol=0, atol=1e-14)
    # Finite-difference linearisation of one predict step at the target (affine in u: exact).
    h = 1e-4
    fd_b = (_one_step(model, target, h) - _one_step(model, target, -h)) / (2 * h)
    np.testing.assert_allclose(ctrl.B_lin_[:, 0], fd_b, rtol=1e-8, atol=1e-10)
    # ... and N matters: C B alone is a different input matrix.
    assert np.abs(model.C @ model.B[:, 0] - fd_b).max() > 1e-3 * np.abs(fd_b).max()
    fd_a = np.empty((4, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = 1e-6
        fd_a[:, j] = (_one_step(model, dx, 0.0) - _one_step(model, -dx, 0.0)) / 2e-6
    np.testing.assert_allclose(ctrl.A_lin_, fd_a, rtol=1e-5, atol=1e-7)
    K_x, _ = lqr_gain(fd_a, fd_b[:, None], ctrl.Q, ctrl.R)
    np.testing.assert_allclose(ctrl.info_["K_x"], K_x, rtol=1e-4)


def test_reduced_design_and_mpc_use_the_operating_point(bilinear_model):
    red = KoopmanLQR(bilinear_model, design="reduced")
    lin = KoopmanLQR(bilinear_model, design="linearization")
    np.testing.assert_array_equal(red.B_op_, lin.B_op_)
    # p = 2 basis (constant + the embedded variables): the reduction equals (a) on the states
    rho = np.abs(np.linalg.eigvals(lin.A_lin_ - lin.B_lin_ @ red.K_state_)).max()
    assert rho < 1.0
    mpc = KoopmanMPC(bilinear_model, horizon=20, block=4)
    np.testing.assert_array_equal(mpc.base.B_op_, lin.B_op_)
    # one-step horizon: H = (C_x B*)ᵀ (Q + P) (C_x B*) + R, the prediction's input matrix is B*
    one = KoopmanMPC(bilinear_model, horizon=1, block=1)
    bx = lin.B_lin_
    expected = bx.T @ (one.Q + one.P_) @ bx + one.R
    np.testing.assert_allclose(one.H_, expected, rtol=1e-12)


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_bilinear_model_controller_balances_the_real_env(bilinear_model, kind):
    ctrl = (
        KoopmanLQR(bilinear_model)
        if kind == "lqr"
        else KoopmanMPC(bilinear_model, horizon=20, block=4, iterations=20)
    )
    starts = np.array([[0.0, 0.0, th, 0.0] for th in (-0.15, -0.05, 0.05, 0.1, 0.15)])
    res = simulate(ctrl, starts, duration=5.0)
    assert res.success.all(), res.reason
    assert np.abs(res.final_states[:, 2]).max() < 0.02
