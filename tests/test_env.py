"""CartPendulumEnv: registration, checkers, spaces, bad input, tasks, seeding, edge cases."""

from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # check_env renders the "human" mode too

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import pendulum_env
from pendulum_env import CartPendulumEnv, CartPendulumParams
from pendulum_env.dynamics import rk4_step
from pendulum_env.tasks import BalanceTask, IdentificationTask, SwingUpTask, make_task

IDS = list(pendulum_env.ENV_IDS)
ROOT = Path(__file__).resolve().parents[1]


def act(u):
    return np.array([u], dtype=np.float32)


# --- registration and checkers -------------------------------------------------------------


def test_registered_ids_and_episode_lengths():
    expected = {
        "pendulum_env/CartPendulum-v0": ("identification", 500),
        "pendulum_env/CartPendulumBalance-v0": ("balance", 1000),
        "pendulum_env/CartPendulumSwingUp-v0": ("swingup", 1000),
    }
    for env_id, (task, steps) in expected.items():
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == steps
        assert spec.vector_entry_point == "pendulum_env.vector:CartPendulumVectorEnv"
        env = gym.make(env_id)
        assert env.unwrapped.task.name == task
        assert isinstance(env, gym.wrappers.TimeLimit)


def test_public_exports():
    for name in pendulum_env.__all__:
        assert getattr(pendulum_env, name) is not None
        assert name in dir(pendulum_env)
    from pendulum_env.wrappers import EncoderNoise

    assert pendulum_env.EncoderNoise is EncoderNoise  # loaded lazily from pendulum_env.wrappers
    with pytest.raises(AttributeError, match="no attribute"):
        pendulum_env.NoSuchThing  # noqa: B018


def test_reimport_does_not_register_twice():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(pendulum_env)
    assert sum(k.startswith("pendulum_env/") for k in gym.registry) >= 3


def test_make_with_module_prefix_without_prior_import():
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'pendulum_env' not in sys.modules\n"
        "env = gym.make('pendulum_env:pendulum_env/CartPendulum-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, obs.shape)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 0, out.stderr
    assert "CartPendulumEnv (4,)" in out.stdout


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here
        check_env(gym.make(env_id).unwrapped)
        check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
        env = gym.make(env_id, render_mode="human")
        check_env(env.unwrapped)
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_env_checker(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make(env_id), warn=True)


# --- spaces and basic contract -------------------------------------------------------------


def test_spaces_and_exposed_attributes():
    env = CartPendulumEnv()
    assert env.action_space == spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float64
    assert np.all(np.isfinite(env.observation_space.high))
    np.testing.assert_array_equal(env.observation_space.high, [1.0, 20.0, 1e4, 100.0])
    assert env.params == CartPendulumParams() and env.dt == 0.01
    assert env.metadata["render_fps"] == 100
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.0, 0.0, math.pi, 0.0])
    np.testing.assert_array_equal(info["state"], obs)
    for k in range(3):
        obs, reward, terminated, truncated, info = env.step(act(0.5))
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        assert obs.dtype == np.float64 and obs.shape == (4,)
        np.testing.assert_array_equal(info["state"], obs)
        assert env.time == pytest.approx((k + 1) * 0.01)
    # .state and info["state"] are copies
    s = env.state
    s[0] = 123.0
    info["state"][0] = 456.0
    assert env.state[0] == obs[0] != 123.0


def test_action_sample_matches_box_sample():
    """The faster action sampler draws exactly what gymnasium's Box would."""
    env = CartPendulumEnv()
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    env.action_space.seed(7)
    box.seed(7)
    for _ in range(20):
        a, b = env.action_space.sample(), box.sample()
        assert a.dtype == b.dtype == np.float32 and a.shape == (1,)
        np.testing.assert_array_equal(a, b)


def test_step_matches_rk4_step():
    env = CartPendulumEnv(task="swingup", substeps=3)
    obs, _ = env.reset(seed=3)
    for u in (0.25, -0.75, 1.0):  # exact in float32
        expected = rk4_step(obs, u, env.dt, 3, env.params)
        obs, *_ = env.step(act(u))
        np.testing.assert_allclose(obs, expected, rtol=1e-13, atol=1e-15)


# --- actions ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan], dtype=np.float32), "NaN"),
        (np.array([np.inf]), "inf"),
        (np.array([-np.inf], dtype=np.float32), "inf"),
        (float("nan"), "NaN"),
        (np.array([0.1, 0.2]), r"shape \(1,\)"),
        (np.zeros((1, 1)), r"shape \(1,\)"),
        ([0.1, 0.2], r"shape \(1,\)"),
        ("push", "action must be"),
        (None, "action must be a number"),
    ],
)
def test_bad_actions_raise(action, match):
    env = CartPendulumEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_scalar_actions_are_accepted():
    ref = CartPendulumEnv()
    ref.reset(seed=0)
    expected = ref.step(act(0.25))[0]
    for action in (0.25, np.float32(0.25), np.array(0.25), [0.25], np.array([0.25])):
        env = CartPendulumEnv()
        env.reset(seed=0)
        np.testing.assert_allclose(env.step(action)[0], expected, rtol=1e-7)


def test_out_of_range_actions_are_clipped():
    for big, edge in ((5.0, 1.0), (-3.0, -1.0)):
        a, b = CartPendulumEnv(), CartPendulumEnv()
        a.reset(seed=0)
        b.reset(seed=0)
        ra = a.step(act(big))
        rb = b.step(act(edge))
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1] == rb[1]  # the reward sees the clipped action


# --- reset -----------------------------------------------------------------------------------


def test_reset_with_options_state():
    env = CartPendulumEnv(task="balance")
    start = [0.1, -0.2, 0.05, 0.3]
    obs, info = env.reset(seed=0, options={"state": start})
    np.testing.assert_array_equal(obs, start)
    np.testing.assert_array_equal(info["state"], start)
    np.testing.assert_array_equal(env.state, start)
    assert env.time == 0.0
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.reset(options={"state": [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": [0.0, np.nan, 0.0, 0.0]})
    with pytest.raises(ValueError, match="outside the observation space"):
        env.reset(options={"state": [0.0, 50.0, 0.0, 0.0]})
    # unrelated option keys are ignored; the task's start is drawn
    obs, _ = env.reset(seed=0, options={"something": 1})
    assert np.all(np.abs(obs) <= 0.05)


def test_seeding_is_deterministic():
    def run(seed):
        env = gym.make("pendulum_env/CartPendulumSwingUp-v0")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        states = [obs]
        for _ in range(20):
            states.append(env.step(env.action_space.sample())[0])
        return np.array(states)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.allclose(run(5), run(6))


@pytest.mark.parametrize(
    ("task", "center", "noise"),
    [
        ("identification", [0, 0, math.pi, 0], [0, 0, 0, 0]),
        ("balance", [0, 0, 0, 0], [0.05, 0.05, 0.05, 0.05]),
        ("swingup", [0, 0, math.pi, 0], [0.01, 0.01, 0.05, 0.05]),
    ],
)
def test_start_distributions(task, center, noise):
    env = CartPendulumEnv(task=task)
    starts = np.array([env.reset(seed=i)[0] for i in range(40)])
    dev = np.abs(starts - center)
    assert np.all(dev <= np.array(noise) + 1e-15)
    if any(noise):
        assert np.all(dev.max(axis=0) > 0.5 * np.array(noise))  # actually random
    else:
        assert np.all(dev == 0)


# --- tasks: reward, termination, truncation ------------------------------------------------


def test_track_limit_terminates_every_task():
    for task in ("identification", "balance", "swingup"):
        env = CartPendulumEnv(task=task)
        env.reset(options={"state": [0.499, 1.0, 0.0, 0.0]})
        obs, _, terminated, truncated, info = env.step(act(1.0))
        assert terminated and not truncated and info["termination"] == "track"
        assert obs[0] > 0.5 and env.observation_space.contains(obs)


def test_angle_limit_terminates_balance_only():
    env = CartPendulumEnv(task="balance", angle_limit=0.3)
    env.reset(options={"state": [0.0, 0.0, 0.29, 2.0]})
    obs, _, terminated, _, info = env.step(act(0.0))
    assert terminated and info["termination"] == "angle" and obs[2] > 0.3
    # wrapped: a full turn plus a small angle is fine
    env.reset(options={"state": [0.0, 0.0, 2 * math.pi + 0.1, 0.0]})
    assert not env.step(act(0.0))[2]
    for task in ("identification", "swingup"):
        other = CartPendulumEnv(task=task)
        other.reset(options={"state": [0.0, 0.0, 0.29, 2.0]})
        assert not other.step(act(0.0))[2]


def test_rewards():
    ident = CartPendulumEnv()
    ident.reset(seed=0)
    r = ident.step(act(0.0))[1]
    assert r == pytest.approx(-(math.pi**2), rel=1e-3)  # hanging: cost of wrap(π)² = π²
    ident.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    assert ident.step(act(0.0))[1] > -1e-6
    swing = CartPendulumEnv(task="swingup")
    swing.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    assert swing.step(act(0.0))[1] == pytest.approx(1.0, abs=1e-6)
    swing.reset(options={"state": [0.0, 0.0, math.pi, 0.0]})
    assert swing.step(act(0.0))[1] == pytest.approx(0.0, abs=1e-6)
    bal = CartPendulumEnv(task="balance")
    bal.reset(seed=0)
    assert bal.step(act(0.0))[1] == 1.0


def test_task_batched_api_matches_the_env():
    """tasks.reward/termination on arrays give what the env computes on floats."""
    rng = np.random.default_rng(0)
    for name in ("identification", "balance", "swingup"):
        task = make_task(name)
        env = CartPendulumEnv(task=task)
        states, actions, rewards, codes = [], [], [], []
        for _ in range(20):
            s0 = task.initial_state(rng) + rng.uniform(-0.3, 0.3, 4)
            env.reset(options={"state": s0})
            u = rng.uniform(-1, 1)
            obs, r, _, _, info = env.step(act(u))
            states.append(obs)
            actions.append(np.float32(u))
            rewards.append(r)
            codes.append(info.get("termination", ""))
        states = np.array(states)
        np.testing.assert_allclose(
            task.reward(states, np.array(actions)[:, None], states), rewards, rtol=1e-12
        )
        terminated, code = task.termination(states)
        from pendulum_env.tasks import REASONS

        assert [REASONS[c] for c in code] == codes
        assert terminated.dtype == np.bool_


def test_task_termination_codes():
    task = BalanceTask(track_limit=0.5, angle_limit=0.5)
    states = np.array(
        [
            [0.0, 0.0, 0.1, 0.0],
            [0.6, 0.0, 0.1, 0.0],
            [0.0, 0.0, 0.6, 0.0],
            [0.6, 0.0, 0.6, 0.0],
            [np.nan, 0.0, 0.0, 0.0],
        ]
    )
    terminated, code = task.termination(states)
    np.testing.assert_array_equal(terminated, [False, True, True, True, True])
    np.testing.assert_array_equal(code, [0, 1, 2, 1, 3])
    assert not SwingUpTask().termination(states[2])[0]
    assert IdentificationTask().termination(states[1])[0]
    with pytest.raises(ValueError, match="unknown task"):
        make_task("juggle")


def test_time_limit_truncates_and_env_does_not():
    env = gym.make("pendulum_env/CartPendulum-v0")
    env.reset(seed=0)
    for k in range(500):
        _, _, terminated, truncated, _ = env.step(act(0.0))
        assert not terminated
        assert truncated == (k == 499)
    short = gym.make("pendulum_env/CartPendulumSwingUp-v0", max_episode_steps=7)
    short.reset(seed=0)
    assert [short.step(act(0.0))[3] for _ in range(7)][-1]
    raw = CartPendulumEnv()
    raw.reset(seed=0)
    assert not any(raw.step(act(0.0))[3] for _ in range(600))


# --- constructor -----------------------------------------------------------------------------


def test_params_and_individual_keywords():
    env = CartPendulumEnv(pole_length=0.4, cart_friction=0.0)
    assert env.params == CartPendulumParams(pole_length=0.4, cart_friction=0.0)
    p = CartPendulumParams(cart_mass=2.0)
    assert CartPendulumEnv(params=p, cart_mass=2.0).params is p  # consistent: fine
    with pytest.raises(ValueError, match="contradict"):
        CartPendulumEnv(params=p, cart_mass=1.0)
    with pytest.raises(ValueError, match="pole_mass must be > 0"):
        CartPendulumEnv(pole_mass=-1.0)
    made = gym.make("pendulum_env/CartPendulumBalance-v0", gravity=9.0, angle_limit=0.2)
    assert made.unwrapped.params.gravity == 9.0 and made.unwrapped.task.angle_limit == 0.2


def test_task_objects_and_limits():
    task = BalanceTask(track_limit=0.4, angle_limit=0.2)
    env = CartPendulumEnv(task=task)
    assert env.task is task and env.track_limit == 0.4
    assert env.observation_space.high[0] == pytest.approx(0.8)
    CartPendulumEnv(task=task, track_limit=0.4)  # equal: fine
    with pytest.raises(ValueError, match="contradicts"):
        CartPendulumEnv(task=task, track_limit=0.5)
    with pytest.raises(ValueError, match="track_limit must be"):
        CartPendulumEnv(track_limit=-1.0)
    with pytest.raises(ValueError, match="angle_limit must be"):
        CartPendulumEnv(task="balance", angle_limit=4.0)
    with pytest.raises(ValueError, match="dt must be"):
        CartPendulumEnv(dt=0.0)
    with pytest.raises(ValueError, match="substeps must be"):
        CartPendulumEnv(substeps=0)
    with pytest.raises(ValueError, match="render_mode"):
        CartPendulumEnv(render_mode="ascii")
    assert CartPendulumEnv(dt=0.02).metadata["render_fps"] == 50
    assert CartPendulumEnv.metadata["render_fps"] == 100


# --- states that stop being valid ----------------------------------------------------------


def test_nonfinite_state_is_never_returned():
    env = CartPendulumEnv(force_gain=1e300)  # the first push overflows
    obs0, _ = env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(act(1.0))
    assert terminated and info["termination"] == "nonfinite"
    np.testing.assert_array_equal(obs, obs0)  # the last finite state
    assert math.isfinite(reward) and env.observation_space.contains(obs)
    # math.sin(inf) raises inside the scalar path; that is caught too
    env = CartPendulumEnv(pole_length=1e-300, pole_mass=1e300)
    env.reset(options={"state": [0.0, 0.0, 1.0, 50.0]})
    obs, _, terminated, _, info = env.step(act(1.0))
    assert terminated and info["termination"] in ("nonfinite", "bounds")
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)


def test_leaving_velocity_bounds_terminates_with_last_valid_state():
    env = CartPendulumEnv(force_gain=1e4)  # 80 m/s after one step of full push
    obs0, _ = env.reset(seed=0)
    obs, _, terminated, _, info = env.step(act(1.0))
    assert terminated and info["termination"] == "bounds"
    np.testing.assert_array_equal(obs, obs0)


def test_observations_stay_in_space_on_random_rollouts():
    for env_id in IDS:
        env = gym.make(env_id)
        env.action_space.seed(0)
        obs, _ = env.reset(seed=0)
        for _ in range(300):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            if terminated or truncated:
                assert not terminated or info["termination"] in ("track", "angle")
                obs, _ = env.reset()
