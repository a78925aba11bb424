"""The p-q-EDMD estimator (koopman_models.pq_edmd.PQEDMD)."""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest
from _map_data import random_input_rollouts

from koopman_models.data import Trajectory
from koopman_models.pq_edmd import PQEDMD, NotFittedError, independent_columns
from pendulum_env.dynamics import rk4_step

FAMILIES = [
    ("hermite", None),
    ("legendre", None),
    ("laguerre", None),
    ("chebyshev_t", None),
    ("chebyshev_u", None),
    ("gegenbauer", {"alpha": 1.5}),
    ("jacobi", {"a": 5, "b": 3}),
]


# ---------------------------------------------------------------------------------------------
# systems
# ---------------------------------------------------------------------------------------------

F_LIN = np.array([[0.95, 0.1], [-0.2, 0.9]])
G_LIN = np.array([[0.0], [0.5]])


def linear_data(n_traj: int = 3, T: int = 40, seed: int = 0) -> list[Trajectory]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_traj):
        u = rng.uniform(-1, 1, (T, 1))
        x = np.empty((T + 1, 2))
        x[0] = rng.uniform(-1, 1, 2)
        for k in range(T):
            x[k + 1] = F_LIN @ x[k] + G_LIN @ u[k]
        out.append(Trajectory(x, u, 0.1))
    return out


LAM, MU, CC, BB = 0.9, 0.7, 0.5, 0.3


def invariant_step(x: np.ndarray, u: float) -> np.ndarray:
    """x1+ = λ x1, x2+ = μ x2 + c x1² + b u: span{1, x1, x2, x1²} is invariant (u linear)."""
    return np.array([LAM * x[0], MU * x[1] + CC * x[0] ** 2 + BB * u])


def invariant_data(n_traj: int = 4, T: int = 30, seed: int = 1) -> list[Trajectory]:
    return random_input_rollouts(invariant_step, 2, n_traj, T, seed)


def pendulum_data(n_traj: int = 3, T: int = 220, seed: int = 0) -> list[Trajectory]:
    """Excited cart-pendulum rollouts from hanging at rest (the project's RK4, 2 sub-steps)."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    out = []
    for _ in range(n_traj):
        amp, w, ph = rng.uniform(0.1, 1.0), rng.uniform(np.pi, 3 * np.pi), rng.uniform(0, 2 * np.pi)
        u = amp * np.sin(w * np.arange(T) * dt + ph)
        s = np.zeros((T + 1, 4))
        s[0] = [0.0, 0.0, np.pi, 0.0]
        for k in range(T):
            s[k + 1] = rk4_step(s[k], u[k], dt, 2)
        out.append(Trajectory(s, u, dt))
    return out


@pytest.fixture(scope="module")
def pend() -> list[Trajectory]:
    return pendulum_data()


# ---------------------------------------------------------------------------------------------
# exactness
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("family,params", FAMILIES)
def test_linear_system_recovered_exactly(family, params):
    """x+ = F x + G u: the basis {1, π1(t1), π1(t2)} contains the state, so the state part of
    the lifted model is exact: C B = G and C A (∂Ψ/∂x) = F to 1e-10, and rollouts match."""
    data = linear_data()
    model = PQEDMD(family, p=2, q=1.0, family_params=params).fit(data)
    assert model.n_observables_ == 3 and model.recovery_ == "analytic"
    jac = model.lift_jacobian(np.zeros(2))  # constant: the basis is affine in x
    np.testing.assert_allclose(model.C @ model.A @ jac, F_LIN, atol=1e-10)
    np.testing.assert_allclose(model.C @ model.B, G_LIN, atol=1e-10)
    test = linear_data(1, T=100, seed=9)[0]
    pred = model.predict(test.states[0], test.inputs)
    np.testing.assert_allclose(pred, test.states, atol=1e-10)


def test_invariant_polynomial_subspace_predicted_over_100_steps():
    """p = 3, q = 0.5 on n = 2 gives {1, x1, x2, x1², x2²}, containing the invariant span
    {1, x1, x2, x1²}: 100-step open-loop predictions from new data are exact to 1e-9."""
    model = PQEDMD("legendre", p=3, q=0.5).fit(invariant_data())
    rows = {tuple(r) for r in model.indices_.tolist()}
    assert {(0, 0), (1, 0), (0, 1), (2, 0)} <= rows
    rng = np.random.default_rng(5)
    x = np.empty((101, 2))
    x[0] = [0.8, -0.6]
    u = rng.uniform(-1, 1, 100)
    for k in range(100):
        x[k + 1] = invariant_step(x[k], u[k])
    pred = model.predict(x[0], u)
    assert pred.shape == (101, 2)
    np.testing.assert_allclose(pred, x, atol=1e-9, rtol=0)


def test_invariant_subspace_every_family():
    for family, params in FAMILIES:
        model = PQEDMD(family, p=3, q=0.5, family_params=params).fit(invariant_data())
        t = invariant_data(1, T=100, seed=11)[0]
        np.testing.assert_allclose(model.predict(t.states[0], t.inputs), t.states, atol=1e-9)


@pytest.mark.parametrize("scaling", ["domain", "standard", "none"])
@pytest.mark.parametrize("family,params", FAMILIES)
def test_C_recovers_state_exactly_every_family(family, params, scaling, pend):
    model = PQEDMD(family, p=3, q=0.9, family_params=params, scaling=scaling, trig=[2])
    model.fit(pend[:2])
    assert model.recovery_ == "analytic"
    x = np.concatenate([t.states for t in pend])
    err = np.abs(model.lift(x) @ model.C.T - x)
    assert err.max() <= 1e-10 * max(1.0, np.abs(x).max())


def test_projection_fallback_without_order_one():
    # p = 1 p-q set: the constant only, so eq. (8) projection (the mean state) is used.
    data = linear_data()
    model = PQEDMD("legendre", p=1, q=1.0).fit(data)
    assert model.recovery_ == "projection" and model.n_observables_ == 1
    x = np.concatenate([t.states for t in data])
    np.testing.assert_allclose(model.C[:, 0] * model.lift(x[:1])[0, 0], x.mean(axis=0))


def test_custom_indices_without_order_one_use_projection():
    data = invariant_data()
    model = PQEDMD("hermite", indices=[[0, 0], [1, 0], [2, 0], [0, 2]]).fit(data)
    assert model.recovery_ == "projection"
    assert model.C.shape == (2, 4)


# ---------------------------------------------------------------------------------------------
# dependent observables (trig)
# ---------------------------------------------------------------------------------------------


def test_dependent_trig_columns_dropped_without_warnings(pend):
    """cos² + sin² = 1 makes the trig basis exactly dependent: the fit drops the dependent
    columns (reported), keeps constant and order-one, emits no warning, and predicts as well as
    a model fitted directly on the independent subset."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = PQEDMD("legendre", p=4, q=0.7, trig=[2]).fit(pend)
        score = model.score(pend)
    assert model.n_observables_initial_ == 64  # the paper's 65 minus the input
    dep = model.dropped_["dependent"]
    assert dep.shape[0] > 0 and dep.shape[1] == 6
    assert model.n_observables_ == 64 - dep.shape[0]
    kept = {tuple(r) for r in model.indices_.tolist()}
    assert (0,) * 6 in kept
    assert all(tuple(np.eye(6, dtype=int)[j]) in kept for j in range(6))
    # A model fitted directly on the independent subset (nothing to drop there).
    sub = PQEDMD("legendre", indices=model.indices_, trig=[2], dependency_tol=0.0).fit(pend)
    assert sub.n_observables_ == model.n_observables_ and not sub.dropped_["dependent"].size
    np.testing.assert_array_equal(sub.C, model.C)
    np.testing.assert_allclose(sub.B, model.B, rtol=0, atol=1e-9 * np.abs(model.B).max())
    # Same one-step fit quality on the data ...
    x = np.concatenate([t.states[:-1] for t in pend])
    y = np.concatenate([t.states[1:] for t in pend])
    u = np.concatenate([t.inputs for t in pend])

    def one_step(mdl):
        return np.linalg.norm(mdl.lift(y) - mdl.lift(x) @ mdl.A.T - u @ mdl.B.T)

    assert one_step(model) == pytest.approx(one_step(sub), rel=1e-6)
    # ... and the same open-loop accuracy on an unseen rollout (the plain fit has spurious
    # unstable modes, which amplify rounding differences: compare on a short horizon).
    test = pendulum_data(1, 25, seed=3)[0]
    err_model = np.abs(model.predict(test.states[0], test.inputs) - test.states).mean()
    err_sub = np.abs(sub.predict(test.states[0], test.inputs) - test.states).mean()
    assert score["finite"] and score["n_samples"] == 663
    assert err_model < 1e-3 and abs(err_model - err_sub) <= 0.02 * err_sub


def test_dropped_columns_are_in_the_span(pend):
    model = PQEDMD("chebyshev_t", p=3, q=1.0, trig=[2]).fit(pend)
    assert model.dropped_["dependent"].shape[0] > 0
    from koopman_models.bases.basis import PolynomialBasis

    x = np.concatenate([t.states for t in pend])
    t = model.scaling_.transform(model.embedding_.transform(x))
    psi_kept = model.lift(x)
    psi_drop = PolynomialBasis(model.family_, model.dropped_["dependent"])(t)
    coef, *_ = np.linalg.lstsq(psi_kept, psi_drop, rcond=None)
    resid = np.linalg.norm(psi_kept @ coef - psi_drop, axis=0) / np.linalg.norm(psi_drop, axis=0)
    assert resid.max() < 1e-9


def test_independent_columns_kernel():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 4))
    psi = np.column_stack([np.ones(50), a, a[:, 0] + 2 * a[:, 1], a[:, 2] * 3])
    protected = np.array([True, True, True, False, False, False, False])
    keep, info = independent_columns(psi, protected, 1e-10)
    assert keep[:3].all() and info["protected_rank"] == 3
    # Column 5 = col1 + 2 col2 lies in the protected span; 6 = 3 col3: one of 3, 6 survives.
    assert keep.sum() == 5 and not keep[5]
    assert keep[4] and (keep[3] != keep[6])
    assert info["residuals"][5] < 1e-12


# ---------------------------------------------------------------------------------------------
# pruning, stability, replace mode, embeddings
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["robust", "paper"])
def test_pruning_drops_and_refits(variant, pend):
    model = PQEDMD("legendre", p=3, q=1.0, prune=variant).fit(pend)
    sizes = model.basis_size_
    assert sizes["initial"] == model.n_observables_initial_ == 15
    assert sizes["final"] == model.n_observables_ == model.A.shape[0]
    assert sizes["independent"] - sizes["final"] == model.dropped_["pruned"].shape[0]
    # Constant and order-one elements always stay.
    rows = {tuple(r) for r in model.indices_.tolist()}
    assert (0, 0, 0, 0) in rows and all(tuple(np.eye(4, dtype=int)[j]) in rows for j in range(4))
    assert model.recovery_ == "analytic"
    assert np.isfinite(model.score(pend)["mean_abs"])


def test_replace_mode_recovers_angle_through_atan2(pend):
    model = PQEDMD("legendre", p=2, q=1.0, trig=[2], trig_mode="replace").fit(pend)
    assert model.C.shape == (5, model.n_observables_)  # x, v, ω, cos θ, sin θ
    assert model.replaces_angles_
    x0 = pend[0].states[0]
    pred = model.predict(x0, pend[0].inputs)
    np.testing.assert_allclose(pred[0], x0, atol=1e-10)  # θ on the branch of x0 (θ0 = π)
    assert np.all(np.abs(np.diff(pred[:, 2])) < 1.0)  # unwrapped in time
    score = model.score(pend)
    assert score["finite"] and score["mean_abs"] < 0.1


def test_function_embedding(pend):
    model = PQEDMD("hermite", p=2, q=1.0, functions={"tanh_v": (1, "tanh")}).fit(pend)
    assert model.n_embedded_ == 5 and model.C.shape == (4, model.n_observables_)


def test_eigenvalues_without_constant_mode():
    model = PQEDMD("legendre", p=2, q=1.0).fit(linear_data())
    lam = np.sort_complex(model.eigenvalues())
    np.testing.assert_allclose(lam, np.sort_complex(np.linalg.eigvals(F_LIN)), atol=1e-10)
    assert model.spectral_radius() == pytest.approx(np.abs(np.linalg.eigvals(F_LIN)).max())


def test_tikhonov_shrinks_and_pins_constant_row():
    data = invariant_data()
    m0 = PQEDMD("legendre", p=3, q=1.0).fit(data)
    m1 = PQEDMD("legendre", p=3, q=1.0, alpha=1.0).fit(data)
    assert np.linalg.norm(m1.A[1:]) < np.linalg.norm(m0.A[1:])
    c = m1.constant_index_
    np.testing.assert_array_equal(m1.A[c], np.eye(m1.A.shape[0])[c])
    assert not m1.B[c].any()


# ---------------------------------------------------------------------------------------------
# predict, lift, state space
# ---------------------------------------------------------------------------------------------


def test_batched_predict_equals_single(pend):
    model = PQEDMD("chebyshev_t", p=3, q=0.5).fit(pend)
    rng = np.random.default_rng(0)
    x0 = np.stack([t.states[0] + rng.normal(0, 0.1, 4) for t in pend])
    u = np.stack([t.inputs[:150] for t in pend])
    batch = model.predict(x0, u)
    assert batch.shape == (3, 151, 4)
    for i in range(3):
        single = model.predict(x0[i], u[i])
        np.testing.assert_allclose(batch[i], single, rtol=1e-10, atol=1e-10)
    # (B, T) inputs accepted for r = 1, and T = 0 gives x̂_0 only.
    np.testing.assert_array_equal(model.predict(x0, u[..., 0]), batch)
    assert model.predict(x0[0], np.zeros((0, 1))).shape == (1, 4)


@pytest.mark.parametrize("mode", ["append", "replace"])
def test_lift_jacobian_vs_finite_differences(mode, pend):
    model = PQEDMD("jacobi", p=3, q=1.0, trig=[2], trig_mode=mode).fit(pend)
    x = np.array([[0.05, -0.2, 2.9, 1.0], [-0.1, 0.3, 3.4, -2.0]])
    jac = model.lift_jacobian(x)
    assert jac.shape == (2, model.n_observables_, 4)
    h = 1e-6
    fd = np.stack(
        [(model.lift(x + h * e) - model.lift(x - h * e)) / (2 * h) for e in np.eye(4)], axis=-1
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * np.abs(jac).max())


def test_to_statespace_forced_response_equals_predict(pend):
    model = PQEDMD("legendre", p=3, q=1.0, trig=[2]).fit(pend)
    sys = model.to_statespace()
    assert isinstance(sys, control.StateSpace) and sys.dt == pytest.approx(0.01)
    assert sys.nstates == model.n_observables_ and sys.ninputs == 1 and sys.noutputs == 4
    traj = pend[1]
    T = 120
    resp = control.forced_response(
        sys,
        T=np.arange(T + 1) * sys.dt,
        U=np.append(traj.inputs[:T, 0], 0.0),
        X0=model.lift(traj.states[0]),
    )
    pred = model.predict(traj.states[0], traj.inputs[:T])
    np.testing.assert_allclose(resp.outputs.T, pred, rtol=1e-9, atol=1e-9)


def test_score_reports_paper_errors(pend):
    model = PQEDMD("legendre", p=3, q=1.0).fit(pend)
    s = model.score(pend[:2])
    preds = [model.predict(t.states[0], t.inputs) for t in pend[:2]]
    diff = np.abs(np.concatenate([t.states for t in pend[:2]]) - np.concatenate(preds))
    assert s["mean_abs"] == pytest.approx(diff.mean())
    assert s["max_abs"] == pytest.approx(diff.max())
    np.testing.assert_allclose(s["per_state_mean"], diff.mean(axis=0))
    assert s["n_samples"] == sum(len(t) for t in pend[:2])
    assert len(s["per_trajectory"]) == 2


def test_divergence_is_returned_and_flagged_not_raised():
    model = PQEDMD("legendre", p=2, q=1.0).fit(linear_data())
    model.A_ = model.A_ * 50.0  # an exploding model
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pred = model.predict(np.array([0.5, 0.5]), np.zeros((400, 1)))
        s = model.score(linear_data(1, 400, seed=4))
    assert not np.isfinite(pred).all()
    assert not s["finite"] and s["max_abs"] == np.inf


def test_attributes_and_params():
    data = linear_data()
    model = PQEDMD("hermite", p=2, q=0.8, alpha=0.0)
    assert not hasattr(model, "A_")
    params = model.get_params()
    assert params["family"] == "hermite" and params["q"] == 0.8 and "max_observables" in params
    model.fit(data)
    for name in (
        "A_",
        "B_",
        "C_",
        "indices_",
        "n_observables_initial_",
        "n_observables_",
        "basis_size_",
        "n_states_",
        "n_inputs_",
        "dt_",
        "fit_time_",
        "embedding_",
        "scaling_",
        "basis_",
        "dropped_",
        "recovery_",
    ):
        assert hasattr(model, name), name
    assert (model.n_states_, model.n_inputs_, model.dt_) == (2, 1, 0.1)
    assert model.fit_time_ > 0
    assert model.set_params(q=1.0) is model and model.q == 1.0
    with pytest.raises(ValueError, match="invalid parameter"):
        model.set_params(nope=1)


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def test_not_fitted():
    model = PQEDMD()
    for call in (
        lambda: model.predict(np.zeros(2), np.zeros((3, 1))),
        lambda: model.lift(np.zeros(2)),
        lambda: model.A,
        lambda: model.B,
        lambda: model.N,
        lambda: model.C,
        lambda: model.score(linear_data()),
        lambda: model.to_statespace(),
        lambda: model.eigenvalues(),
        lambda: model.save("x.npz"),
    ):
        with pytest.raises(NotFittedError, match="not fitted"):
            call()


def test_fitted_matrices_are_read_only_views_of_the_fit():
    model = PQEDMD(p=2, q=1.0).fit(linear_data())
    for name in ("A", "B", "N", "C"):
        assert getattr(model, name) is getattr(model, f"{name}_")
        with pytest.raises(AttributeError):
            setattr(model, name, None)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"q": 0.0}, "q must be > 0"),
        ({"q": -1.0}, "q must be > 0"),
        ({"p": 0}, "p must be >= 1"),
        ({"p": 0.5}, "p must be >= 1"),
        ({"family": "bernstein"}, "unknown polynomial family"),
        ({"family": "jacobi", "family_params": {"c": 1}}, "unknown parameter"),
        ({"trig": [2]}, "trig index 2 is outside the state"),
        ({"trig": [-1]}, "outside the state"),
        ({"trig_mode": "swap", "trig": [0]}, "trig_mode"),
        ({"scaling": "minmax"}, "scaling"),
        ({"alpha": -1.0}, "alpha"),
        ({"prune": "yes"}, "prune"),
        ({"dependency_tol": 2.0}, "dependency_tol"),
        ({"p": 2.5, "full_tensor": True}, "integer"),
        ({"indices": [[1, 0], [0, 1]]}, "constant"),
        ({"indices": [[0, 0, 0]]}, "shape"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PQEDMD(**kwargs).fit(linear_data())


def test_bad_data_names_trajectory_and_sample():
    good = linear_data(2)
    s = good[1].states.copy()
    s[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"trajectory 2: non-finite .* sample 7, state column 1"):
        PQEDMD().fit([*good, (s, good[1].inputs, 0.1)])
    with pytest.raises(ValueError, match=r"41 states need 40 inputs, got 39"):
        PQEDMD().fit([(good[0].states, good[0].inputs[:-1], 0.1)])


def test_too_few_samples_says_how_many():
    data = [linear_data(1, T=10)[0]]
    with pytest.raises(ValueError, match=r"10 pairs, need at least d \+ r = 15 \+ 1 = 16"):
        PQEDMD("legendre", p=5, q=1.0).fit(data)


def test_basis_too_large_refused_before_allocation():
    rng = np.random.default_rng(0)
    data = [(rng.normal(size=(30, 12)), rng.normal(size=(29, 1)), 0.1)]
    # Full tensor p = 5 on 12 variables: 6**12 ≈ 2.2e9 observables, never allocated.
    with pytest.raises(ValueError, match=r"has 2176782336 observables, more than max_observables"):
        PQEDMD(p=5, full_tensor=True).fit(data)
    with pytest.raises(ValueError, match=r"p-q basis .* has \d+ observables"):
        PQEDMD(p=8, q=1.0, max_observables=1000).fit(data)


def test_failed_fit_leaves_previous_fit_untouched():
    model = PQEDMD("legendre", p=2).fit(linear_data())
    a_before = model.A_
    s = linear_data(1)[0].states.copy()
    s[3, 0] = np.inf
    with pytest.raises(ValueError):
        model.fit([(s, np.zeros(40), 0.1)])
    model.set_params(q=-1)
    with pytest.raises(ValueError):
        model.fit(linear_data())
    assert model.A_ is a_before and model.n_states_ == 2


def test_nothing_half_fitted_on_error():
    model = PQEDMD("legendre", p=9, q=1.0)
    with pytest.raises(ValueError):
        model.fit(linear_data(1, T=5))
    assert not hasattr(model, "A_") and not hasattr(model, "indices_")


def test_predict_bad_shapes():
    model = PQEDMD("legendre", p=2).fit(linear_data())
    with pytest.raises(ValueError, match=r"x0 must have shape \(\.\.\., 2\)"):
        model.predict(np.zeros(3), np.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"inputs must have shape \(T, 1\)"):
        model.predict(np.zeros(2), np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"inputs must have shape \(4, T, 1\)"):
        model.predict(np.zeros((4, 2)), np.zeros((3, 5, 1)))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(np.array([np.nan, 0.0]), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(np.zeros(2), np.full((5, 1), np.inf))
    with pytest.raises(ValueError, match="has 3 states"):
        model.score([(np.zeros((5, 3)), np.zeros(4), 0.1)])


def test_stabilized_fit_stays_bounded_on_10x_rollout(pend):
    """Trig basis, cart-pendulum data: the plain fit has a spurious unstable mode and its 10×
    longer open-loop rollout explodes; stabilize="clip" (stability.stable_fit) stays bounded."""
    kw = {"family": "legendre", "p": 4, "q": 0.9, "trig": [2]}
    plain = PQEDMD(**kw).fit(pend)
    stable = PQEDMD(**kw, stabilize="clip").fit(pend)
    assert plain.spectral_radius() > 1.05
    assert stable.spectral_radius() <= 1.0 + 1e-9
    assert stable.fit_info_["stability"]["changed"]
    long = pendulum_data(1, 2200, seed=21)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p_plain = plain.predict(long.states[0], long.inputs)
        p_stable = stable.predict(long.states[0], long.inputs)
    span = np.abs(long.states).max()
    assert not np.isfinite(p_plain).all() or np.abs(p_plain).max() > 1e6 * span
    # Bounded (not accurate: 660 training pairs only; the stable fit's accuracy is stability's).
    assert np.isfinite(p_stable).all() and np.abs(p_stable).max() < 100 * span
    # The exact recovery survives stabilisation (C depends on the basis only).
    np.testing.assert_allclose(stable.lift(long.states) @ stable.C.T, long.states, atol=1e-9)


@pytest.mark.parametrize("method", ["schur_clip", "reflect"])
def test_data_free_stabilize(method, pend):
    model = PQEDMD("legendre", p=3, q=0.7, trig=[2], stabilize=method).fit(pend)
    assert model.spectral_radius() <= 1.0 + 1e-9


def test_bad_stabilize_options():
    with pytest.raises(ValueError, match="stabilize must be"):
        PQEDMD(stabilize="magic").fit(linear_data())
    with pytest.raises(ValueError, match="stabilize_kw"):
        PQEDMD(stabilize="clip", stabilize_kw={"bogus": 1}).fit(linear_data())


def test_default_tolerance_also_drops_near_dependent_columns(pend):
    """Near-dependent trig columns (relative residual 1e-13 .. 1e-6) go too: the plain fit's
    spurious spectral radius drops (measured 1.32 -> 1.06 on this data)."""
    kw = {"family": "legendre", "p": 4, "q": 0.9, "trig": [2]}
    loose = PQEDMD(**kw, dependency_tol=1e-12).fit(pend)
    default = PQEDMD(**kw).fit(pend)
    assert default.dependency_tol == 1e-6
    assert default.n_observables_ < loose.n_observables_ < loose.n_observables_initial_
    assert default.spectral_radius() < loose.spectral_radius() - 0.1


def test_multistep_and_soc_parameters_in_get_params_and_repr():
    model = PQEDMD(p=2, multistep=20, multistep_kw={"reg": 0.1}, stabilize="soc")
    params = model.get_params()
    assert params["multistep"] == 20 and params["multistep_kw"] == {"reg": 0.1}
    assert "multistep=20" in repr(model) and "stabilize='soc'" in repr(model)
    assert PQEDMD().get_params()["multistep"] is None
    with pytest.raises(ValueError, match="invalid parameter 'horizon' for PQEDMD"):
        model.set_params(horizon=3)
