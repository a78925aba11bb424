"""Settings derived from the rig's data: exact on a system in the fit's class, the nominal
settings on the nominal rig, and different settings on a rig of twice the pole length."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.swingup_learning import excitation_episodes
from agents.swingup_settings import (
    NOMINAL_MPC_OPTIONS,
    NOMINAL_PERIOD,
    derived_mpc_options,
    swing_period,
)

DT = 0.01


def _episode(a: float, b: float, c: float, n: int, seed: int) -> SimpleNamespace:
    """A rod in the fit's model class: ω⁺ = ω + dt (a sin φ + b ω + c u), θ⁺ = θ + dt ω⁺."""
    rng = np.random.default_rng(seed)
    u = np.sin(np.arange(n) * DT * rng.uniform(3, 9)) * rng.uniform(0.2, 1)
    obs = np.zeros((n + 1, 4))
    obs[0, 2] = np.pi + rng.uniform(-0.3, 0.3)
    for k in range(n):
        th, w = obs[k, 2], obs[k, 3]
        w1 = w + DT * (a * np.sin(th - np.pi) + b * w + c * u[k])
        obs[k + 1] = [0.0, 0.0, th + DT * w1, w1]
    return SimpleNamespace(observations=obs, inputs=u)


def test_swing_period_is_exact_on_a_rod_in_its_model_class() -> None:
    omega0 = 2 * np.pi / 1.7
    eps = [_episode(-(omega0**2), -0.4, 3.0, 200, s) for s in range(2)]
    assert swing_period(eps, DT) == pytest.approx(1.7, rel=1e-9)


def test_no_restoring_term_or_no_data_gives_none() -> None:
    assert swing_period([_episode(+4.0, -0.4, 3.0, 200, 0)], DT) is None  # an upright rod
    assert swing_period([_episode(-4.0, 0.0, 1.0, 5, 0)], DT) is None  # too few steps


def test_the_nominal_rig_gets_the_nominal_settings() -> None:
    for period in (NOMINAL_PERIOD, None):
        got = derived_mpc_options(period, DT, 0.5)
        assert got.keys() == NOMINAL_MPC_OPTIONS.keys()
        for key, value in NOMINAL_MPC_OPTIONS.items():
            np.testing.assert_allclose(got[key], value, rtol=1e-12, err_msg=key)
    wide = derived_mpc_options(NOMINAL_PERIOD, DT, 1.0)
    assert wide["margin"] == pytest.approx(0.16)
    assert wide["state_weights"][0] == pytest.approx(NOMINAL_MPC_OPTIONS["state_weights"][0] / 4)
    with pytest.raises(ValueError, match="track_limit"):
        derived_mpc_options(1.0, DT, 0.0)
    with pytest.raises(ValueError, match="period"):
        derived_mpc_options(math.nan, DT, 0.5)


@pytest.mark.parametrize("seed", [0, 1])
def test_twice_the_pole_length_gets_a_longer_horizon_and_other_weights(seed: int) -> None:
    periods, options = [], []
    for length in (0.365, 0.73):
        env = gym.make("pendulum_env/CartPendulumSwingUp-v0", pole_length=length)
        eps = excitation_episodes(env, 400, 200, np.random.default_rng(seed), DT)
        periods.append(swing_period(eps, DT))
        options.append(derived_mpc_options(periods[-1], DT, 0.5))
    # A pendulum's period goes with √l; the cart's coupling shifts it by a few per cent.
    assert periods[1] / periods[0] == pytest.approx(math.sqrt(2), rel=0.08)
    assert periods[0] == pytest.approx(2 * np.pi * math.sqrt(0.365 / 9.81), rel=0.06)
    assert options[1]["horizon"] > options[0]["horizon"]
    assert options[1]["state_weights"][3] > options[0]["state_weights"][3]
    assert options[0]["horizon"] == NOMINAL_MPC_OPTIONS["horizon"]
