"""Edge cases: clear errors and gymnasium's warnings at the envs' edges."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from pendulum_env.env import CartPendulumEnv
from pendulum_env.vector import CartPendulumVectorEnv
from pendulum_env.wrappers import SinusoidalExcitation


def _terminated_env() -> CartPendulumEnv:
    env = CartPendulumEnv(task="balance")
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.45, 2.0]})
    for _ in range(200):
        *_, terminated, _, _ = env.step(np.zeros(1, dtype=np.float32))
        if terminated:
            return env
    raise AssertionError("the rod should have fallen")


def test_step_after_termination_warns_and_reset_clears_it():
    env = _terminated_env()
    with pytest.warns(UserWarning, match="already returned terminated = True"):
        env.step(np.zeros(1, dtype=np.float32))
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step(np.zeros(1, dtype=np.float32))


@pytest.mark.parametrize("limit", [-1.0, 0.0, float("nan"), 4.0])
def test_invalid_angle_limit_is_refused_on_every_id(limit):
    for env_id in ("pendulum_env/CartPendulum-v0", "pendulum_env/CartPendulumSwingUp-v0"):
        with pytest.raises(ValueError, match="angle_limit must be"):
            gym.make(env_id, angle_limit=limit)
    gym.make("pendulum_env/CartPendulum-v0", angle_limit=0.5).close()  # valid: still ignored


@pytest.mark.parametrize(
    ("excitation", "match"),
    [
        ({"amplitude": 50.0}, r"amplitude'\] must be <= 1\.0"),
        ({"amplitude": -0.1}, r"amplitude'\] must be >= 0\.0"),
        ({"omega": -3.0}, r"omega'\] must be >= 0\.0"),
        ({"phase": float("inf")}, r"phase'\] must be finite"),
        ({"omega": (1.0, 2.0)}, "must be a number"),
    ],
)
def test_excitation_reset_options_are_checked_like_the_constructor(excitation, match):
    env = SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0"))
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"excitation": excitation})
    with pytest.raises(ValueError, match=r"amplitude must be <= 1\.0"):
        SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0"), amplitude=50.0)


@pytest.mark.parametrize(
    "make",
    [
        lambda: CartPendulumEnv(),
        lambda: CartPendulumVectorEnv(3),
        lambda: SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0")),
    ],
)
def test_reset_options_that_are_not_a_dict_give_a_clear_error(make):
    env = make()
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(seed=0, options=[1, 2])
