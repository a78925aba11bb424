"""The shared measurement model: encoder readings and the batched steady-state Kalman filter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from pendulum_env.dynamics import rk4_step
from pendulum_env.measurement import MeasurementModel, encoder_error_std, state_estimate
from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator, SinusoidalExcitation


def test_defaults_are_the_wrappers():
    model = MeasurementModel()
    env = EncoderNoise(gym.make("pendulum_env/CartPendulum-v0"))
    np.testing.assert_array_equal(model.resolution, env.resolution)
    np.testing.assert_array_equal(model.std, env.std)
    np.testing.assert_array_equal(model.error_std, env.measurement_std)
    kf = KalmanVelocityEstimator(env).kalman
    ours = model.kalman_filter(0.01)
    np.testing.assert_array_equal(ours.steady_gain, kf.steady_gain)
    np.testing.assert_array_equal(ours.transition, kf.transition)


def test_noiseless_encoder_gets_a_regular_filter():
    model = MeasurementModel(0.0, 0.0, 0.0, 0.0)
    assert np.all(model.filter_std == 1e-6)
    assert np.all(np.isfinite(model.kalman_filter(0.01).steady_gain))


def test_refuses_negative_settings():
    with pytest.raises(ValueError, match="angle_std must be finite and >= 0"):
        MeasurementModel(angle_std=-1.0)


def test_read_is_batched_and_matches_the_wrapper_stream():
    states = np.array([[0.1, 0.0, np.pi, 0.0], [-0.2, 1.0, 0.3, 2.0]])
    model = MeasurementModel()
    y = model.read(states, np.random.default_rng(4))
    assert y.shape == (2, 2)
    first = model.read(states[0], np.random.default_rng(4))  # the first two normals of the stream
    np.testing.assert_array_equal(first, y[0])
    err = encoder_error_std(model.resolution, model.std)
    assert np.all(np.abs(y - states[:, [0, 2]]) < model.resolution + 8 * err)


def test_batched_step_equals_the_wrapper():
    env = KalmanVelocityEstimator(
        EncoderNoise(SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0")))
    )
    obs, info = env.reset(seed=11)
    observations, readings = [obs], [info["measurement"]]
    for _ in range(150):
        obs, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        observations.append(obs)
        readings.append(info["measurement"])
    kf = MeasurementModel().kalman_filter(env.unwrapped.dt)
    n = 3  # the same readings in three loops of a batch
    z = kf.start(np.broadcast_to(readings[0], (n, 2)))
    got = [state_estimate(z)]
    for y in readings[1:]:
        z = kf.step(z, np.broadcast_to(y, (n, 2)))
        got.append(state_estimate(z))
    got = np.array(got)
    for i in range(n):
        np.testing.assert_allclose(got[:, i], np.array(observations), rtol=0, atol=1e-12)
    # A single loop (shape (2, 3)) does exactly what the wrapper's filter does.
    z = kf.start(readings[0])
    for y in readings[1:]:
        z = kf.step(z, y)
    np.testing.assert_array_equal(state_estimate(z), observations[-1])


def test_batched_api_reproduces_the_closed_loop_evaluation_loop():
    """The loop agents/evaluation.py wrote by hand (kf._F, gain[None]) gives the same bits."""
    model = MeasurementModel()
    kf = model.kalman_filter(0.01)
    starts = np.column_stack([np.zeros(5), np.zeros(5), np.linspace(-0.2, 0.2, 5), np.zeros(5)])

    def run(new_api: bool) -> np.ndarray:
        rng = np.random.default_rng(0)
        s = starts.copy()
        if new_api:
            z = kf.start(model.read(s, rng))
        else:
            z = np.zeros((5, 2, 3))
            z[:, :, 0] = model.read(s, rng)
        out = []
        for _ in range(100):
            obs = state_estimate(z) if new_api else z[:, :, :2].reshape(5, 4)
            out.append(obs)
            u = np.clip(-(obs @ np.array([-1.0, -1.5, -20.0, -2.0])), -1, 1)
            s = rk4_step(s, u, 0.01)
            if new_api:
                z = kf.step(z, model.read(s, rng))
            else:
                prior = z @ kf.transition.T
                y = model.read(s, rng)
                z = prior + kf.steady_gain[None] * (y - prior[:, :, 0])[:, :, None]
        return np.array(out)

    np.testing.assert_array_equal(run(True), run(False))


def test_start_checks_the_channels():
    kf = MeasurementModel().kalman_filter(0.01)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        kf.start(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2, 3\)"):
        state_estimate(np.zeros((4, 3, 3)))
