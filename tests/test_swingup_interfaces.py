"""The swing-up loop's interfaces: what the env returns is checked at once, steps are counted
(early-stopped episodes included), and the MPC never hands invalid QP data to OSQP."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.constrained_mpc import ConstrainedKoopmanMPC, problem_defect
from agents.swingup_learning import HoldMonitor, excitation_pieces, learn_swingup
from koopman_models import PQEDMD

SWINGUP = "pendulum_env/CartPendulumSwingUp-v0"
DT = 0.01


class CountSteps(gym.Wrapper):
    """Counts env steps; ``reshape`` changes what reset/step return (not the declared space)."""

    def __init__(self, env: gym.Env, reshape=lambda o: o) -> None:
        super().__init__(env)
        self.steps = 0
        self.reshape = reshape

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return self.reshape(obs), info

    def step(self, action):
        self.steps += 1
        obs, *rest = self.env.step(action)
        return (self.reshape(obs), *rest)


@pytest.mark.parametrize(
    ("reshape", "message"),
    [
        (lambda o: o[:, None], r"env.reset\(\) has shape \(4, 1\)"),
        (lambda o: np.append(o, 0.0), r"env.reset\(\) has shape \(5,\)"),
        (lambda o: o * np.nan, r"env.reset\(\) is not finite"),
    ],
)
def test_a_wrongly_shaped_env_is_refused_at_once(reshape, message) -> None:
    env = CountSteps(gym.make(SWINGUP), reshape)
    assert env.observation_space.shape == (4,)  # the declared space is right
    with pytest.raises(ValueError, match=message):
        learn_swingup(env)
    assert env.steps == 0  # refused at the first reset, before any excitation


def test_an_excitation_too_short_to_validate_is_refused_before_the_rig_moves() -> None:
    env = CountSteps(gym.make(SWINGUP))
    with pytest.raises(ValueError, match=r"gives 1 rollout\(s\) to fit; at least 2"):
        learn_swingup(env, excitation_steps=200, excitation_rollout=200)
    assert env.steps == 0
    assert excitation_pieces(400, 200, 200) == 2  # the defaults
    assert excitation_pieces(205, 200, 200) == 1  # a 5-step tail is not a rollout
    assert excitation_pieces(200, 200, 100) == 2


def test_a_bad_observation_after_a_step_names_the_step() -> None:
    calls = {"n": 0}

    def late(o):
        calls["n"] += 1
        return o if calls["n"] < 4 else o[:3]

    with pytest.raises(ValueError, match=r"env.step\(\) \(step 3\) has shape \(3,\)"):
        learn_swingup(CountSteps(gym.make(SWINGUP), late))


def test_hold_monitor_stops_and_says_why() -> None:
    up, down = np.array([0.0, 0, 0.05, 0]), np.array([0.0, 0, np.pi, 0])
    m = HoldMonitor(0.2, hold_steps=3, track=0.5, fall_stop=2, patience=0)
    assert [m(None, up) for _ in range(3)] == [False, False, True] and m.stopped == "success"
    m = HoldMonitor(0.2, hold_steps=100, track=0.5, fall_stop=0, patience=5)
    assert [m(None, down) for _ in range(5)][-1] and m.stopped == "patience"
    m = HoldMonitor(0.2, hold_steps=100, track=0.5, fall_stop=2, patience=0)
    ends = [m(None, s) for s in (up, down, down, down)]
    assert ends == [False, False, False, True] and m.stopped == "fell"


@pytest.mark.slow
def test_an_early_stopped_failing_episode_is_counted() -> None:
    # After 400 excitation steps the first model has seen no swing; with 0.5 s of patience its
    # episode ends after 50 steps instead of the 1000 of the time limit, and those 50 count.
    env = CountSteps(gym.make(SWINGUP))
    res = learn_swingup(
        env, max_real_steps=520, seed=0, excitation_steps=400, patience=0.5, grid_p=(3,),
        grid_alpha=(1e-4,), final_fit=False,
    )  # fmt: skip
    first = res.history[0]
    assert first["stopped"] == "patience" and first["episode_steps"] == 50
    assert res.real_steps == env.steps == 400 + sum(h["episode_steps"] for h in res.history)
    assert not res.success and res.learning_steps == res.real_steps


# -- invalid QP data -----------------------------------------------------------------------------

F = np.array(
    [[1, DT, 0, 0], [0, 1 - 0.5 * DT, 0, 0], [0, 0, 1, DT], [0, 0, 2 * DT, 1 - 2 * DT]], float
)
G = np.array([0.0, 4 * DT, 0.0, -25 * DT])


@pytest.fixture(scope="module")
def lin() -> PQEDMD:
    rng = np.random.default_rng(0)
    trajs = []
    for _ in range(4):
        xs, u = [rng.uniform(-0.5, 0.5, 4)], rng.uniform(-1, 1, 60)
        for uk in u:
            xs.append(F @ xs[-1] + G * uk)
        trajs.append((np.array(xs), u[:, None], DT))
    return PQEDMD("legendre", p=2, q=1.0, relift_margin=None).fit(trajs)


class NoSolver:
    """Stands in for OSQP after the set-up: any use fails the test."""

    def __getattr__(self, name):
        raise AssertionError(f"invalid data reached OSQP ({name})")


def test_problem_defect_names_non_finite_and_crossed_data(lin: PQEDMD) -> None:
    mpc = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=30, block=5)
    _, problem = mpc.qp(np.array([0.1, 0.0, 0.2, 0.0]), np.zeros(30))
    assert problem_defect(problem) == ""
    bad = dict(problem, grad=np.where(np.arange(problem["grad"].size) == 2, np.nan, 1.0))
    assert problem_defect(bad).startswith("non-finite grad (1 values)")
    lower = problem["lower"].copy()
    lower[7] = problem["upper"][7] + 1.0
    assert problem_defect(dict(problem, lower=lower)) == (
        "crossed bounds in 1 constraint rows (first: row 7)"
    )


def test_a_state_past_the_track_gives_valid_data_and_a_push_back(lin: PQEDMD) -> None:
    mpc = ConstrainedKoopmanMPC(lin, track_limit=0.5, margin=0.08, horizon=30, block=5)
    x0 = np.array([0.6, 0.0, 0.0, 0.0])  # already beyond the track constraint x_max = 0.42
    _, problem = mpc.qp(x0, np.zeros(30))
    assert problem_defect(problem) == ""  # the slack keeps the bounds ordered
    u, plan = mpc.predict(x0)
    assert plan[0].invalid_steps == 0 and u[0] < -0.5  # pushes the cart back (G[1] > 0)


def test_non_finite_model_output_falls_back_without_osqp(lin: PQEDMD) -> None:
    mpc = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=30, block=5)
    x0 = np.array([0.1, 0.0, 0.2, 0.0])
    _, plan = mpc.predict(x0)  # a valid first step sets OSQP up
    nominal = np.concatenate([plan[0].u[1:], plan[0].u[-1:]])
    mpc._solver = NoSolver()
    blown = copy.deepcopy(lin)
    blown.A_ = lin.A_ * 1e200  # the rollout overflows within a few steps
    good_dynamics, mpc.dynamics = (
        mpc.dynamics,
        ConstrainedKoopmanMPC(blown, track_limit=0.5, horizon=30, block=5).dynamics,
    )
    u, plan = mpc.predict(x0, plan, episode_start=np.array([False]))
    p = plan[0]
    assert p.status.startswith("invalid QP data: non-finite") and p.invalid_steps == 1
    assert mpc.invalid_steps == 1 and p.x is None  # warm start dropped
    expected = np.clip(mpc.blocks.T @ nominal / mpc.block, -1, 1)[0]
    assert u[0] == pytest.approx(expected, abs=1e-6)  # the defined fallback: the shifted plan
    assert np.all(np.isfinite(p.disturbance)) and p.expected is None
    # The next valid step sets OSQP up afresh and solves again.
    mpc.dynamics = good_dynamics
    u2, plan = mpc.predict(x0, plan, episode_start=np.array([False]))
    assert not plan[0].status.startswith("invalid") and plan[0].x is not None
    assert np.isfinite(u2[0]) and mpc.invalid_steps == 1


def test_smoothed_fit_states_come_from_the_env_filter() -> None:
    from agents.swingup_learning import env_filter, run_episode, training_rollouts
    from pendulum_env.estimation import state_estimate
    from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator

    env = KalmanVelocityEstimator(EncoderNoise(gym.make(SWINGUP)))
    assert env_filter(gym.make(SWINGUP)) is None
    kalman = env_filter(env)
    ep = run_episode(env, lambda _o, k: np.sin(0.05 * k), seed=0, max_steps=120)
    assert ep.measurements.shape == (121, 2) and ep.fit_states is ep.observations
    ep.smooth_with(kalman)
    np.testing.assert_allclose(ep.fit_states, state_estimate(kalman.smooth(ep.measurements)))
    # The causal filter reproduces the observations; the smoothed states differ from them.
    np.testing.assert_allclose(state_estimate(kalman.filter(ep.measurements)), ep.observations)
    assert np.abs(ep.fit_states[:-1, 3] - ep.observations[:-1, 3]).max() > 1e-3
    train, _ = training_rollouts([ep], 0.01, 60, 2)
    np.testing.assert_array_equal(train[0][0], ep.smoothed[:61])
