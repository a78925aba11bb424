"""K-fold cross-validated sweep: folds by rollout, selection by the aggregated fold error, refit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _toy_systems import bilinear_rollout

from koopman_models import Trajectory, cross_validated_sweep, make_model, reselect, sweep
from koopman_models.selection.cv import aggregate_fold_errors, rollout_folds


@pytest.fixture(scope="module")
def rollouts() -> list[Trajectory]:
    rng = np.random.default_rng(3)
    return [bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 50)) for _ in range(6)]


@pytest.fixture(scope="module")
def noisy(rollouts) -> list[Trajectory]:
    """The rollouts with 1e-3 noise on the states: the candidates' fold errors differ."""
    return [
        Trajectory(t.states + 1e-3 * np.random.default_rng(i).standard_normal(t.states.shape),
                   t.inputs, t.dt)
        for i, t in enumerate(rollouts)
    ]  # fmt: skip


GRID = dict(families=["legendre"], p=[1, 2], q=[1.0], inputs=["linear", "bilinear"])


def test_folds_are_round_robin_and_checked() -> None:
    assert rollout_folds(7, 3) == [[0, 3, 6], [1, 4], [2, 5]]
    for bad in (1, 8, 2.5, "2"):
        with pytest.raises(ValueError, match=r"folds must be an integer in \[2, 7\]"):
            rollout_folds(7, bad)


def test_a_system_in_the_model_class_is_recovered_exactly(rollouts) -> None:
    res = cross_validated_sweep(rollouts, 3, **GRID)
    row = res.best_row
    assert row["inputs"] == "bilinear" and row["p"] == 2 and row["selected_as"] == "stable"
    assert max(row["fold_mean_abs"]) < 1e-8 and row["cv_mean_abs"] < 1e-8
    # the linear-in-u candidates cannot represent u·x1: their cross-validated error is large
    linear = [r for r in res.table if r["inputs"] == "linear"]
    assert min(r["cv_mean_abs"] for r in linear) > 1e-4
    rng = np.random.default_rng(9)
    test = bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 300))
    assert np.abs(res.best.predict(test.states[0], test.inputs) - test.states).max() < 1e-8


def test_selection_is_the_best_mean_over_folds_and_the_refit_uses_all(noisy) -> None:
    """The same numbers from plain sweeps on each fold, and the model refitted on every rollout."""
    res = cross_validated_sweep(noisy, 2, **GRID)
    folds = rollout_folds(len(noisy), 2)
    assert res.folds == folds
    by_fold = []
    for held in folds:
        train = [t for i, t in enumerate(noisy) if i not in held]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = sweep(train, [noisy[i] for i in held], progress=False, **GRID).table
        by_fold.append({r["id"]: r["val_mean_abs"] for r in table})
    mean = {i: np.mean([f[i] for f in by_fold]) for i in by_fold[0]}
    for r in res.table:
        np.testing.assert_allclose(r["cv_mean_abs"], mean[r["id"]], rtol=1e-12)
    assert res.best_row["id"] == min(mean, key=mean.get)  # it passes the rule: ranked first
    refit = make_model(res.configs[res.best_row["id"]]).fit(noisy)
    x0, u = noisy[0].states[0], noisy[0].inputs
    np.testing.assert_allclose(res.best.predict(x0, u), refit.predict(x0, u))


def test_fold_error_aggregates_by_hand() -> None:
    e = np.array([[0.1, 0.2, 0.4, np.inf], [0.001, 0.004, 0.002, 0.001], [1.0, 0.5, 0.9, 0.1]])
    got = {a: aggregate_fold_errors(e, a) for a in ("mean", "log_mean", "median", "mean_rank")}
    np.testing.assert_allclose(got["mean"][:3], [1.101 / 3, 0.704 / 3, 1.302 / 3])
    np.testing.assert_allclose(got["log_mean"][:3], np.cbrt([1e-4, 4e-4, 7.2e-4]))
    np.testing.assert_allclose(got["median"][:3], [0.1, 0.2, 0.4])
    # ranks among the first three (the fourth failed a fold): (1,1,3), (2,3,1), (3,2,2)
    np.testing.assert_allclose(got["mean_rank"][:3], [5 / 3, 2.0, 7 / 3])
    for a, v in got.items():
        assert v[3] == np.inf, a  # a failed fold excludes the candidate whatever the rest
    # the hardest fold decides the mean; the scale-free scores see the other folds too
    assert np.argmin(got["mean"]) == 1 and np.argmin(got["log_mean"]) == 0
    np.testing.assert_array_equal(aggregate_fold_errors(np.full((2, 3), np.nan)), np.inf)
    with pytest.raises(ValueError, match="aggregate must be one of"):
        aggregate_fold_errors(e, "max")
    with pytest.raises(ValueError, match=r"shape \(folds, candidates\)"):
        aggregate_fold_errors(e[0])


def test_the_ranking_follows_the_aggregate(rollouts, noisy) -> None:
    for agg in ("log_mean", "mean_rank"):
        res = cross_validated_sweep(noisy, 3, aggregate=agg, **GRID)
        assert res.aggregate == agg
        errors = np.array([r["fold_mean_abs"] for r in res.table]).T
        np.testing.assert_allclose([r["cv_score"] for r in res.table],
                                   aggregate_fold_errors(errors, agg))  # fmt: skip
        first = min(res.table, key=lambda r: r["cv_score"])
        assert res.best_row["rank"] == 0 and res.best_row["id"] == first["id"]
    with pytest.raises(ValueError, match="aggregate must be one of"):
        cross_validated_sweep(rollouts, 2, aggregate="max", **GRID)


def test_reselect_equals_a_fresh_cross_validated_sweep(rollouts, noisy) -> None:
    """Ranking the kept fold sweeps another way gives what sweeping again with that rule gives."""
    base = cross_validated_sweep(noisy, 3, **GRID)
    same = reselect(base, noisy)
    assert same.best_row["id"] == base.best_row["id"] and same.fold_check is True
    for kw in ({"aggregate": "median"}, {"criterion": "max_abs"}, {"fold_check": False}):
        fresh = cross_validated_sweep(noisy, 3, **kw, **GRID)
        again = reselect(base, noisy, **kw)
        assert again.best_row["id"] == fresh.best_row["id"], kw
        assert [r["cv_score"] for r in again.table] == [r["cv_score"] for r in fresh.table]
        x0, u = noisy[1].states[0], noisy[1].inputs
        np.testing.assert_allclose(again.best.predict(x0, u), fresh.best.predict(x0, u))
    with pytest.raises(ValueError, match="digest mismatch"):
        reselect(base, rollouts)  # not the data it was computed on
    with pytest.raises(ValueError, match="digest mismatch"):
        reselect(base, noisy[::-1])  # same rollouts, other order: other folds
    with pytest.raises(ValueError, match="aggregate must be one of"):
        reselect(base, noisy, aggregate="max")


def test_without_a_passing_candidate_the_least_diverging_is_returned(rollouts) -> None:
    with pytest.warns(UserWarning, match="least diverging"):
        res = cross_validated_sweep(rollouts, 2, divergence_factor=1e-9, **GRID)
    assert res.best_row["selected_as"] == "least_diverging"
    assert res.n_checked == len(res.table)  # every candidate was tried
    tried = [r for r in res.table if "long_max_dev" in r]
    assert res.best_row["long_max_dev"] == min(r["long_max_dev"] for r in tried)


def test_bad_arguments_are_refused(rollouts) -> None:
    with pytest.raises(ValueError, match="sets \\['validation'\\] itself"):
        cross_validated_sweep(rollouts, 2, validation=rollouts, **GRID)
    with pytest.raises(ValueError, match="criterion must be one of"):
        cross_validated_sweep(rollouts, 2, criterion="median", **GRID)
    with pytest.raises(ValueError, match=r"folds must be an integer in \[2, 6\]"):
        cross_validated_sweep(rollouts, 7, **GRID)


@pytest.mark.slow
def test_the_selected_configuration_passes_every_fold_and_the_refit() -> None:
    """On pendulum data: the candidates ranked before the selected one each failed a fold's
    rule or the refit's; the selected one's fold models pass their folds' rules (refitted and
    judged here independently)."""
    from _pendulum_data import make_dataset

    from koopman_models.data import as_trajectories
    from koopman_models.selection.candidate import StabilityRule

    d = make_dataset(0)
    rollouts = as_trajectories(list(d["train"]) + list(d["validation"]))
    grid = dict(families=["legendre"], p=[2, 3, 4], q=[0.7, 1.3], trig=[2], relift_margin=[3.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cross_validated_sweep(rollouts, 3, **grid)
    best = res.best_row
    assert best["selected_as"] == "stable" and best["folds_ok"] is True
    for r in res.table:
        if r.get("rank", len(res.table)) < best["rank"]:  # visited before it
            assert r["folds_ok"] is False or r["status"] != "ok"
    for held in res.folds:
        train = [t for i, t in enumerate(rollouts) if i not in held]
        val = [rollouts[i] for i in held]
        rule = StabilityRule.for_data(train, val, angles=[2])
        out = {"val_mean_abs": 0.0, "val_max_abs": 0.0}
        rule.judge(make_model(res.configs[best["id"]]).fit(train), out)
        assert out["stable"], held
    visited = [r for r in res.table if "rank" in r]
    assert sorted(r["rank"] for r in visited) == list(range(best["rank"] + 1))
