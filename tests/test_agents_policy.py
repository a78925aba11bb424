"""The controller contract: every controller is a Policy with SB3's predict, written once."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from agents.lqr import KoopmanLQR, LinearizedLQR
from agents.mpc import KoopmanMPC
from agents.policy import Policy, StatePolicy, check_observation
from agents.swingup import EnergySwingUp
from koopman_models import PQEDMD
from pendulum_env.control_data import collect_upright_rollouts


@pytest.fixture(scope="module")
def model():
    return PQEDMD(family="legendre", p=2, q=1.0, trig=[2]).fit(
        collect_upright_rollouts(100, seed=0)
    )


@pytest.fixture(scope="module")
def controllers(model):
    return {
        "linearized_lqr": LinearizedLQR(),
        "koopman_lqr": KoopmanLQR(model),
        "koopman_mpc": KoopmanMPC(model, horizon=8, block=4, iterations=5),
        "energy_swingup": EnergySwingUp(),
    }


def test_every_controller_is_a_policy_with_one_predict(controllers):
    for name, c in controllers.items():
        assert isinstance(c, Policy), name
        assert isinstance(c, StatePolicy), name
        # the one definition of predict, not a copy per controller
        assert type(c).predict is StatePolicy.predict, name
    assert not isinstance(object(), Policy)


def test_the_rl_agent_is_a_policy_with_the_same_predict():
    pytest.importorskip("stable_baselines3")
    from agents.rl.agent import RLAgent

    assert issubclass(RLAgent, StatePolicy) and RLAgent.predict is StatePolicy.predict


def test_predict_has_sb3s_signature():
    names = list(inspect.signature(Policy.predict).parameters)
    assert names == ["self", "observation", "state", "episode_start", "deterministic"]
    assert list(inspect.signature(StatePolicy.predict).parameters) == names


def test_predict_shapes_clipping_and_errors(controllers):
    obs = np.array([[0.0, 0.0, 0.1, 0.0], [0.3, 0.0, -0.4, 2.0]])
    for name, c in controllers.items():
        a1, _ = c.predict(obs[0])
        a2, _ = c.predict(obs)
        assert a1.shape == (1,) and a2.shape == (2, 1) and a2.dtype == np.float32, name
        assert np.all(np.abs(a2) <= 1.0), name
        np.testing.assert_array_equal(c(obs), a2)
        with pytest.raises(ValueError, match="obs must have shape"):
            c.predict(np.zeros(3))


def test_check_observation():
    s, single = check_observation([1, 2, 3, 4], 4)
    assert s.shape == (1, 4) and single and s.dtype == np.float64
    s, single = check_observation(np.zeros((3, 2)), 2)
    assert s.shape == (3, 2) and not single
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        check_observation(np.zeros((2, 3)), 4)


def test_koopman_mpc_repr_shows_the_lifted_dimension(model):
    mpc = KoopmanMPC(model, horizon=20, block=4, iterations=5)
    d = int(model.n_observables_)
    assert mpc.H_.shape == (5, 5) and d != 5
    assert repr(mpc) == f"KoopmanMPC(horizon=20, block=4, blocks=5, d={d})"
