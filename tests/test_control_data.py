"""Data around the upright for control: starts, excitation, ends, Trajectory compatibility."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models.data import as_trajectories
from pendulum_env.control_data import DEFAULT_START_BOX, collect_upright_rollouts, split_rollouts
from pendulum_env.dynamics import rk4_step, wrap_angle


@pytest.mark.parametrize("excitation", ["random", "sinusoidal", "mixed"])
def test_rollouts_start_in_the_box_and_end_at_the_band_or_track(excitation):
    rollouts = collect_upright_rollouts(40, seed=3, excitation=excitation, max_steps=80)
    assert 0 < len(rollouts) <= 40
    for states, inputs, dt in rollouts:
        assert dt == 0.01 and states.shape == (len(inputs) + 1, 4) and inputs.shape[1] == 1
        assert np.all(np.abs(states[0]) <= np.asarray(DEFAULT_START_BOX))
        assert 10 <= len(inputs) <= 80 and np.all(np.abs(inputs) <= 0.5)
        inside = (np.abs(states[:, 0]) <= 0.5) & (np.abs(wrap_angle(states[:, 2])) <= 0.8)
        assert inside[:-1].all()  # every state but the last is inside
        assert len(inputs) == 80 or not inside[-1]  # ended by max_steps or by leaving
        # the physics: one RK4 step per sample
        np.testing.assert_allclose(states[1:], rk4_step(states[:-1], inputs[:, 0], dt), atol=1e-12)
    trajs = as_trajectories(rollouts)
    assert len(trajs) == len(rollouts)


def test_reproducible_and_feedback_makes_rollouts_longer():
    a = collect_upright_rollouts(10, seed=5)
    b = collect_upright_rollouts(10, seed=5)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b, strict=True))
    gain = np.array([-0.93, -2.34, -8.69, -1.58])  # the linearized LQR
    fb = collect_upright_rollouts(10, seed=5, feedback_gain=gain, max_steps=150)
    assert np.mean([len(r[1]) for r in fb]) > 2 * np.mean([len(r[1]) for r in a])


def test_split_and_errors():
    rollouts = collect_upright_rollouts(20, seed=0)
    tr, va, te = split_rollouts(rollouts)
    assert len(tr) + len(va) + len(te) == len(rollouts) and min(len(va), len(te)) >= 1
    with pytest.raises(ValueError, match="excitation"):
        collect_upright_rollouts(5, excitation="chirp")
    with pytest.raises(ValueError, match="start_box"):
        collect_upright_rollouts(5, start_box=(0.6, 0, 0, 0))
    with pytest.raises(ValueError, match="amplitude"):
        collect_upright_rollouts(5, amplitude=2.0)
    with pytest.raises(ValueError, match="feedback_gain"):
        collect_upright_rollouts(5, feedback_gain=[1.0, 2.0])
    with pytest.raises(ValueError, match="fractions"):
        split_rollouts(rollouts, (0.5, 0.6))
