"""Randomized rigs and the large-swing excitation from hanging sized from a free swing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pendulum_env.dynamics import CartPendulumParams
from pendulum_env.resonant_excitation import (
    SWING_LIMIT,
    SWING_MIN,
    AmplitudeStaircase,
    excitation_signal,
    free_swing_frequency,
    resonant_hanging_log,
)
from pendulum_env.rigs import RIG_RANGES, draw_rig, rig_params


def test_draw_rig_stays_in_its_ranges_and_is_reproducible():
    rigs = [draw_rig(np.random.default_rng(3)) for _ in range(2)]
    assert rigs[0] == rigs[1]
    many = [draw_rig(np.random.default_rng(s)) for s in range(200)]
    for name, (low, high, _) in RIG_RANGES.items():
        vals = np.array([r[name] for r in many])
        assert vals.min() >= low and vals.max() <= high
    friction = np.array([r["cart_friction"] for r in many])
    assert 0.2 < np.mean(friction < 0.1) < 0.5  # log-uniform: about a third almost frictionless
    assert isinstance(rig_params(many[0]), CartPendulumParams)


def test_free_swing_frequency_of_a_sinusoid():
    dt, omega = 0.01, 4.321
    t = np.arange(1000) * dt
    assert free_swing_frequency(math.pi + 0.2 * np.cos(omega * t + 0.3), dt) == pytest.approx(
        omega, rel=1e-4
    )
    with pytest.raises(ValueError, match="upward crossings"):
        free_swing_frequency(np.linspace(0, 1, 100), dt)


@pytest.mark.parametrize("friction", [0.0, 1e3])
def test_free_swing_frequency_of_the_plant_matches_the_small_oscillation_limits(friction):
    # A free cart: ω² = (M + m) g / (M l); a cart held by friction: ω² = g / l (the 0.2 rad
    # swing lowers the frequency by θ0² / 16 = 0.25 % held, 0.7 % with this free, light cart).
    from pendulum_env.dynamics import rk4_step

    p = CartPendulumParams(cart_mass=0.6, pole_mass=0.3, pole_length=0.5, cart_friction=friction)
    s = np.array([0.0, 0.0, math.pi + 0.2, 0.0])
    theta = np.empty(1000)
    for k in range(theta.size):
        theta[k] = s[2]
        s = rk4_step(s, 0.0, 0.01, 20 if friction else 1, p)
    if friction:
        expected = math.sqrt(p.gravity / p.pole_length)
    else:
        total = p.cart_mass + p.pole_mass
        expected = math.sqrt(total * p.gravity / (p.cart_mass * p.pole_length))
    assert free_swing_frequency(theta, 0.01) == pytest.approx(expected, rel=1e-2)


def test_staircase_scales_towards_the_target_within_its_bounds():
    st = AmplitudeStaircase(amplitude=0.2)
    st.update(swing=0.5, kept=True, target=2.0)
    assert st.amplitude == pytest.approx(0.4)  # ×4 wanted, ×2 at most
    st.update(swing=2.5, kept=True, target=2.0)
    assert st.amplitude == pytest.approx(0.32)
    st.update(swing=3.0, kept=False, target=2.0)
    assert st.amplitude == pytest.approx(0.16)
    st.amplitude = 0.9
    st.update(swing=0.1, kept=True, target=2.0)
    assert st.amplitude == 1.0


def test_excitation_ramps_in():
    u = excitation_signal(0.5, 5.0, 1.0, ramp=1.0, steps=300, dt=0.01)
    t = np.arange(300) * 0.01
    np.testing.assert_allclose(u, 0.5 * np.minimum(1, t) * np.sin(5.0 * t + 1.0))


def test_resonant_log_on_a_long_pole_frictionless_rig_swings_large_and_stays_on_the_track():
    params = CartPendulumParams(cart_mass=0.8, pole_mass=0.2, pole_length=0.9, cart_friction=0.02,
                                force_gain=12.0)  # fmt: skip
    rolls, info = resonant_hanging_log(params, 0.6, 4, seed=1)
    assert len(rolls) == 4
    assert info["omega_n"] == pytest.approx(math.sqrt(1.0 * 9.81 / (0.8 * 0.9)), rel=0.02)
    for states, inputs, dt in rolls:
        np.testing.assert_array_equal(states[0], [0.0, 0.0, math.pi, 0.0])
        assert states.shape == (inputs.shape[0] + 1, 4) and dt == 0.01
        swing = np.max(np.abs(states[:, 2] - math.pi))
        assert SWING_MIN <= swing <= SWING_LIMIT
        assert np.max(np.abs(states[:, 0])) <= 0.6
        assert np.max(np.abs(inputs)) <= 1.0
