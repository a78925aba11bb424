"""Physics: parameters, equations of motion, RK4 accuracy, energy, linearization, signs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pendulum_env.dynamics import (
    CartPendulumParams,
    derivatives,
    energy,
    linearize_upright,
    rk4_step,
    wrap_angle,
)
from pendulum_env.env import DEFAULT_SUBSTEPS

DT = 0.01
P = CartPendulumParams()
FRICTIONLESS = CartPendulumParams(cart_friction=0.0)


def rollout(s0, inputs, params, substeps=DEFAULT_SUBSTEPS, dt=DT):
    """States (T+1, ..., 4) from batched starts under inputs (T, ...) held over each dt."""
    s = np.asarray(s0, dtype=float)
    out = [s]
    for u in inputs:
        s = rk4_step(s, u, dt, substeps, params)
        out.append(s)
    return np.array(out)


# --- parameters ----------------------------------------------------------------------------


def test_params_defaults_are_table_1():
    assert P.as_dict() == {
        "cart_mass": 1.12,
        "pole_mass": 0.0905,
        "gravity": 9.81,
        "pole_length": 0.365,
        "cart_friction": 6.65,
        "force_gain": 7.5,
    }
    with pytest.raises(AttributeError):
        P.cart_mass = 2.0  # frozen


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cart_mass": 0.0}, "cart_mass must be > 0"),
        ({"pole_mass": -1.0}, "pole_mass must be > 0"),
        ({"pole_length": 0.0}, "pole_length must be > 0"),
        ({"cart_friction": -0.1}, "cart_friction must be >= 0"),
        ({"gravity": float("nan")}, "gravity must be finite"),
        ({"force_gain": float("inf")}, "force_gain must be finite"),
        ({"cart_mass": "heavy"}, "cart_mass must be a real number"),
    ],
)
def test_params_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CartPendulumParams(**kwargs)


# --- equations of motion ---------------------------------------------------------------------


def test_derivatives_satisfy_the_lagrangian_equations():
    """Residuals of DESIGN.md's two implicit equations vanish for random states and inputs."""
    rng = np.random.default_rng(0)
    s = rng.uniform(-3, 3, size=(50, 4))
    u = rng.uniform(-1, 1, size=50)
    d = derivatives(s, u, P)
    M, m, g, l = P.cart_mass, P.pole_mass, P.gravity, P.pole_length
    v, th, w = s[:, 1], s[:, 2], s[:, 3]
    vd, wd = d[:, 1], d[:, 3]
    force = P.force_gain * u - P.cart_friction * v
    r1 = (M + m) * vd + m * l * wd * np.cos(th) - m * l * w**2 * np.sin(th) - force
    r2 = l * wd + vd * np.cos(th) - g * np.sin(th)
    np.testing.assert_allclose(r1, 0.0, atol=1e-12)
    np.testing.assert_allclose(r2, 0.0, atol=1e-12)
    np.testing.assert_array_equal(d[:, 0], v)
    np.testing.assert_array_equal(d[:, 2], w)


def test_derivatives_and_rk4_are_batched():
    rng = np.random.default_rng(1)
    s = rng.uniform(-1, 1, size=(2, 3, 4))
    u = rng.uniform(-1, 1, size=(2, 3))
    d = derivatives(s, u, P)
    assert d.shape == (2, 3, 4)
    np.testing.assert_array_equal(derivatives(s, u[..., None], P), d)
    np.testing.assert_allclose(derivatives(s[1, 2], u[1, 2], P), d[1, 2], rtol=1e-15)
    nxt = rk4_step(s, u, DT, 2, P)
    assert nxt.shape == (2, 3, 4)
    np.testing.assert_allclose(rk4_step(s[0, 1], u[0, 1], DT, 2, P), nxt[0, 1], rtol=1e-14)
    # A scalar input broadcasts over the batch.
    assert rk4_step(s, 0.3, DT, 1, P).shape == (2, 3, 4)


def test_shape_and_timing_errors():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\)"):
        derivatives(np.zeros(3), 0.0, P)
    with pytest.raises(ValueError, match="does not match state batch shape"):
        rk4_step(np.zeros((3, 4)), np.zeros(2), DT, 1, P)
    with pytest.raises(ValueError, match="dt must be"):
        rk4_step(np.zeros(4), 0.0, 0.0, 1, P)
    with pytest.raises(ValueError, match="substeps must be"):
        rk4_step(np.zeros(4), 0.0, DT, 0, P)


def test_pushing_the_cart_to_plus_x_tips_an_upright_rod_to_minus_theta():
    s = rollout(np.zeros(4), np.ones(10), P)
    assert s[-1, 0] > 0 and s[-1, 1] > 0  # the cart moves towards +x
    assert s[-1, 2] < 0 and s[-1, 3] < 0  # the rod falls towards −θ
    # and gravity alone topples a rod leaning to +θ further to +θ
    assert rollout([0, 0, 0.01, 0], np.zeros(10), P)[-1, 2] > 0.01


def test_wrap_angle():
    th = np.array([0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 7.0, -7.0])
    expected = np.array(
        [0.0, math.pi, math.pi, math.pi, math.pi, 0.0, 7 - 2 * math.pi, 2 * math.pi - 7]
    )
    np.testing.assert_allclose(wrap_angle(th), expected, atol=1e-12)
    many = np.random.default_rng(2).uniform(-100, 100, 10_000)
    w = wrap_angle(many)
    assert np.all((w > -math.pi) & (w <= math.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(many), atol=1e-12)
    assert isinstance(wrap_angle(-math.pi), float) and wrap_angle(-math.pi) == math.pi
    assert wrap_angle(7.0) == pytest.approx(7 - 2 * math.pi)
    assert math.isnan(wrap_angle(float("inf")))


# --- integrator accuracy -------------------------------------------------------------------


def reference_rollout(s0, inputs, params, dt=DT):
    """solve_ivp (DOP853, rtol = atol = 1e-12) interval by interval, the input held (ZOH)."""
    s0 = np.asarray(s0, dtype=float)
    n = s0.shape[0]
    s = s0.ravel()
    out = [s0]
    for u in inputs:

        def rhs(t, y, u=u):
            return derivatives(y.reshape(n, 4), u, params).ravel()

        s = solve_ivp(rhs, (0.0, dt), s, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        out.append(s.reshape(n, 4))
    return np.array(out)


def test_default_substeps_match_solve_ivp_under_sinusoidal_input():
    """5 s from hanging under u = A sin(ω t + φ), ZOH; per-state error / max |state| < 1e-6.

    The first case is the worst of a grid over the paper's ranges for substeps=1 (7.9e-7).
    """
    t = np.arange(500) * DT
    cases = [(0.3, math.pi, 2.0), (1.0, 3 * math.pi, 0.3), (0.7, 2 * math.pi, 4.0)]
    inputs = np.stack([a * np.sin(om * t + ph) for a, om, ph in cases], axis=1)  # (T, 3)
    s0 = np.tile([0.0, 0.0, math.pi, 0.0], (3, 1))
    ref = reference_rollout(s0, inputs, P)
    sim = rollout(s0, inputs, P)
    scale = np.abs(ref).max(axis=0)  # (3, 4): per case and state
    rel = np.abs(sim - ref).max(axis=0) / scale
    assert np.all(scale > 1e-2)  # every state moves, so the relative error is meaningful
    assert rel.max() < 1e-6, rel


def test_rk4_is_fourth_order():
    """Halving the sub-step cuts the error after 1 s by about 2⁴ = 16."""
    s0 = np.array([0.0, 0.3, 2.0, 1.0])
    u = 0.7 * np.sin(np.arange(100) * DT * 5)
    ref = rollout(s0, u, P, substeps=64)[-1]
    e1 = np.abs(rollout(s0, u, P, substeps=1)[-1] - ref).max()
    e2 = np.abs(rollout(s0, u, P, substeps=2)[-1] - ref).max()
    assert 12 < e1 / e2 < 20


def test_energy_conserved_without_friction_and_input():
    """Relative drift < 1e-6 over 10 s: rotations over the top and a small swing."""
    starts = np.array(
        [
            [0.0, 0.0, math.pi, 13.0],  # over the top, ~1.6 turns per second
            [0.0, 0.0, math.pi, 11.0],  # over the top, just
            [0.0, 0.0, 0.3, 0.0],  # from near upright down and up to the other side
            [0.0, 0.0, math.pi - 0.1, 0.0],  # small swing around hanging
        ]
    )
    s = rollout(starts, np.zeros((1000, len(starts))), FRICTIONLESS)
    assert s[-1, 0, 2] - s[0, 0, 2] > 20 * math.pi and s[-1, 1, 2] - s[0, 1, 2] > 10 * math.pi
    assert np.abs(s[:, 3, 2] - math.pi).max() < 0.11  # the small one stays small
    e = energy(s, FRICTIONLESS)  # (T+1, 4)
    drift = np.abs(e - e[0]).max(axis=0) / np.abs(e[0])
    assert drift.max() < 1e-6, drift
    # For the small swing, also relative to its swing energy (E − E_min), a much stricter scale.
    e_min = -FRICTIONLESS.pole_mass * FRICTIONLESS.gravity * FRICTIONLESS.pole_length
    assert np.abs(e[:, 3] - e[0, 3]).max() / (e[0, 3] - e_min) < 1e-6


def test_friction_dissipates_energy():
    """dE/dt = −μx v² ≤ 0 with u = 0."""
    s = rollout([0.0, 1.0, 2.0, 3.0], np.zeros(300), P)
    e = energy(s, P)
    assert np.all(np.diff(e) <= 1e-12) and e[-1] < e[0] - 0.1


def test_energy_formula():
    M, m, g, l = P.cart_mass, P.pole_mass, P.gravity, P.pole_length
    assert energy([0.0, 0.0, 0.0, 0.0], P) == pytest.approx(m * g * l)
    assert energy([5.0, 2.0, math.pi, 0.0], P) == pytest.approx(0.5 * (M + m) * 4 - m * g * l)


# --- linearization -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [P, CartPendulumParams(cart_mass=2.0, pole_mass=0.5, pole_length=0.8, cart_friction=0.0)],
)
def test_linearization_equals_jacobian_at_upright(params):
    """Central differences of derivatives() at the upright equal linearize_upright()."""
    A, B = linearize_upright(params)
    assert A.shape == (4, 4) and B.shape == (4, 1)
    h = 1e-6
    x0 = np.zeros(4)
    A_fd = np.empty((4, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        A_fd[:, j] = (derivatives(x0 + e, 0.0, params) - derivatives(x0 - e, 0.0, params)) / (2 * h)
    B_fd = ((derivatives(x0, h, params) - derivatives(x0, -h, params)) / (2 * h))[:, None]
    np.testing.assert_allclose(A, A_fd, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-7)
    # The upright is an equilibrium with one unstable mode.
    np.testing.assert_allclose(derivatives(x0, 0.0, params), 0.0, atol=1e-15)
    assert (np.linalg.eigvals(A).real > 1e-9).sum() == 1


def test_the_mirror_symmetry_holds_for_the_equations_of_motion():
    """MIRROR_SYMMETRY (the prior of PQEDMD(symmetry=)): f(S s, R u) = S f(s, u) for random
    states and inputs, to rounding; a state sign left out breaks it."""
    from pendulum_env.constants import MIRROR_SYMMETRY

    rng = np.random.default_rng(5)
    s = rng.uniform([-0.4, -2, -np.pi, -8], [0.4, 2, np.pi, 8], (64, 4))
    u = rng.uniform(-1, 1, 64)
    S, R = np.asarray(MIRROR_SYMMETRY[0]), MIRROR_SYMMETRY[1][0]
    step = rk4_step(s, u, 0.01, substeps=4)
    np.testing.assert_allclose(rk4_step(s * S, R * u, 0.01, substeps=4), step * S, atol=1e-12)
    wrong = np.array([1.0, -1.0, -1.0, -1.0])  # x kept: not a symmetry (x⁺ = x + v dt)
    assert np.abs(rk4_step(s * wrong, R * u, 0.01) - rk4_step(s, u, 0.01) * wrong).max() > 1e-3
