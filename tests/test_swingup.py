"""Energy swing-up: swings up from hanging and balances on the nonlinear env within the episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.swingup import EnergySwingUp
from pendulum_env.dynamics import wrap_angle


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_swings_up_and_balances_within_the_episode(seed):
    env = gym.make("pendulum_env/CartPendulumSwingUp-v0")
    ctrl = EnergySwingUp()
    obs, _ = env.reset(seed=seed)
    state, upright_at, steps = None, None, 0
    for k in range(1000):
        action, state = ctrl.predict(obs, state=state, episode_start=np.array([k == 0]))
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        assert not terminated, info  # the cart never leaves the track
        if upright_at is None and abs(wrap_angle(obs[2])) < 0.05:
            upright_at = k
        if truncated:
            break
    assert steps == 1000 and upright_at is not None and upright_at < 800
    assert abs(wrap_angle(obs[2])) < 0.02 and abs(obs[3]) < 0.1 and abs(obs[0]) < 0.2
    assert bool(state[0])  # the balancing controller holds it at the end


def test_energy_and_mode_logic():
    ctrl = EnergySwingUp()
    hanging = np.array([[0.0, 0.0, np.pi, 0.0], [0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(ctrl.energy(hanging), [-2.0, 0.0])
    action, mode = ctrl.predict(hanging)
    assert action.shape == (2, 1) and mode.tolist() == [False, True]
    assert action[0, 0] == pytest.approx(ctrl.kick)  # at rest hanging: the starting push
    # episode_start resets the mode even if the state said "balancing"
    _, mode = ctrl.predict(hanging, state=np.array([True, True]), episode_start=np.array([1, 0]))
    assert mode.tolist() == [False, True]
    with pytest.raises(ValueError):
        EnergySwingUp(catch_angle=0.8, release_angle=0.5)
    with pytest.raises(ValueError):
        ctrl.predict(np.zeros(3))


def test_evaluate_policy_on_the_swingup_task():
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make("pendulum_env/CartPendulumSwingUp-v0")
    mean, _ = evaluate_policy(EnergySwingUp(), env, n_eval_episodes=1, warn=False)
    assert mean > 400  # ~0 per step hanging, ~1 upright and centred


def test_hand_over_to_a_koopman_lqr():
    from agents.lqr import KoopmanLQR
    from koopman_models import PQEDMD
    from pendulum_env.control_data import collect_upright_rollouts

    model = PQEDMD(family="legendre", p=2, q=1.0, trig=[2]).fit(collect_upright_rollouts(100))
    ctrl = EnergySwingUp(balance=KoopmanLQR(model))
    env = gym.make("pendulum_env/CartPendulumSwingUp-v0")
    obs, _ = env.reset(seed=4)
    state = None
    for k in range(1000):
        action, state = ctrl.predict(obs, state=state, episode_start=np.array([k == 0]))
        obs, _, terminated, truncated, _ = env.step(action)
        assert not terminated
    assert truncated and abs(wrap_angle(obs[2])) < 0.02
