"""Success criteria: one rule object per task, applied alike by the plant and the env evaluation."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.evaluation import simulate
from agents.lqr import LinearizedLQR
from agents.success import (
    BALANCE_HELD,
    BALANCE_SETTLED,
    FAILURE_REASONS,
    SWINGUP_CAUGHT,
    TASK_CRITERIA,
    SuccessCriterion,
)
from agents.swingup import EnergySwingUp

ROOT = Path(__file__).resolve().parents[1]


class _Idle:
    """A policy that never pushes (the rod falls)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return np.zeros((np.atleast_2d(observation).shape[0], 1), dtype=np.float32), state


def test_the_criteria_carry_todays_thresholds():
    # lqr job (regions of attraction): settled within 0.1 rad over 1 s, fallen at π/2
    assert (BALANCE_SETTLED.settle_angle, BALANCE_SETTLED.settle_time) == (0.1, 1.0)
    assert BALANCE_SETTLED.fall_angle == 0.5 * math.pi and BALANCE_SETTLED.track_limit == 0.5
    # rl job: balance = the episode holds the balance env's 0.5 rad band, no final window
    assert BALANCE_HELD.settle_time == 0.0 and BALANCE_HELD.fall_angle == 0.5
    # swing-up: within 0.2 rad over the last 1 s (100 steps), no fall angle
    assert SWINGUP_CAUGHT.settle_angle == 0.2 and SWINGUP_CAUGHT.window_steps(0.01) == 100
    assert SWINGUP_CAUGHT.fall_angle is None
    assert TASK_CRITERIA == {"balance": BALANCE_HELD, "swingup": SWINGUP_CAUGHT}
    with pytest.raises(AttributeError):  # frozen (dataclasses.FrozenInstanceError)
        BALANCE_SETTLED.settle_angle = 0.2  # type: ignore[misc]


@pytest.mark.parametrize(
    "kw",
    [
        {"settle_angle": 0.0},
        {"settle_time": -1.0},
        {"fall_angle": 4.0},
        {"track_limit": math.inf},
    ],
)
def test_invalid_criteria_are_refused(kw):
    args = {"name": "x", "settle_angle": 0.1, "settle_time": 1.0, "fall_angle": None, **kw}
    with pytest.raises(ValueError):
        SuccessCriterion(**args)


def test_failures_and_episode_verdicts():
    states = np.array(
        [[0.0, 0, 0.05, 0], [0.6, 0, 0.0, 0], [0.0, 0, 2.0, 0], [np.nan, 0, 0, 0], [0, 0, 0.3, 0]]
    )
    codes = BALANCE_SETTLED.failures(states)
    assert [FAILURE_REASONS[c] for c in codes] == ["", "track", "fell", "nonfinite", ""]
    assert SWINGUP_CAUGHT.failures(states[[2]]).tolist() == [0]  # the angle never fails a swing-up
    assert BALANCE_SETTLED.upright(states).tolist() == [True, True, False, False, False]
    up = np.zeros((150, 4))
    assert SWINGUP_CAUGHT.episode_reason(up, 0.01) == ""
    assert SWINGUP_CAUGHT.episode_reason(up[:50], 0.01) == "unsettled"  # shorter than the window
    late = up.copy()
    late[-10, 2] = 0.25
    assert SWINGUP_CAUGHT.episode_reason(late, 0.01) == "unsettled"
    assert BALANCE_HELD.episode_reason(late, 0.01) == ""  # no window, within 0.5 rad
    late[3, 0] = 0.7
    assert BALANCE_HELD.episode_reason(late, 0.01) == "track"


def test_simulate_judges_a_swing_up_with_the_swing_up_criterion():
    starts = np.array([[0.0, 0.0, math.pi, 0.0], [0.0, 0.0, 0.05 - math.pi, 0.0]])
    res = simulate(EnergySwingUp(), starts, criterion=SWINGUP_CAUGHT)
    assert res.success.all() and res.success_rate == 1.0
    # the balance criterion fails the same runs at once: hanging is below the horizontal
    res = simulate(EnergySwingUp(), starts, duration=1.0)
    assert res.reason.tolist() == ["fell", "fell"] and res.failed_step.tolist() == [1, 1]


@pytest.mark.parametrize(
    ("task", "env_id", "policy"),
    [
        ("balance", "pendulum_env/CartPendulumBalance-v0", LinearizedLQR()),
        ("balance", "pendulum_env/CartPendulumBalance-v0", _Idle()),
        ("swingup", "pendulum_env/CartPendulumSwingUp-v0", EnergySwingUp()),
        ("swingup", "pendulum_env/CartPendulumSwingUp-v0", _Idle()),
    ],
)
def test_plant_and_env_paths_agree_on_the_same_starts(task, env_id, policy):
    pytest.importorskip("stable_baselines3")
    from agents.rl.evaluation import evaluate_agent

    env = gym.make(env_id)
    seed, n = 10_000, 3
    starts = np.array([env.reset(seed=seed + i)[1]["state"] for i in range(n)])
    plant = simulate(policy, starts, criterion=TASK_CRITERIA[task], duration=10.0)
    episodes = evaluate_agent(policy, task, n, seed)
    assert plant.success.tolist() == episodes.successes


def test_the_agents_package_has_no_plotting():
    # (gymnasium / SB3 may load matplotlib themselves: the agents' own modules do not)
    for path in sorted((ROOT / "agents").glob("*.py")):
        assert "import matplotlib" not in path.read_text(encoding="utf-8"), path.name


def test_the_lqr_figures_are_pngs(tmp_path):
    from agents.evaluation import region_of_attraction, simulate
    from agents.lqr import LinearizedLQR
    from koopman_pendulum.lqr.figures import plot_success_map, plot_trajectories

    lqr = LinearizedLQR()
    roa = region_of_attraction(
        lqr, np.linspace(-0.2, 0.2, 3), np.linspace(-0.1, 0.1, 3), duration=2.0
    )
    starts = np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.1, 0.0]])
    rec = simulate(lqr, starts, duration=1.0, record=True)
    for path in (
        plot_success_map(roa, tmp_path / "roa.png", "LQR"),
        plot_trajectories({"LQR": rec}, tmp_path / "traj.png"),
    ):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["roa.png", "traj.png"]  # no temporaries
    with pytest.raises(ValueError, match="not recorded"):
        plot_trajectories({"LQR": simulate(lqr, starts, duration=0.1)}, tmp_path / "x.png")


def test_env_evaluation_says_how_a_swing_up_fails():
    pytest.importorskip("stable_baselines3")
    from agents.lqr import LinearizedLQR
    from agents.rl.evaluation import UPRIGHT_BAND, evaluate_agent
    from agents.swingup import EnergySwingUp

    class PushRight:  # drives the cart off the track: every episode ends there
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.ones((len(obs), 1), dtype=np.float32), state

    pumped = evaluate_agent(EnergySwingUp(), "swingup", 2, 10_000)
    hanging = evaluate_agent(LinearizedLQR(), "swingup", 2, 10_000)  # u ~ 0 hanging down
    pushed = evaluate_agent(PushRight(), "swingup", 2, 10_000)
    assert all(pumped.successes) and pumped.failure_summary()["upright_fraction"] > 0.3
    assert pumped.failure_summary()["closest_to_upright"] < 1e-2
    assert hanging.failure_summary()["upright_fraction"] == 0.0
    assert hanging.failure_summary()["closest_to_upright"] > np.pi - UPRIGHT_BAND
    assert pushed.failure_summary()["track_terminations"] == 1.0
    assert min(pushed.max_abs_x) > 0.5 and len(pushed.to_dict()["max_abs_x"]) == 2
