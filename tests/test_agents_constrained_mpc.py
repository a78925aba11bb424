"""Constrained Koopman MPC: QP against a reference, constraints kept, Jacobians, contract."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from agents.constrained_mpc import ConstrainedKoopmanMPC, MPCPlan
from agents.koopman_dynamics import KoopmanDynamics
from koopman_models import PQEDMD

DT = 0.01
# A linear plant on [x, v, θ, ω]: the command accelerates the cart and turns the rod towards
# θ = 0 (x+ = F x + G u); a linear basis fits it exactly.
F = np.array(
    [[1, DT, 0, 0], [0, 1 - 0.5 * DT, 0, 0], [0, 0, 1, DT], [0, 0, 2 * DT, 1 - 2 * DT]], float
)
G = np.array([0.0, 4 * DT, 0.0, -25 * DT])


def linear_model() -> PQEDMD:
    rng = np.random.default_rng(0)
    trajs = []
    for _ in range(4):
        x = rng.uniform(-0.5, 0.5, 4)
        u = rng.uniform(-1, 1, 60)
        xs = [x]
        for uk in u:
            xs.append(F @ xs[-1] + G * uk)
        trajs.append((np.array(xs), u[:, None], DT))
    return PQEDMD("legendre", p=2, q=1.0, relift_margin=None).fit(trajs)


@pytest.fixture(scope="module")
def lin() -> PQEDMD:
    return linear_model()


@pytest.fixture(scope="module")
def bilinear() -> PQEDMD:
    from pendulum_env.datasets import as_tuples, collect_excitation_rollouts

    data = as_tuples(collect_excitation_rollouts(3, 150, seed=3))
    return PQEDMD(
        "legendre", p=3, q=1.0, trig=[2], trig_mode="replace", inputs="bilinear",
        predictor="relifted",
    ).fit(data)  # fmt: skip


def test_dynamics_of_a_linear_model_are_the_plant(lin: PQEDMD) -> None:
    f = KoopmanDynamics(lin)
    fx, fu = f.linearization(np.array([0.1, 0.2, 0.3, -0.1]), 0.4)
    np.testing.assert_allclose(fx, F, atol=1e-8)
    np.testing.assert_allclose(fu[:, 0], G, atol=1e-8)


def test_bilinear_dynamics_rollout_and_jacobians(bilinear: PQEDMD) -> None:
    f = KoopmanDynamics(bilinear)
    assert f.bilinear and f.replace
    rng = np.random.default_rng(1)
    x0, u = np.array([0.05, 0.1, np.pi - 0.4, 1.0]), rng.uniform(-1, 1, 40)
    xs = f.rollout(x0, u)
    np.testing.assert_allclose(xs, bilinear.predict(x0, u[:, None], predictor="relifted"),
                               atol=1e-10)  # fmt: skip
    fx, fu = f.jacobians(xs[:-1], u)
    h = 1e-6
    for k in (0, 17, 39):
        for j in range(4):
            d = np.zeros(4)
            d[j] = h
            fd = (f.step(xs[k] + d, u[k]) - f.step(xs[k] - d, u[k])) / (2 * h)
            np.testing.assert_allclose(fx[k][:, j], fd, atol=1e-6)
        fdu = (f.step(xs[k], u[k] + h) - f.step(xs[k], u[k] - h)) / (2 * h)
        np.testing.assert_allclose(fu[k], fdu, atol=1e-6)


def test_terminal_cost_is_the_plant_lqr(lin: PQEDMD) -> None:
    mpc = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=10, block=2)
    q = np.diag(mpc.q)
    p = scipy.linalg.solve_discrete_are(F, G[:, None], q, np.array([[mpc.r]]))
    assert mpc.terminal_is_lqr
    np.testing.assert_allclose(mpc.terminal, p, rtol=1e-6)


def _reference_solution(problem: dict, n_blocks: int) -> np.ndarray:
    """The same QP by scipy's trust-constr (dense), without the slack (zero when feasible)."""
    nb = n_blocks
    hess, grad, a = problem["hess"][:nb, :nb], problem["grad"][:nb], problem["a"][nb + 1 :, :nb]
    lo, hi = problem["lower"][nb + 1 :], problem["upper"][nb + 1 :]
    res = scipy.optimize.minimize(
        lambda z: 0.5 * z @ hess @ z + grad @ z, np.zeros(nb), jac=lambda z: hess @ z + grad,
        hess=lambda z: hess, method="trust-constr",
        bounds=scipy.optimize.Bounds(-np.ones(nb), np.ones(nb)),
        constraints=[scipy.optimize.LinearConstraint(a, lo, hi)],
        options={"gtol": 1e-10, "xtol": 1e-12, "maxiter": 5000},
    )  # fmt: skip
    return res.x


@pytest.mark.parametrize("x0", [[0.0, 0.0, 0.6, 0.0], [0.3, 0.5, -0.4, 0.2]])
def test_qp_solution_equals_a_dense_reference(lin: PQEDMD, x0: list[float]) -> None:
    mpc = ConstrainedKoopmanMPC(
        lin, track_limit=0.5, horizon=12, block=3, max_iter=20000, tolerance=1e-7
    )
    _, problem = mpc.qp(np.array(x0), np.zeros(12))
    plan = MPCPlan(12)
    mpc.solve(problem, plan)
    nb = mpc.n_blocks
    z_ref = _reference_solution(problem, nb)
    assert plan.x[nb] < 1e-6  # feasible: no slack
    np.testing.assert_allclose(plan.x[:nb], z_ref, atol=2e-3)


def _closed_loop(mpc: ConstrainedKoopmanMPC, x0: np.ndarray, steps: int) -> np.ndarray:
    xs, plan = [x0], None
    for k in range(steps):
        u, plan = mpc.predict(xs[-1], plan, episode_start=np.array([k == 0]))
        xs.append(F @ xs[-1] + G * float(u[0]))
    return np.array(xs)


def test_constraints_hold_where_the_unconstrained_optimum_violates_them(lin: PQEDMD) -> None:
    # Turning the rod from θ = 1 rad to 0 needs a long push, which drives the cart far.
    x0 = np.array([0.0, 0.0, 1.0, 0.0])
    free = ConstrainedKoopmanMPC(lin, track_limit=100.0, margin=0.0, horizon=60, block=5)
    kept = ConstrainedKoopmanMPC(lin, track_limit=0.5, margin=0.1, horizon=60, block=5)
    x_free = _closed_loop(free, x0, 300)
    x_kept = _closed_loop(kept, x0, 300)
    assert np.abs(x_free[:, 0]).max() > 0.5  # the unconstrained loop leaves ±0.4 m
    assert np.abs(x_kept[:, 0]).max() <= 0.4 + 5e-3
    assert np.abs(x_kept[-1, 2]) < np.abs(x0[2])  # and still makes progress on the angle


def test_predict_contract(bilinear: PQEDMD) -> None:
    mpc = ConstrainedKoopmanMPC(bilinear, track_limit=0.5, horizon=40, block=5)
    a, state = mpc.predict(np.array([0.0, 0.0, np.pi, 0.0]))
    assert a.shape == (1,) and a.dtype == np.float32 and -1 <= a[0] <= 1
    assert isinstance(state, list) and isinstance(state[0], MPCPlan)
    batch, state = mpc.predict(np.tile([0.0, 0.0, np.pi, 0.0], (2, 1)), None)
    assert batch.shape == (2, 1) and len(state) == 2
    with pytest.raises(ValueError):
        mpc.predict(np.zeros(3))
    with pytest.raises(ValueError, match="multiple"):
        ConstrainedKoopmanMPC(bilinear, track_limit=0.5, horizon=41, block=5)


def test_a_new_loop_does_not_depend_on_the_previous_one(lin: PQEDMD) -> None:
    x1, x2 = np.array([0.1, 0.0, 0.5, 0.0]), np.array([-0.2, 0.1, -0.3, 0.4])
    used = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=30, block=5)
    _closed_loop(used, x1, 80)
    fresh = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=30, block=5)
    np.testing.assert_array_equal(_closed_loop(used, x2, 80), _closed_loop(fresh, x2, 80))


def _hanging_model() -> tuple[PQEDMD, np.ndarray, np.ndarray]:
    """A linear plant whose rod oscillates about hanging (θ = π is an exact equilibrium at rest),
    the command turning it; and its exact fit."""
    f = F.copy()
    f[3, 2] = -2 * DT  # restoring towards π: ω+ = ω − 2 dt (θ − π) − 2 dt ω
    off = np.array([0.0, 0.0, np.pi, 0.0])
    rng = np.random.default_rng(2)
    trajs = []
    for _ in range(4):
        xs = [off + rng.uniform(-0.5, 0.5, 4)]
        u = rng.uniform(-1, 1, 60)
        for uk in u:
            xs.append(off + f @ (xs[-1] - off) + G * uk)
        trajs.append((np.array(xs), u[:, None], DT))
    return PQEDMD("legendre", p=2, q=1.0, relift_margin=None).fit(trajs), f, off


def test_start_input_starts_the_swing_from_rest_hanging() -> None:
    model, f, off = _hanging_model()

    def swing(start_input: float) -> float:
        mpc = ConstrainedKoopmanMPC(
            model, track_limit=0.5, horizon=60, block=5, start_input=start_input
        )
        xs, plan = [off.copy()], None
        for k in range(150):
            u, plan = mpc.predict(xs[-1], plan, episode_start=np.array([k == 0]))
            xs.append(off + f @ (xs[-1] - off) + G * float(u[0]))
        return float(np.abs(np.array(xs)[:, 2] - np.pi).max())

    # u = 0 is a stationary plan there (zero gradient, curvature clipped to 0): no swing at all.
    assert swing(0.0) < 1e-6
    assert swing(0.2) > 0.1  # the tilted first linearisation starts the pumping


def test_swingup_options_slow_the_offset_correction(lin: PQEDMD) -> None:
    # The measured states carry noise (as through encoders + Kalman) and the model is exact: the
    # correction can only filter noise into an offset added to every predicted step. The swing-up
    # options' slower gain keeps it smaller; gain 0 keeps it zero.
    from agents.swingup_learning import SWINGUP_MPC_OPTIONS

    def offsets(**kw: object) -> np.ndarray:
        mpc = ConstrainedKoopmanMPC(lin, track_limit=0.5, horizon=30, block=5, **kw)
        rng = np.random.default_rng(0)
        x, plan, seen = np.array([0.0, 0.0, 0.1, 0.0]), None, []
        for k in range(200):
            u, plan = mpc.predict(x + rng.normal(0, 0.01, 4), plan, np.array([k == 0]))
            x = F @ x + G * float(u[0])
            seen.append(plan[0].disturbance.copy())
        return np.abs(np.array(seen)[50:]).max(axis=0)

    default, swing = offsets(), offsets(**SWINGUP_MPC_OPTIONS)
    assert 0 < SWINGUP_MPC_OPTIONS["disturbance_gain"] < 0.1
    assert np.all(swing < 0.6 * default), (swing, default)
    assert not np.any(offsets(disturbance_gain=0.0))
