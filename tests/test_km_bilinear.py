"""Bilinear inputs: exact recovery, operating-point linearisation, files (v1 and v2), bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _pendulum_data import make_dataset
from _toy_systems import bilinear_rollout

from koopman_models import PQEDMD
from koopman_models.data import as_trajectories

FIXTURE_V1 = Path(__file__).parent / "fixtures" / "pqedmd_format_v1.npz"


@pytest.fixture(scope="module")
def bilinear_data():
    rng = np.random.default_rng(0)
    train = [bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 60)) for _ in range(4)]
    test = [bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 200)) for _ in range(2)]
    return train, test


@pytest.fixture(scope="module")
def pendulum():
    return {k: as_trajectories(v) for k, v in make_dataset(0).items()}


@pytest.fixture(scope="module")
def pendulum_bilinear(pendulum):
    return PQEDMD(family="legendre", p=3, q=1.0, trig=[2], inputs="bilinear").fit(pendulum["train"])


def test_exact_recovery_of_a_bilinear_system(bilinear_data) -> None:
    train, test = bilinear_data
    model = PQEDMD(family="legendre", p=2, q=1.0, inputs="bilinear").fit(train)
    assert model.n_observables_ == 3 and model.N.shape == (1, 3, 3)
    for predictor in ("lifted", "relifted"):
        for t in test:
            err = np.abs(model.predict(t.states[0], t.inputs, predictor=predictor) - t.states)
            assert err.max() < 1e-8, predictor
    assert model.score(test)["max_abs"] < 1e-8
    linear = PQEDMD(family="legendre", p=2, q=1.0).fit(train)
    assert not np.any(linear.N) and linear.N.shape == (1, 3, 3)
    assert linear.score(test)["mean_abs"] > 1e-3  # the u x1 term is out of its reach


def test_constant_row_pinned_with_pruning_stabilisation_and_tikhonov(pendulum) -> None:
    for kw in ({"prune": "robust"}, {"stabilize": "clip"}, {"alpha": 1e-6}):
        m = PQEDMD(family="legendre", p=3, q=1.0, trig=[2], inputs="bilinear", **kw)
        m.fit(pendulum["train"])
        c = m.constant_index_
        e_c = np.zeros(m.n_observables_)
        e_c[c] = 1.0
        assert np.array_equal(m.A[c], e_c) and not np.any(m.B[c]), kw
        assert not np.any(m.N[:, c]) and not np.any(m.N[:, :, c]), kw  # u·1 is B's column
        assert np.isfinite(m.score(pendulum["validation"])["mean_abs"]), kw
    st = PQEDMD(family="legendre", p=3, q=1.0, trig=[2], inputs="bilinear", stabilize="clip")
    assert st.fit(pendulum["train"]).spectral_radius() <= 1 + 1e-9


def test_bilinear_fits_the_pendulum_better_one_step(pendulum, pendulum_bilinear) -> None:
    # The force enters ω̇ through cos θ: the bilinear terms carry it.
    linear = PQEDMD(family="legendre", p=3, q=1.0, trig=[2]).fit(pendulum["train"])
    assert np.abs(pendulum_bilinear.N).max() > 0
    err = {}
    for name, m in (("linear", linear), ("bilinear", pendulum_bilinear)):
        errs = []
        for t in pendulum["validation"]:  # one-step predictions from every true state
            x0 = t.states[:-1]
            pred = m.predict(x0, t.inputs[:, None, :])[:, 1]
            errs.append(np.abs(pred - t.states[1:]).mean())
        err[name] = np.mean(errs)
    assert err["bilinear"] < err["linear"]


def test_to_statespace_at_an_operating_point_matches_finite_differences(
    pendulum, pendulum_bilinear
) -> None:
    m = pendulum_bilinear
    x_op = pendulum["validation"][0].states[40]
    u_op = np.array([0.3])
    ss = m.to_statespace(x_op=x_op, u_op=u_op)
    z_op = m.lift(x_op)

    def step(z, u):  # one lifted step
        return m.A @ z + m.B @ u + sum(u[i] * (m.N[i] @ z) for i in range(m.n_inputs_))

    h = 0.5  # one step is affine in u and in z: central differences are exact up to rounding
    fd_b = (step(z_op, u_op + h) - step(z_op, u_op - h)) / (2 * h)
    assert np.allclose(np.asarray(ss.B)[:, 0], fd_b, rtol=1e-6, atol=1e-8)
    dz = np.random.default_rng(1).normal(size=z_op.size)
    fd_a = (step(z_op + h * dz, u_op) - step(z_op - h * dz, u_op)) / (2 * h)
    assert np.allclose(np.asarray(ss.A) @ dz, fd_a, rtol=1e-6, atol=1e-8)
    # ... and against one predict step, in the states: d x̂_1 / d u = C B_op.
    fd_x = (m.predict(x_op, u_op + h) - m.predict(x_op, u_op - h))[1] / (2 * h)
    assert np.allclose(np.asarray(ss.C) @ np.asarray(ss.B)[:, 0], fd_x, rtol=1e-6, atol=1e-8)
    plain = m.to_statespace()
    assert np.array_equal(np.asarray(plain.A), m.A) and np.array_equal(np.asarray(plain.B), m.B)


def test_save_load_round_trip_of_a_bilinear_relifted_model(tmp_path, pendulum) -> None:
    m = PQEDMD(
        family="legendre", p=3, q=1.0, trig=[2], trig_mode="replace", inputs="bilinear",
        predictor="relifted", relift_margin=0.1,
    ).fit(pendulum["train"])  # fmt: skip
    loaded = PQEDMD.load(m.save(tmp_path / "bil.npz"))
    assert np.array_equal(loaded.N, m.N) and np.array_equal(loaded.t_range_, m.t_range_)
    assert (loaded.inputs, loaded.predictor, loaded.relift_margin) == ("bilinear", "relifted", 0.1)
    t = pendulum["test"][0]
    assert np.array_equal(loaded.predict(t.states[0], t.inputs), m.predict(t.states[0], t.inputs))


def test_a_version_1_file_of_the_previous_code_still_loads() -> None:
    # Written by the code before bilinear inputs (format 1: no N, no t_range):
    # legendre p=3 q=1, trig=[0] replace, on x1+ = 0.9 x1 + 0.1 u, x2+ = 0.8 x2 + 0.2 sin x1
    # + 0.05 u (tests/fixtures/pqedmd_format_v1.npz).
    m = PQEDMD.load(FIXTURE_V1)
    assert (m.inputs, m.predictor) == ("linear", "lifted")
    assert m.N.shape == (1, m.n_observables_, m.n_observables_) and not np.any(m.N)
    assert np.array_equal(m.t_range_, [[-1.0] * m.n_embedded_, [1.0] * m.n_embedded_])
    x_hat = m.predict(np.array([0.3, -0.2]), np.linspace(-1, 1, 20))
    assert np.allclose(x_hat[-1], [0.32285238, 0.21675335], atol=1e-7)
    assert np.all(np.isfinite(m.predict([0.3, -0.2], np.ones(50), predictor="relifted")))


def _rewrite(path: Path, tmp_path: Path, edit) -> Path:
    with np.load(path) as npz:
        members = {k: npz[k] for k in npz.files}
    config = json.loads(str(members.pop("__config__")))
    edit(config, members)
    out = tmp_path / "edited.npz"
    np.savez(out, __config__=np.array(json.dumps(config)), **members)
    return out


def test_a_file_whose_n_has_the_wrong_shape_is_refused(tmp_path, pendulum_bilinear) -> None:
    path = pendulum_bilinear.save(tmp_path / "m.npz")

    def bad_n(config, members):
        members["N"] = members["N"][:, :-1]
        config["arrays"]["N"] = list(members["N"].shape)

    with pytest.raises(ValueError, match=r"edited\.npz.*N \(bilinear input matrices\) has shape"):
        PQEDMD.load(_rewrite(path, tmp_path, bad_n))

    def unknown_version(config, members):
        config["version"] = 99

    with pytest.raises(ValueError, match="version 99 is not supported"):
        PQEDMD.load(_rewrite(path, tmp_path, unknown_version))


def test_bad_input_names_the_problem(bilinear_data) -> None:
    train, test = bilinear_data
    with pytest.raises(ValueError, match="inputs must be one of"):
        PQEDMD(inputs="quadratic").fit(train)
    with pytest.raises(ValueError, match="predictor must be one of"):
        PQEDMD(predictor="local").fit(train)
    for bad in (-0.1, float("nan"), float("inf"), "0.2", True):
        with pytest.raises(ValueError, match="relift_margin must be None or a finite number"):
            PQEDMD(relift_margin=bad).fit(train)
    m = PQEDMD(p=2, inputs="bilinear").fit(train)
    with pytest.raises(ValueError, match="predictor must be one of"):
        m.predict(test[0].states[0], test[0].inputs, predictor="exact")
    with pytest.raises(ValueError, match="u_op must be 1 finite input"):
        m.operating_point(u_op=[1.0, 2.0])
    with pytest.raises(ValueError, match="x_op"):
        m.operating_point(x_op=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"d \+ r \+ r \(d - 1\)"):
        PQEDMD(p=3, inputs="bilinear").fit(bilinear_rollout([0.1, 0.2], np.ones(8)))
