"""The model-trust check: the surrogate of the default sweep's model falls when the plant falls.

Open loop from near the upright under ``0.3 sin(2π t)``: the real balance env leaves the angle
band after 48-73 steps; the surrogate built on the default grid's selection (here a sub-grid of
it, p 3-4 in two families, for time) must terminate at the same step, in the same state, where a
plain lifted trig fit falls 15-40 steps early at 20-33 rad/s.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from koopman_pendulum.bench.surrogate_band import (
    fit_plain_upright_model,
    fit_upright_model,
    steps_in_band,
)
from pendulum_env.surrogate import KoopmanSurrogateEnv

STARTS = ([0.0, 0.0, 0.02, 0.0], [0.0, 0.0, -0.03, 0.0])


@pytest.fixture(scope="module")
def models():
    model, res = fit_upright_model(40, 0, families=["hermite", "laguerre"], p=[3, 4])
    return model, res, fit_plain_upright_model(40, 0)


@pytest.mark.parametrize("start", STARTS)
def test_surrogate_of_the_default_sweep_falls_with_the_plant(models, start) -> None:
    model, res, plain = models
    assert (res.best_row["inputs"], res.best_row["predictor"]) == ("bilinear", "relifted")
    real = steps_in_band(gym.make("pendulum_env/CartPendulumBalance-v0"), start)
    assert real.reason == "angle" and 30 < real.steps < 150  # the plant does fall
    sur = steps_in_band(KoopmanSurrogateEnv(model, "balance"), start)
    assert sur.reason == "angle"
    assert abs(sur.steps - real.steps) <= 2
    np.testing.assert_allclose(sur.last_state, real.last_state, atol=0.1)
    # the check can fail: the plain lifted fit leaves the band early, spinning
    early = steps_in_band(KoopmanSurrogateEnv(plain, "balance"), start)
    assert early.steps < real.steps - 10 and abs(early.last_state[3]) > 10.0


def test_steps_in_band_counts_a_run_without_termination() -> None:
    env = gym.make("pendulum_env/CartPendulumBalance-v0")
    out = steps_in_band(env, [0.0, 0.0, 0.0, 0.0], amplitude=0.0, max_steps=5)
    assert out.steps == 5 and out.reason == "none"  # exactly upright, no input: stays
    with pytest.raises(ValueError, match="max_steps"):
        steps_in_band(env, [0.0, 0.0, 0.0, 0.0], max_steps=0)
