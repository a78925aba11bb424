"""Recovery from rest: verdicts on controllers known to succeed or fail, refusals, determinism."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pendulum_env  # noqa: F401  (registers the ids)
from agents.lqr import LinearizedLQR
from agents.rest_recovery import default_recovery_angles, recovery_sweep
from agents.swingup import EnergySwingUp
from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator

SWINGUP = "pendulum_env/CartPendulumSwingUp-v0"
SHORT = {"time_limit": 2.0, "hold_time": 1.0}


class ZeroInput:
    """A memoryless policy that never pushes."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(1, dtype=np.float32), state


def _env(steps: int = 2000):
    return gym.make(SWINGUP, max_episode_steps=steps)


def test_default_angles_cover_the_turn_and_the_small_starts():
    th = default_recovery_angles()
    assert th.size == 30 and np.all(np.diff(th) > 0)
    assert th[0] == pytest.approx(-np.pi) and th[-1] < np.pi
    for small in (0.1, 0.27, 0.5):
        assert np.any(np.isclose(th, small)) and np.any(np.isclose(th, -small))


def test_zero_input_holds_only_the_exact_upright():
    res = recovery_sweep(ZeroInput(), _env(), [0.0, 0.1, 1.0, np.pi], **SHORT)
    assert res.success.tolist() == [True, False, False, False]
    assert res.reasons[1:] == ["unsettled"] * 3
    assert res.time_to_catch[0] == pytest.approx(0.01)  # held from the first state
    assert np.isnan(res.time_to_catch[1:]).all()
    assert res.steps[0] == 100 and (res.steps[1:] == 200).all()  # stopped at the hold / limit
    assert res.max_abs_x[0] == 0.0 and np.all(res.max_abs_x[1:] > 0)  # the falling rod pushes


def test_lqr_catches_small_starts_and_loses_large_ones():
    starts = [-0.1, 0.15, 0.6, 2.0]
    res = recovery_sweep(LinearizedLQR(), _env(), starts, time_limit=4.0, hold_time=2.0)
    assert res.success.tolist() == [True, True, False, False]
    assert res.time_to_catch[0] == pytest.approx(0.01)  # inside the band from the start
    assert res.reasons[2] in {"track", "unsettled"} and res.reasons[3] in {"track", "unsettled"}
    rows = res.rows()
    assert rows[0]["success"] and rows[2]["time_to_catch"] is None


def test_energy_swingup_recovers_from_hanging_and_loses_the_cart_from_the_side():
    # The energy pump pushes hard from a start with the rod below the horizontal and energy to
    # spare: the cart leaves the track (measured: ±1.83 to ±2.36 rad fail, the rest succeed).
    res = recovery_sweep(EnergySwingUp(), _env(), [np.pi, 1.0, -0.27, 2.1, -2.1], time_limit=15.0)
    assert res.success.tolist() == [True, True, True, False, False]
    assert res.reasons[3:] == ["track", "track"] and np.all(res.max_abs_x[3:] > 0.5)
    assert 1.0 < res.time_to_catch[0] < 10.0  # the pumping takes a few swings
    assert np.all(res.max_abs_x[:3] <= 0.5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"thetas": []}, "non-empty 1-D"),
        ({"thetas": [0.1, np.nan]}, "finite angles"),
        ({"thetas": [[0.1, 0.2]]}, "non-empty 1-D"),
        ({"thetas": [0.1], "x0": 0.6}, "inside the track"),
        ({"thetas": [0.1], "time_limit": 0.0}, "time_limit must be finite and > 0"),
        ({"thetas": [0.1], "hold_time": 5.0, "time_limit": 2.0}, "exceeds time_limit"),
        ({"thetas": [0.1], "hold_angle": -0.2}, "hold_angle must be finite and > 0"),
    ],
)
def test_bad_input_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        recovery_sweep(ZeroInput(), _env(), **kwargs)


def test_an_env_that_truncates_before_the_time_limit_is_refused():
    with pytest.raises(ValueError, match="max_episode_steps"):
        recovery_sweep(ZeroInput(), gym.make(SWINGUP), [0.1], time_limit=20.0)  # 10 s limit


def test_an_env_whose_time_limit_is_the_sweeps_runs_to_the_end():
    res = recovery_sweep(ZeroInput(), _env(200), [0.1], **SHORT)  # 200 steps = 2 s exactly
    assert res.steps.tolist() == [200] and res.reasons == ["unsettled"]


def test_results_are_deterministic_per_seed_through_the_encoders():
    def sweep(seed):
        env = KalmanVelocityEstimator(EncoderNoise(_env()))
        return recovery_sweep(LinearizedLQR(), env, [0.05, -0.15], seed=seed, **SHORT)

    a, b, c = sweep(3), sweep(3), sweep(4)
    assert a.success.all() and a.rows() == b.rows()
    assert not np.array_equal(a.max_abs_x, c.max_abs_x)  # other encoder noise, other run


@pytest.mark.slow
def test_the_learned_controller_recovers_from_hanging_the_side_and_near_upright():
    # The loop's final controller (data only, one basis) from the exact hanging rest, from the
    # side, and from near the upright: beyond the LQR's 0.27 rad from rest and inside it.
    from agents.swingup_learning import learn_swingup

    res = learn_swingup(
        gym.make(SWINGUP), max_real_steps=5000, seed=0, grid_p=(3,), grid_alpha=(1e-4,)
    )
    assert res.success
    starts = [np.pi, -2.0, 0.5, -0.1]
    rec = recovery_sweep(res.controller, _env(), starts, time_limit=10.0, hold_time=3.0)
    assert rec.success.tolist() == [True] * 4, rec.rows()
    assert rec.time_to_catch[0] > 1.0  # from hanging it swings up first
    assert np.all(rec.max_abs_x <= res.track_limit - res.controller.margin + 0.02)
