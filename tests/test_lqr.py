"""LQR controllers: gains against control.dlqr, clear errors, closed loops on the nonlinear env."""

from __future__ import annotations

import control
import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.evaluation import Measurement, evaluate_controller, region_of_attraction, simulate
from agents.lqr import DEFAULT_Q, DEFAULT_R, KoopmanLQR, LinearizedLQR
from agents.mpc import KoopmanMPC
from koopman_models import PQEDMD
from pendulum_env.control_data import collect_upright_rollouts
from pendulum_env.dynamics import linearize_upright
from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator

DT = 0.01


def _zoh(A_c, B_c, dt=DT):
    sysd = control.c2d(control.ss(A_c, B_c, np.eye(A_c.shape[0]), 0), dt, "zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def _linear_data(A, B, n_rollouts=20, steps=40, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_rollouts):
        x = [rng.uniform(-0.2, 0.2, A.shape[0])]
        u = rng.uniform(-0.5, 0.5, (steps, B.shape[1]))
        for k in range(steps):
            x.append(A @ x[-1] + B @ u[k])
        out.append((np.array(x), u, DT))
    return out


@pytest.fixture(scope="module")
def pendulum_model():
    return PQEDMD(family="legendre", p=2, q=1.0, trig=[2]).fit(
        collect_upright_rollouts(150, seed=0)
    )


def test_linearized_lqr_gain_is_dlqr_of_the_zoh_linearization():
    ctrl = LinearizedLQR()
    A, B = _zoh(*linearize_upright())
    K, _, _ = control.dlqr(A, B, DEFAULT_Q, DEFAULT_R)
    np.testing.assert_allclose(ctrl.K_, K, rtol=1e-10)
    assert np.abs(ctrl.closed_loop_eigenvalues_).max() < 1
    u, state = ctrl.predict(np.array([0.0, 0.0, 0.1, 0.0]))
    assert u.shape == (1,) and u.dtype == np.float32 and state is None
    assert u[0] == pytest.approx(np.clip(-K[0, 2] * 0.1, -1, 1), rel=1e-6)
    batch, _ = ctrl.predict(np.zeros((5, 4)))
    assert batch.shape == (5, 1)
    # a rod that turned over once is the same upright
    np.testing.assert_allclose(
        ctrl.predict([0, 0, 2 * np.pi + 0.05, 0])[0], ctrl.predict([0, 0, 0.05, 0])[0]
    )


@pytest.mark.parametrize("design", ["linearization", "reduced"])
def test_koopman_lqr_on_a_lifted_linear_system_equals_dlqr(design):
    A, B = _zoh(*linearize_upright())
    model = PQEDMD(family="hermite", p=2, q=1.0).fit(_linear_data(A, B))
    assert model.n_observables_ == 5  # constant and the four order-one elements
    # lifted_weight only keeps the reduced problem detectable; tiny here so the gains must agree
    ctrl = KoopmanLQR(model, design=design, lifted_weight=1e-12)
    K, _, _ = control.dlqr(A, B, DEFAULT_Q, DEFAULT_R)
    assert ctrl.design_ == design
    np.testing.assert_allclose(ctrl.K_state_, K, rtol=1e-6, atol=1e-9)
    s = np.array([[0.1, -0.2, 0.05, 0.3]])
    np.testing.assert_allclose(ctrl.command(s), -(s @ K.T)[:, 0], rtol=1e-6, atol=1e-9)


def test_model_implied_design_on_a_lifted_linear_system_with_products_equals_dlqr():
    """Products in the basis (squares, pairs) must not change the floor design's gain."""
    A, B = _zoh(*linearize_upright())
    model = PQEDMD(family="hermite", p=3, q=1.0).fit(_linear_data(A, B))
    assert model.n_observables_ == 15  # constant, 4 order-one, 4 squares, 6 pairs
    ctrl = KoopmanLQR(model, design="linearization")
    K, _, _ = control.dlqr(A, B, DEFAULT_Q, DEFAULT_R)
    np.testing.assert_allclose(ctrl.K_state_, K, rtol=1e-8, atol=1e-10)


def test_non_stabilizable_model_gives_a_clear_error():
    # x1 is unstable and not reached by the input: no design can exist.
    A = np.diag([1.1, 0.5, 0.9, 0.8])
    B = np.array([[0.0], [1.0], [0.5], [0.2]])
    model = PQEDMD(family="legendre", p=2, q=1.0).fit(_linear_data(A, B))
    with pytest.raises(ValueError, match="no LQR design exists") as err:
        KoopmanLQR(model)
    assert "linearization" in str(err.value) and "reduced" in str(err.value)
    with pytest.raises(ValueError, match="no LQR design exists"):
        KoopmanLQR(model, design="reduced")


def test_bad_arguments(pendulum_model):
    with pytest.raises(ValueError, match="Q must have shape"):
        KoopmanLQR(pendulum_model, Q=np.eye(3))
    with pytest.raises(ValueError, match="R must have shape"):
        KoopmanLQR(pendulum_model, R=np.eye(2))
    with pytest.raises(ValueError, match="positive definite"):
        LinearizedLQR(R=[[0.0]])
    with pytest.raises(ValueError, match="symmetric"):
        LinearizedLQR(Q=np.triu(np.ones((4, 4))))
    with pytest.raises(ValueError, match="target must be"):
        KoopmanLQR(pendulum_model, target=[0.0, 0.0])
    with pytest.raises(ValueError, match="design must be"):
        KoopmanLQR(pendulum_model, design="magic")
    with pytest.raises(ValueError, match="fitted PQEDMD"):
        KoopmanLQR(PQEDMD())

    class LooksLikeAModel:  # duck-typed objects are refused: one loader for every package
        n_states_ = 4
        A = np.eye(5)
        B = np.zeros((5, 1))
        C = np.eye(5)[1:]
        lift = lift_jacobian = staticmethod(lambda x: x)

    with pytest.raises(ValueError, match="fitted PQEDMD or the path"):
        KoopmanLQR(LooksLikeAModel())
    with pytest.raises(FileNotFoundError, match="no such model file"):
        KoopmanLQR("no/such/model.npz")
    ctrl = KoopmanLQR(pendulum_model)
    with pytest.raises(ValueError, match="obs must have shape"):
        ctrl.predict(np.zeros(3))
    with pytest.raises(ValueError, match="multiple of block"):
        KoopmanMPC(pendulum_model, horizon=10, block=3)


def test_reduced_design_keeps_the_state_modes(pendulum_model):
    ctrl = KoopmanLQR(pendulum_model, design="reduced")
    info = ctrl.info_
    assert info["constant_removed"] and info["linearized_closed_loop_radius"] < 1
    # the upright mode (ρ ≈ 1.054) and the cart mode (1.0) are kept, the spurious one dropped
    dropped = np.abs(info["dropped_eigenvalues"])
    assert pendulum_model.spectral_radius() > 1.1 and dropped.max() > 1.1 and info["n_kept"] >= 4
    lin = KoopmanLQR(pendulum_model, design="linearization")
    np.testing.assert_allclose(ctrl.K_state_, lin.K_state_, rtol=0.2)


def test_model_path_and_default_design(pendulum_model, tmp_path):
    path = pendulum_model.save(tmp_path / "m.npz")
    ctrl = KoopmanLQR(path)
    assert ctrl.design_ in ("linearization", "reduced")
    assert set(ctrl.design_errors_) <= {"linearization", "reduced"}


def _balance(env, ctrl, steps=300):
    obs, _ = env.reset(seed=0, options={"state": [0.0, 0.0, 0.1, 0.0]})
    for _ in range(steps):
        obs, _, terminated, _, info = env.step(ctrl.predict(obs)[0])
        assert not terminated, info
    return info["state"]


@pytest.fixture(scope="module")
def controllers(pendulum_model):
    return {
        "linearized": LinearizedLQR(),
        "koopman_a": KoopmanLQR(pendulum_model, design="linearization"),
        "koopman_b": KoopmanLQR(pendulum_model, design="reduced"),
        "koopman_mpc": KoopmanMPC(pendulum_model, horizon=20, block=4, iterations=20),
    }


@pytest.mark.parametrize("name", ["linearized", "koopman_a", "koopman_b", "koopman_mpc"])
def test_short_closed_loop_balance_on_the_nonlinear_env(controllers, name):
    ctrl = controllers[name]
    final = _balance(gym.make("pendulum_env/CartPendulumBalance-v0"), ctrl)
    assert abs(final[2]) < 0.02 and abs(final[0]) < 0.1
    # with encoder noise and the Kalman filter in the loop
    noisy = KalmanVelocityEstimator(EncoderNoise(gym.make("pendulum_env/CartPendulumBalance-v0")))
    final = _balance(noisy, ctrl)
    assert abs(final[2]) < 0.03


def test_evaluate_policy_runs_on_every_controller(controllers):
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make("pendulum_env/CartPendulumBalance-v0", max_episode_steps=200)
    for ctrl in controllers.values():
        mean, std = evaluate_policy(ctrl, env, n_eval_episodes=2, warn=False)
        assert mean == pytest.approx(200.0) and std == 0.0


def test_region_of_attraction_and_batched_noise(controllers):
    ctrl = controllers["linearized"]
    roa = region_of_attraction(ctrl, [-0.7, 0.0, 0.1, 0.7], [0.0, 0.2], duration=3.0)
    assert roa.success[:, 1:3].all() and not roa.success[:, [0, 3]].any()
    assert roa.area == pytest.approx(4 * (1.4 / 3) * 0.2)
    assert roa.small_angle_rate == 1.0
    ev = evaluate_controller(ctrl, [0.0, 0.15], [0.0], [0.0, 1.0], noise=True, duration=3.0)
    assert ev["small_angle_rate"] == 1.0 and ev["x_map"].success.all()
    # the batched filter is the wrapper's default filter
    wrapper = KalmanVelocityEstimator(EncoderNoise(gym.make("pendulum_env/CartPendulumBalance-v0")))
    np.testing.assert_allclose(
        Measurement().kalman_filter(DT).steady_gain, wrapper.kalman.steady_gain
    )
    res = simulate(ctrl, [[0.0, 0.0, 0.1, 0.0]], duration=1.0, record=True)
    assert res.states.shape == (101, 1, 4) and res.inputs.shape == (100, 1)
    # θ0 = 0.3 rad at rest: saturated from the start, the cart reaches the track end
    res = simulate(ctrl, [[0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 1.0, 0.0]], duration=2.0)
    assert res.reason.tolist() == ["track", "fell"] and not res.success.any()


def test_replace_mode_model_goes_through_the_embedding_inverse():
    # C gives (x, v, ω, cos θ, sin θ): the state-level map is the embedding Jacobian's inverse.
    model = PQEDMD(family="legendre", p=2, q=1.0, trig=[2], trig_mode="replace").fit(
        collect_upright_rollouts(150, seed=0)
    )
    assert model.C.shape[0] == 5
    for design in ("linearization", "reduced"):
        ctrl = KoopmanLQR(model, design=design)
        np.testing.assert_allclose(ctrl.K_state_, LinearizedLQR().K_, rtol=0.2)
        assert simulate(ctrl, [[0.0, 0.0, 0.1, 0.0], [0.1, 0.0, -0.15, 0.0]]).success.all()
