"""The public pieces of pendulum_env: kernel, task hooks, shared helpers, constants,
the rollout type."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from pendulum_env import constants
from pendulum_env.control_data import collect_upright_rollouts, upright_rollouts
from pendulum_env.datasets import ExcitationRollout, collect_excitation_rollouts
from pendulum_env.dynamics import (
    CartPendulumParams,
    MotionConstants,
    motion_constants,
    rk4_components,
    rk4_step,
)
from pendulum_env.env_setup import ActionBox, command_from_action
from pendulum_env.rollouts import Rollout, as_tuples, split_rollouts
from pendulum_env.tasks import BalanceTask, SwingUpTask
from pendulum_env.wrappers import SinusoidalExcitation


def test_motion_constants_name_their_entries():
    k = motion_constants(CartPendulumParams())
    assert isinstance(k, MotionConstants) and isinstance(k, tuple)
    assert k.pole_mass_length == pytest.approx(0.0905 * 0.365)
    assert k.total_weight == pytest.approx((1.12 + 0.0905) * 9.81)
    assert k[6] == k.force_gain == 7.5


def test_float_kernel_is_the_array_kernel():
    k = motion_constants(CartPendulumParams())
    s = (0.1, -0.2, 2.5, 1.0)
    floats = rk4_components(*s, k.force_gain * 0.3, 0.005, 2, k, math.sin, math.cos)
    arrays = rk4_step(np.array(s), 0.3, 0.01, substeps=2)
    np.testing.assert_array_equal(np.array(floats), arrays)


def test_task_hooks_are_public():
    task = BalanceTask(angle_limit=0.4)
    assert task.violations(0.6, 0.0) == (True, False)
    assert task.violations(0.0, 2 * math.pi + 0.5) == (False, True)
    swing = SwingUpTask()
    assert swing.reward_at(0.0, 0.0, 0.0, 0.0, 0.0, math) == 1.0
    r = swing.reward_at(np.zeros(3), 0.0, np.array([0.0, math.pi, 0.0]), 0.0, 0.0, np)
    np.testing.assert_allclose(r, [1.0, 0.0, 1.0])


def test_command_from_action_clips_and_refuses():
    assert command_from_action(np.array([2.0], dtype=np.float32)) == 1.0
    assert command_from_action(-3) == -1.0
    with pytest.raises(ValueError, match="NaN"):
        command_from_action(float("nan"))
    assert ActionBox().shape == (1,)


def test_constants_are_the_defaults():
    env = gym.make("pendulum_env/CartPendulum-v0")
    assert env.unwrapped.dt == constants.DT
    assert env.unwrapped.track_limit == constants.TRACK_LIMIT
    exc = SinusoidalExcitation(env)
    assert exc.amplitude_range == constants.PAPER_AMPLITUDE
    assert exc.omega_range == constants.PAPER_OMEGA
    assert exc.phase_range == constants.PAPER_PHASE
    assert len(constants.STATE_LABELS) == len(constants.STATE_UNITS) == 4
    assert constants.STATE_LABELS[constants.THETA] == "theta"


def test_one_rollout_type_for_both_data_modules():
    exc = collect_excitation_rollouts(2, 20, seed=0)
    up = upright_rollouts(6, seed=0, max_steps=30)
    assert ExcitationRollout is Rollout
    assert all(isinstance(r, Rollout) for r in exc + up)
    for r in up:  # an unmeasured rollout: its true states are its states
        assert r.true_states is r.states and r.measurements is None
        states, inputs, dt = r  # unpacks like the tuple form
        assert states.shape == (len(inputs) + 1, 4) and inputs.shape[1] == 1 and dt == 0.01
    tuples = collect_upright_rollouts(6, seed=0, max_steps=30)
    assert all(type(t) is tuple for t in tuples)
    for t, r in zip(tuples, as_tuples(up), strict=True):
        np.testing.assert_array_equal(t[0], r[0])
        np.testing.assert_array_equal(t[1], r[1])
    train, val, test = split_rollouts(up)
    assert len(train) + len(val) + len(test) == len(up)


def test_as_tuples_passes_tuples_through_and_refuses_true_on_them():
    t = (np.zeros((3, 4)), np.zeros((2, 1)), 0.01)
    assert as_tuples([t])[0] is t
    with pytest.raises(ValueError, match="no true states"):
        as_tuples([t], true=True)
