"""Tests of the multi-step refinement (koopman_models.fit.multistep)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _pendulum_data import make_dataset

from koopman_models import PQEDMD
from koopman_models.fit.multistep import (
    open_loop_criterion,
    open_loop_error,
    refine_multistep,
    window_cost_and_gradient,
)


def _random_problem(seed: int, bilinear: bool):
    rng = np.random.default_rng(seed)
    d, r, n_out = 6, 2, 3
    a = 0.9 * np.eye(d) + 0.05 * rng.normal(size=(d, d))
    b = 0.1 * rng.normal(size=(d, r))
    n = 0.05 * rng.normal(size=(r, d, d)) if bilinear else None
    c = rng.normal(size=(n_out, d))
    z = [rng.normal(size=(31, d)) for _ in range(3)]
    y = [rng.normal(size=(31, n_out)) for _ in range(3)]
    u = [rng.normal(size=(30, r)) for _ in range(3)]
    return a, b, n, c, z, y, u


@pytest.mark.parametrize("bilinear", [False, True])
def test_gradient_matches_central_differences(bilinear):
    a, b, n, c, z, y, u = _random_problem(1, bilinear)
    kw = {"horizon": 7, "stride": 3, "scales": np.array([1.0, 2.0, 0.5]), "angle_outputs": [1]}
    _, ga, gb, gn = window_cost_and_gradient(a, b, n, c, z, y, u, **kw)
    rng = np.random.default_rng(2)
    for _ in range(4):
        da, db = rng.normal(size=a.shape), rng.normal(size=b.shape)
        dn = None if n is None else rng.normal(size=n.shape)

        def f(t, da=da, db=db, dn=dn):
            nn = None if n is None else n + t * dn
            return window_cost_and_gradient(a + t * da, b + t * db, nn, c, z, y, u, **kw)[0]

        h = 1e-6
        fd = (f(h) - f(-h)) / (2 * h)
        an = np.sum(ga * da) + np.sum(gb * db) + (0.0 if n is None else np.sum(gn * dn))
        assert abs(fd - an) <= 1e-5 * abs(an)


@pytest.mark.parametrize("bilinear", [False, True])
def test_constant_row_and_column_stay_pinned(bilinear):
    a, b, n, c, z, y, u = _random_problem(3, bilinear)
    a[0] = 0.0
    a[0, 0] = 1.0
    b[0] = 0.0
    if n is not None:
        n[:, 0, :] = 0.0
        n[:, :, 0] = 0.0
    # Accept whatever the optimiser returns: the criterion is -1 for anything but the start.
    a2, b2, n2, info = refine_multistep(
        a, b, n, c, z, y, u, horizon=5, constant_index=0, max_iter=20,
        criterion=lambda aa, bb, nn: 0.0 if aa is a else -1.0,
    )  # fmt: skip
    assert info["accepted"] and info["iterations"] > 0
    assert not np.allclose(a2, a)
    assert np.array_equal(a2[0], a[0]) and np.array_equal(b2[0], b[0])
    if bilinear:
        assert np.array_equal(n2[:, 0, :], n[:, 0, :]) and np.array_equal(n2[:, :, 0], n[:, :, 0])
    else:
        assert n2 is None
    assert info["cost_after"] < info["cost_before"]


@pytest.mark.parametrize("bad", [0, -3, 2.5, 3.0, "5", True, None])
def test_bad_horizon(bad):
    a, b, n, c, z, y, u = _random_problem(4, False)
    with pytest.raises(ValueError, match="horizon"):
        refine_multistep(a, b, n, c, z, y, u, horizon=bad, constant_index=0)
    with pytest.raises(ValueError, match="horizon"):
        window_cost_and_gradient(a, b, n, c, z, y, u, horizon=bad)


def test_bad_stride_reg_shapes_and_too_long_horizon():
    a, b, n, c, z, y, u = _random_problem(5, True)
    with pytest.raises(ValueError, match="stride"):
        refine_multistep(a, b, n, c, z, y, u, horizon=3, stride=0, constant_index=0)
    with pytest.raises(ValueError, match="reg"):
        refine_multistep(a, b, n, c, z, y, u, horizon=3, reg=-1.0, constant_index=0)
    with pytest.raises(ValueError, match="N must have shape"):
        refine_multistep(a, b, n[:1], c, z, y, u, horizon=3, constant_index=0)
    with pytest.raises(ValueError, match="no window of 31 steps"):
        refine_multistep(a, b, n, c, z, y, u, horizon=31, constant_index=0)


def test_no_gain_keeps_the_one_step_solution_with_a_warning():
    a, b, n, c, z, y, u = _random_problem(6, False)
    with pytest.warns(RuntimeWarning, match="not kept"):
        a2, b2, n2, info = refine_multistep(
            a, b, n, c, z, y, u, horizon=4, constant_index=0, criterion=lambda *_: 1.0
        )
    assert a2 is a and b2 is b and n2 is None
    assert info["accepted"] is False and "did not decrease" in info["reason"]


def test_divergence_keeps_the_one_step_solution():
    a, b, n, c, z, y, u = _random_problem(7, False)
    with pytest.warns(RuntimeWarning, match="diverged"):
        a2, _, _, info = refine_multistep(
            a, b, n, c, z, y, u, horizon=4, constant_index=0,
            criterion=lambda aa, *_: 1.0 if aa is a else float("inf"),
        )  # fmt: skip
    assert a2 is a and info["accepted"] is False


def test_no_worse_than_one_step_on_pendulum_validation_rollouts():
    data = make_dataset(0)
    train, val = data["train"], data["validation"]
    model = PQEDMD(family="legendre", p=2, q=1.0, trig=[2]).fit(train)

    def parts(trajs):
        return (
            [model.lift(s) for s, _, _ in trajs],
            [s for s, _, _ in trajs],
            [u for _, u, _ in trajs],
        )

    crit = open_loop_criterion(model.C, *parts(val), angle_outputs=[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        a2, b2, _, info = refine_multistep(
            model.A, model.B, None, model.C, *parts(train), horizon=10,
            constant_index=model.constant_index_, angle_outputs=[2], criterion=crit,
        )  # fmt: skip
    before = open_loop_error(model.A, model.B, None, model.C, *parts(val), angle_outputs=[2])
    after = open_loop_error(a2, b2, None, model.C, *parts(val), angle_outputs=[2])
    assert np.isfinite(after) and after <= before
    assert info["criterion_before"] == pytest.approx(before)
    for key in ("cost_before", "cost_after", "iterations", "message", "time", "accepted"):
        assert key in info
