"""The sweep's stability rule on stress rollouts (train / validation / mirrored inputs) and its
checks in the order of the validation error (same selection as checking every candidate)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from _pendulum_data import make_dataset

from koopman_models.data import as_trajectories
from koopman_models.model_factory import make_model
from koopman_models.selection.candidate import STRESS_SOURCES, StabilityRule, StressRollouts
from koopman_models.selection.sweep import sweep


def _sine_rollouts(amplitudes, n_steps, offset=0.0):
    """Rollouts of a 1-state, 1-input toy: states are a slow ramp (only their box matters)."""
    out = []
    for a in amplitudes:
        u = offset + a * np.sin(np.linspace(0.0, 6.0, n_steps))[:, None]
        s = np.linspace(-1.0, 1.0, n_steps + 1)[:, None]
        out.append((s, u, 0.1))
    return as_trajectories(out)


class ThresholdModel:
    """Duck-typed model: stays at ``x0`` unless an input crosses ``[low, high]``, then its state
    grows by ``gain`` per step from then on (a model bounded on some inputs, not on others)."""

    predictor = "relifted"

    def __init__(self, low: float, high: float, gain: float = 1.0) -> None:
        self.low, self.high, self.gain = low, high, gain

    def spectral_radius(self) -> float:
        return 2.0  # ignored for a re-lifted model: the rollouts decide

    def predict(self, x0, u):
        x0, u = np.asarray(x0, float), np.asarray(u, float)
        out_of_range = ((u < self.low) | (u > self.high)).any(axis=-1)  # (B, T)
        growth = self.gain * np.cumsum(out_of_range, axis=1)
        x = np.repeat(x0[:, None, :], u.shape[1] + 1, axis=1)
        x[:, 1:, 0] += growth
        return x


def _verdict(model, train, validation, stress):
    rule = StabilityRule.for_data(train, validation, stress=stress)
    out = {"val_mean_abs": 0.1, "val_max_abs": 0.2}
    rule.judge(model, out)
    return out


def test_stress_rollouts_cover_each_source_at_its_own_length() -> None:
    train = _sine_rollouts([1.0, 0.5], 20) + _sine_rollouts([0.7], 25)
    val = _sine_rollouts([0.3], 30)
    st = StressRollouts.build(train, val, STRESS_SOURCES, long_horizon=3)
    assert st.labels == (
        "validation 0", "train 0", "train 1", "train 2",
        "mirrored validation 0", "mirrored train 0", "mirrored train 1", "mirrored train 2",
    )  # fmt: skip
    assert st.n_steps.tolist() == [90, 60, 60, 75] * 2
    assert st.inputs.shape == (8, 90, 1)
    np.testing.assert_array_equal(st.inputs[3, :75], np.tile(train[2].inputs, (3, 1)))
    np.testing.assert_array_equal(st.inputs[3, 75:], 0.0)  # padding, never judged
    np.testing.assert_array_equal(st.inputs[7], -st.inputs[3])
    np.testing.assert_array_equal(st.x0[5], train[0].states[0])
    only_val = StressRollouts.build(train, val, ["validation"], long_horizon=10)
    assert only_val.labels == ("validation 0",) and only_val.n_steps.tolist() == [300]


@pytest.mark.parametrize("stress", [[], ["test"], ["train", "train"]])
def test_bad_stress_sources(stress) -> None:
    tr = _sine_rollouts([1.0], 20)
    with pytest.raises(ValueError, match="stress must be a non-empty selection"):
        StressRollouts.build(tr, tr, stress)
    with pytest.raises(ValueError, match="stress must be"):
        sweep(tr, tr, families=["legendre"], p=[2], stress=stress, progress=False)


def test_bounded_on_validation_inputs_but_diverging_on_training_inputs_is_rejected() -> None:
    train = _sine_rollouts([1.0, 0.9], 40)
    val = _sine_rollouts([0.5], 40)
    model = ThresholdModel(-0.8, 0.8)  # diverges only on inputs beyond ±0.8: the training ones
    ok = _verdict(model, train, val, ["validation"])
    assert ok["status"] == "ok" and ok["stable"] and ok["long_max_dev"] <= 10
    bad = _verdict(model, train, val, ["validation", "train"])
    assert bad["status"] == "diverged" and not bad["stable"]
    assert bad["long_max_dev"] > 10
    # The deviation is that of the worst training rollout: 10 × 40 steps crossing, gain 1.
    dev = StressRollouts.build(train, val, ["train"]).deviations(
        model, np.array([0.0]), np.array([2.0])
    )
    assert dev.shape == (2,) and np.all(dev > 50)


def test_diverging_on_mirrored_inputs_only_is_rejected_by_default() -> None:
    # Inputs in [0, 1] in both sets; the model leaves the box on negative inputs only.
    train = _sine_rollouts([0.5, 0.4], 40, offset=0.5)
    val = _sine_rollouts([0.3], 40, offset=0.5)
    model = ThresholdModel(-0.5, 2.0)
    assert _verdict(model, train, val, ["validation", "train"])["status"] == "ok"
    assert _verdict(model, train, val, STRESS_SOURCES)["status"] == "diverged"


def test_non_finite_rollout_is_infinite_deviation_but_padding_is_ignored() -> None:
    train = _sine_rollouts([1.0], 10) + _sine_rollouts([1.0], 30)

    class NanAfter:  # finite for 100 steps (the short rollout's 10×), nan afterwards
        predictor = "relifted"

        def spectral_radius(self):
            return 0.5

        def predict(self, x0, u):
            x = np.zeros((u.shape[0], u.shape[1] + 1, 1))
            x[:, 101:] = np.nan
            return x

    st = StressRollouts.build(train[:1], train[:1], ["train"])  # one rollout of 100 steps
    assert np.isfinite(st.deviations(NanAfter(), np.zeros(1), np.ones(1))).all()
    st2 = StressRollouts.build(train, train, ["train"])  # the 300-step one sees the nan
    dev = st2.deviations(NanAfter(), np.zeros(1), np.ones(1))
    assert np.isfinite(dev[0]) and dev[1] == math.inf


@pytest.fixture(scope="module")
def data() -> dict:
    return make_dataset(0)


GRID = dict(families=["legendre", "hermite"], p=[2, 3, 4], q=[0.7, 1.1], trig=[2])


@pytest.fixture(scope="module")
def lazy_and_full(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lazy = sweep(data["train"], data["validation"], progress=False, **GRID)
        full = sweep(data["train"], data["validation"], check_all=True, progress=False, **GRID)
    return lazy, full


@pytest.mark.slow
def test_checks_in_order_select_what_checking_every_candidate_selects(lazy_and_full) -> None:
    lazy, full = lazy_and_full
    assert lazy.best_row["id"] == full.best_row["id"]
    assert lazy.best_row["selected_as"] == full.best_row["selected_as"] == "stable"
    np.testing.assert_array_equal(lazy.best.A, full.best.A)
    assert lazy.best.relift_margin == full.best.relift_margin
    statuses = {r["status"] for r in lazy.table}
    assert "unchecked" in statuses and "unchecked" not in {r["status"] for r in full.table}
    best_val = lazy.best_row["val_mean_abs"]
    for lz, fu in zip(lazy.table, full.table, strict=True):
        assert lz["val_mean_abs"] == fu["val_mean_abs"] and lz["fit_time"] >= 0
        if lz["status"] == "unchecked":  # never checked: ranked after the selected one
            assert (lz["val_mean_abs"], lz["id"]) > (best_val, lazy.best_row["id"])
            assert not lz["stable"] and math.isnan(lz["long_max_dev"])
        else:  # checked or unstable by its spectrum: the same verdict as the full check
            assert lz["status"] == fu["status"]
            assert lz["long_max_dev"] == pytest.approx(fu["long_max_dev"], nan_ok=True)
    # every candidate better on validation than the selected one failed the rule
    better = [r for r in full.table if r["val_mean_abs"] < best_val]
    assert all(not r["stable"] for r in better)


def test_margins_share_one_fit(data, lazy_and_full) -> None:
    _, full = lazy_and_full
    tr, va = data["train"], data["validation"]
    rows = [r for r in full.table if r["predictor"] == "relifted" and r["relift_margin"] == 3.0]
    assert rows
    for row in rows[:3]:  # a separate fit with that margin gives the row's numbers
        model = make_model(full.configs[row["id"]]).fit(tr)
        assert model.score(va)["mean_abs"] == pytest.approx(row["val_mean_abs"], rel=1e-12)
        assert model.spectral_radius() == pytest.approx(row["spectral_radius"], rel=1e-9)
    by_fit: dict = {}
    for r in full.table:
        if r["predictor"] == "relifted":
            key = (r["family"], r["trig_mode"], r["p"] if np.isscalar(r["p"]) else tuple(r["p"]))
            by_fit.setdefault((*key, str(r["q"])), set()).add(r["fit_time"])
    assert all(len(times) == 1 for times in by_fit.values())  # one shared fit per group


def test_a_margin_that_never_clipped_gives_its_scores_to_the_larger_ones(data, monkeypatch):
    from koopman_models import pq_edmd as edmd
    from koopman_models.selection.candidate import evaluate_group

    tr, va = as_trajectories(data["train"]), as_trajectories(data["validation"])
    base = dict(family="legendre", p=3, q=1.0, trig=[2], trig_mode="replace", inputs="bilinear",
                predictor="relifted")  # fmt: skip
    margins = [0.0, 5.0, 8.0, None]
    configs = [{**base, "relift_margin": mu} for mu in margins]
    expected = [make_model(c).fit(tr).score(va) for c in configs]
    calls = []
    real = edmd.PQEDMD.predict
    monkeypatch.setattr(
        edmd.PQEDMD,
        "predict",
        lambda self, *a, **k: calls.append(self.relift_margin) or real(self, *a, **k),
    )
    rule = StabilityRule.for_data(tr, va)
    out = evaluate_group(configs, [0] * 4, tr, va, rule, judge=False)
    # margin 0 clips (the box is the training range itself); 5.0 does not (the scaled sin θ reaches
    # 7.9 of the box's 11): 8.0 and None reuse its scores
    assert calls == [0.0, 5.0]
    for (row, _, _), exp in zip(out, expected, strict=True):
        assert row["val_mean_abs"] == pytest.approx(exp["mean_abs"], rel=1e-12)
        assert row["val_max_abs"] == pytest.approx(exp["max_abs"], rel=1e-12)
    assert out[0][0]["val_mean_abs"] != out[1][0]["val_mean_abs"]


@pytest.mark.slow
def test_bench_subgrid_selection_is_the_sweep_of_the_subgrid(data) -> None:
    from koopman_pendulum.bench.subgrids import SUBGRIDS, subgrid_selections

    tr, va = data["train"], data["validation"]
    grid = dict(families=["legendre", "hermite"], p=[2, 3, 4], q=[0.7, 1.1], trig=[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = sweep(tr, va, progress=False, **grid)
        rule = StabilityRule.for_data(as_trajectories(tr), as_trajectories(va))
        sel = subgrid_selections(full, tr, rule)
        assert set(sel) == set(SUBGRIDS)
        explicit = dict(  # an explicit grid: the default grid's stress rollouts, given
            inputs="bilinear", predictor="relifted", stress=STRESS_SOURCES
        )  # fmt: skip
        direct = {
            "legendre": sweep(tr, va, progress=False, **{**grid, "families": ["legendre"]}),
            "replace mode only": sweep(
                tr, va, progress=False, trig_mode="replace", **explicit, **grid
            ),
            "p <= 3": sweep(
                tr,
                va,
                progress=False,
                trig_mode=["append", "replace"],
                **explicit,
                **{**grid, "p": [2, 3]},
            ),
        }
    for name, res in direct.items():
        row, model, n_rows = sel[name]
        assert n_rows == len(res.table)
        keys = ("family", "p", "q", "trig_mode", "inputs", "predictor", "relift_margin")
        assert {k: row[k] for k in keys} == {k: res.best_row[k] for k in keys}, name
        assert row["val_mean_abs"] == res.best_row["val_mean_abs"]
        np.testing.assert_array_equal(model.A, res.best.A)


@pytest.mark.slow
def test_bench_refit_tries_the_passing_candidates_in_order(data) -> None:
    from koopman_pendulum.bench.methods import refit_ours, selected_fitted
    from koopman_pendulum.bench.subgrids import passing_in_order

    tr, va = data["train"], data["validation"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sweep(tr, va, progress=False, families=["legendre"], p=[2, 3], q=[1.0], trig=[2])
    ours = selected_fitted("ours", res.best_row, res.best, 1.0, {})
    trajs = (as_trajectories(tr), as_trajectories(va))
    rule = StabilityRule.for_data(*trajs)
    refit = refit_ours(ours, res.best, passing_in_order(res, tr, rule), res.configs, tr, va, rule)
    assert refit.config["refit"] == "train+validation"
    rank = refit.config["refit_rank"]
    assert len(refit.config["refit_long_max_dev"]) == rank + 1
    assert all(d > 10 for d in refit.config["refit_long_max_dev"][:rank])
    x0, u = va[0][0][0], va[0][1]
    expected = make_model(res.configs[res.best_row["id"]]).fit(as_trajectories(tr + va))
    if rank == 0:  # the selected configuration, refitted on both sets
        np.testing.assert_allclose(refit.predict(x0, u), expected.predict(x0, u))
    # a rule nothing passes: the training-only model stays
    strict = StabilityRule.for_data(*trajs, divergence_factor=1e-6)
    kept = refit_ours(ours, res.best, passing_in_order(res, tr, rule), res.configs, tr, va, strict)
    assert kept.config["refit"].startswith("train (no refit")
    np.testing.assert_array_equal(kept.predict(x0, u), res.best.predict(x0, u))


def test_an_explicit_grid_keeps_the_validation_stress_unless_told(data) -> None:
    tr, va = data["train"], data["validation"]
    kw = dict(families=["legendre"], p=[2], q=[1.0], trig=[2], inputs="linear", progress=False)
    assert sweep(tr, va, **kw).settings["stress"] == ("validation",)
    assert sweep(tr, va, stress="train", **kw).settings["stress"] == ("train",)


class TurningModel:
    """Duck-typed model of a pendulum that goes over the top: its angle (state 0) grows by
    ``rate`` rad per step, its velocity (state 1) stays where it starts (bounded)."""

    predictor = "relifted"

    def __init__(self, rate: float) -> None:
        self.rate = rate

    def spectral_radius(self) -> float:
        return 1.0

    def predict(self, x0, u):
        x0, u = np.asarray(x0, float), np.asarray(u, float)
        x = np.repeat(x0[:, None, :], u.shape[1] + 1, axis=1)
        x[:, :, 0] += self.rate * np.arange(u.shape[1] + 1)
        return x


def _angle_rollouts(n_steps: int = 40) -> list:
    """2-state rollouts: an angle swinging ±1 rad around π and a velocity in [-1, 1]."""
    t = np.linspace(0.0, 6.0, n_steps + 1)
    s = np.stack([np.pi + np.sin(t), np.cos(t)], axis=1)
    return as_trajectories([(s, np.sin(t[:-1])[:, None], 0.01)])


def test_an_angle_that_keeps_turning_is_bounded_on_the_circle() -> None:
    tr, va = _angle_rollouts(), _angle_rollouts(30)
    turning = TurningModel(rate=0.3)  # 0.3 rad per step: 120 rad over the longest 10x rollout
    out = {"val_mean_abs": 0.1, "val_max_abs": 0.2}
    StabilityRule.for_data(tr, va).judge(turning, out)
    assert out["status"] == "diverged" and out["long_max_dev"] > 50  # unwrapped: 400 steps x 0.3
    out = {"val_mean_abs": 0.1, "val_max_abs": 0.2}
    StabilityRule.for_data(tr, va, angles=[0]).judge(turning, out)
    # on the circle the angle is at most π from the centre: π / width(2 rad) < 1.6 widths
    assert out["status"] == "ok" and out["long_max_dev"] <= np.pi / 2 + 1e-9


def test_a_narrow_angle_range_still_rejects_a_model_that_turns() -> None:
    """With data of a tiny angle range a turning model is far outside it even on the circle."""
    t = np.linspace(0.0, 6.0, 41)
    s = np.stack([np.pi + 0.05 * np.sin(t), np.cos(t)], axis=1)
    tr = as_trajectories([(s, np.sin(t[:-1])[:, None], 0.01)])
    out = {"val_mean_abs": 0.1, "val_max_abs": 0.2}
    StabilityRule.for_data(tr, tr, angles=[0]).judge(TurningModel(rate=0.3), out)
    assert out["status"] == "diverged" and out["long_max_dev"] > 10


def test_angle_indices_outside_the_state_are_refused() -> None:
    tr = _angle_rollouts()
    with pytest.raises(ValueError, match=r"angles must be state indices in \[0, 2\)"):
        StabilityRule.for_data(tr, tr, angles=[2])


def test_the_sweep_measures_its_trig_states_on_the_circle(data) -> None:
    tr, va = data["train"], data["validation"]
    kw = dict(families=["legendre"], p=[2], q=[1.0], inputs="linear", progress=False)
    assert sweep(tr, va, trig=[2], **kw).settings["angles"] == (2,)
    assert sweep(tr, va, **kw).settings["angles"] == ()


def test_the_bench_10x_check_measures_theta_on_the_circle() -> None:
    from koopman_pendulum.bench.methods import Fitted
    from koopman_pendulum.bench.pykoop_compare import bounded_long_rollout

    def turning(x0, u):  # θ (state 2) turns 0.1 rad per step, the rest stays
        x = np.repeat(np.asarray(x0, float)[None], len(u) + 1, axis=0)
        x[:, 2] += 0.1 * np.arange(len(u) + 1)
        return x

    fitted = Fitted("turning", turning, {}, 0.0, 0.0)
    test = [(np.tile([0.0, 0.0, np.pi, 0.0], (51, 1)), np.zeros((50, 1)), 0.01)]
    center, width = np.array([0.0, 0.0, np.pi, 0.0]), np.ones(4)
    bounded, dev, dev_unwrapped = bounded_long_rollout(fitted, test, center, width)
    assert bounded and dev <= np.pi + 1e-9
    np.testing.assert_allclose(dev_unwrapped, 0.1 * 500)  # 10 x 50 steps
    bounded, dev, _ = bounded_long_rollout(fitted, test, center, width, angles=())
    assert not bounded and dev == pytest.approx(50.0)
