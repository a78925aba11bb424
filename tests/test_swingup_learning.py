"""The data-only swing-up loop: refusals, end to end on a quick budget, determinism, no params."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.swingup_learning import learn_swingup, training_rollouts
from pendulum_env.env import CartPendulumEnv
from pendulum_env.wrappers import EncoderNoise

SWINGUP = "pendulum_env/CartPendulumSwingUp-v0"
QUICK = {"excitation_steps": 400, "grid_p": (3,), "grid_alpha": (1e-4,)}
TIMING = {"median_step_time", "median_step_cpu_time", "episode_wall_time"}


def _no_params(self: CartPendulumEnv) -> None:
    raise AssertionError("the learning loop read the env's physical parameters")


def test_an_env_without_the_swingup_spaces_is_refused() -> None:
    with pytest.raises(ValueError, match="swing-up task's spaces"):
        learn_swingup(EncoderNoise(gym.make(SWINGUP)))  # observation [x, θ] only
    with pytest.raises(ValueError, match="swing-up task's spaces"):
        learn_swingup(gym.make("Pendulum-v1"))


def test_budget_below_the_excitation_is_refused() -> None:
    with pytest.raises(ValueError, match="nothing after the excitation"):
        learn_swingup(gym.make(SWINGUP), max_real_steps=300, excitation_steps=400)


@pytest.mark.slow
def test_quick_loop_runs_end_to_end_and_swings_higher(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(CartPendulumEnv, "params", property(_no_params))
    res = learn_swingup(gym.make(SWINGUP), max_real_steps=1600, seed=0, **QUICK)
    swings = [h["max_abs_theta"] for h in res.history]
    assert len(res.history) >= 2
    assert max(swings[1:]) > swings[0] + 0.5  # the refitted model swings the rod higher
    assert res.real_steps <= 1600
    assert res.real_steps == 400 + sum(h["episode_steps"] for h in res.history)
    assert res.history[-1]["real_steps"] == res.real_steps
    assert res.final_episode is not None and res.final_episode.n_steps > 0
    action, _ = res.controller.predict(np.array([0.0, 0.0, np.pi, 0.0]))
    assert action.shape == (1,)
    # The final fit sees every transition, the last episode's included.
    train, val = training_rollouts(res.episodes, res.dt, 200, 4)
    assert res.final_fit["data_steps"] == sum(len(u) for _, u, _ in (*train, *val))
    assert res.final_fit["data_steps"] > res.history[-1]["data_steps"]
    assert res.controller.model is res.model
    assert sum(ep.n_steps for ep in res.episodes) == res.real_steps


@pytest.mark.slow
def test_results_are_deterministic_per_seed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(CartPendulumEnv, "params", property(_no_params))
    runs = [learn_swingup(gym.make(SWINGUP), max_real_steps=650, seed=s, **QUICK) for s in (3, 3)]
    strip = [[{k: v for k, v in h.items() if k not in TIMING} for h in r.history] for r in runs]
    assert strip[0] == strip[1]
    np.testing.assert_array_equal(runs[0].final_episode.inputs, runs[1].final_episode.inputs)
    other = learn_swingup(gym.make(SWINGUP), max_real_steps=650, seed=4, **QUICK)
    assert not np.array_equal(other.final_episode.inputs, runs[0].final_episode.inputs)
