"""koopman_pendulum.rl.statistics: IQM, bootstrap intervals, steps to 95 %, the step ratio."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest

from koopman_pendulum.reporting import to_jsonable
from koopman_pendulum.rl import statistics as st


def _unit(task, method, seed, n_real, curve, final=None):
    """A unit shaped like koopman_pendulum.rl.units' (curve of (real steps, return))."""
    recs = [{"train_steps": s, "real_steps": s, "mean_return": r} for s, r in curve]
    fin = final if final is not None else (recs[-1]["mean_return"] if recs else 0.0)
    return {
        "task": task,
        "method": method,
        "seed": seed,
        "n_real": n_real,
        "curve": recs,
        "final": {"mean_return": fin, "std_return": 0.0, "success_rate": 0.0},
        "real_steps": recs[-1]["real_steps"] if recs else 0,
    }


def test_iqm_matches_a_hand_computation():
    # 8 runs: the middle half after sorting is 3, 4, 5, 6 -> 4.5.
    assert st.iqm([8, 1, 5, 100, 3, 4, 6, 2]) == pytest.approx(4.5)
    # 4 runs: trims one from each end -> mean(2, 3) = 2.5.
    assert st.iqm([1, 2, 3, 1000]) == pytest.approx(2.5)
    # a censored run at the top is trimmed away; in the middle it makes the IQM inf
    assert st.iqm([1, 2, 3, math.inf]) == pytest.approx(2.5)
    assert st.iqm([1, math.inf, math.inf, math.inf]) == math.inf


def test_iqm_equals_scipys_trim_mean_on_any_axis():
    from scipy.stats import trim_mean

    x = np.random.default_rng(2).normal(size=(9, 6))
    assert st.iqm(x) == pytest.approx(trim_mean(x, 0.25, axis=None))
    np.testing.assert_allclose(st.iqm(x, axis=1), trim_mean(x, 0.25, axis=1))
    np.testing.assert_allclose(st.iqm(x, axis=0), trim_mean(x, 0.25, axis=0))


@pytest.mark.skipif(importlib.util.find_spec("rliable") is None, reason="rliable not installed")
def test_iqm_equals_rliables_aggregate_iqm():
    from rliable import metrics

    x = np.random.default_rng(3).normal(size=(7, 3))
    assert st.iqm(x) == pytest.approx(metrics.aggregate_iqm(x))


def _rliable_library():
    try:
        from rliable import library
    except Exception:  # rliable absent, or arch 7.2 failing with pandas >= 3
        return None
    return library


@pytest.mark.skipif(_rliable_library() is None, reason="rliable.library does not import here")
def test_interval_agrees_with_rliables_stratified_bootstrap():
    from rliable import library, metrics

    x = np.random.default_rng(4).normal(500, 100, size=(10, 1))
    np.random.seed(0)  # noqa: NPY002 (rliable draws from the global state)
    _, ci = library.get_interval_estimates(
        {"m": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=20_000
    )
    _, mine = st.iqm_interval(x, reps=20_000, seed=0)
    np.testing.assert_allclose(mine, ci["m"][:, 0], rtol=0.02)


def test_interval_contains_the_iqm_and_shrinks_with_more_seeds():
    from scipy.stats import norm

    def runs(n):  # n evenly spread quantiles of N(600, 150²): the same population, n seeds
        return 600.0 + 150.0 * norm.ppf((np.arange(n) + 0.5) / n)

    few, many = runs(5), runs(80)
    point5, ci5 = st.iqm_interval(few, reps=4000, seed=1)
    point80, ci80 = st.iqm_interval(many, reps=4000, seed=1)
    for p, (lo, hi) in ((point5, ci5), (point80, ci80)):
        assert lo <= p <= hi
        assert lo < hi
    assert ci80[1] - ci80[0] < 0.3 * (ci5[1] - ci5[0])  # ~1/√16 = 0.25 expected


def test_interval_is_deterministic_with_a_seed_and_changes_with_it():
    x = np.random.default_rng(1).normal(size=30)  # many distinct replicate values
    a = st.iqm_interval(x, reps=2000, seed=7)
    assert a == st.iqm_interval(x, reps=2000, seed=7)
    assert a[1] != st.iqm_interval(x, reps=2000, seed=8)[1]


def test_a_single_run_gives_a_degenerate_interval():
    assert st.iqm_interval([412.0], reps=100) == (412.0, [412.0, 412.0])


def test_bad_scores_are_rejected():
    with pytest.raises(ValueError, match="NaN"):
        st.iqm_interval([1.0, math.nan])
    with pytest.raises(ValueError, match="runs"):
        st.iqm_interval(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="confidence"):
        st.bootstrap_interval([1.0, 2.0], lambda r: r.mean(axis=(1, 2)), confidence=1.5)


def test_steps_to_target_on_synthetic_curves():
    # Seed s reaches 950 at checkpoint 2000 * (s + 1); seed 4 never does.
    units = [
        _unit("balance", "ppo", s, None, [(1000 * k, 100.0 * k) for k in range(0, 11)])
        for s in range(1)
    ]
    assert st.unit_steps_to(units[0], 950.0) == 10_000  # first checkpoint >= 950 is 1000 at 10 k
    assert st.unit_steps_to(units[0], 1001.0) == math.inf
    ramps = [
        _unit("balance", "sac", s, None, [(0, 0.0), (2000 * (s + 1), 960.0), (20_000, 990.0)])
        for s in range(4)
    ]
    ramps.append(_unit("balance", "sac", 4, None, [(0, 0.0), (20_000, 500.0)]))
    steps, ci, per_run = st.steps_to_target(ramps, 950.0, reps=2000)
    assert per_run == [2000, 4000, 6000, 8000, math.inf]
    # IQM of 5 trims one from each end: mean(4000, 6000, 8000)
    assert steps == pytest.approx(6000.0)
    assert ci[0] <= steps <= ci[1]
    assert ci[1] == math.inf  # resamples with >= 2 censored runs never reach it


def test_a_classical_unit_counts_its_final_return_at_its_real_steps():
    unit = {"task": "balance", "method": "koopman_lqr", "seed": 0, "n_real": 1000}
    unit.update(final={"mean_return": 1000.0}, real_steps=1000)
    assert st.unit_steps_to(unit, 950.0) == 1000
    lqr = {"task": "balance", "method": "lqr", "seed": None, "n_real": None}
    lqr.update(final={"mean_return": 1000.0}, real_steps=0)
    assert st.unit_steps_to(lqr, 950.0) == 0


def _balance_units():
    units = []
    for s in range(5):
        # model-free PPO reaches 1000 at 40-60 k, SAC at 8-12 k
        units.append(_unit("balance", "ppo", s, None, [(0, 10.0), ((40 + 5 * s) * 1000, 1000.0)]))
        units.append(_unit("balance", "sac", s, None, [(0, 10.0), ((8 + s) * 1000, 1000.0)]))
        # the Koopman route: N = 1000 fails on seeds 0-1, N = 5000 balances always
        for n, ret in ((1000, 1000.0 if s >= 2 else 300.0), (5000, 1000.0)):
            units.append(_unit("balance", "koopman_relift_sac", s, n, [(n, 50.0), (n, ret)]))
    units.append(_unit("balance", "lqr", None, None, [], final=1000.0))
    return units


def test_add_statistics_fills_the_summary_rows():
    units = _balance_units()
    rows = [
        {"task": "balance", "method": "sac", "n_real": None},
        {"task": "balance", "method": "koopman_relift_sac", "n_real": 1000},
        {"task": "balance", "method": "lqr", "n_real": None},
        {"task": "balance", "method": "ppo", "n_real": 12345},  # no units: NaN, no crash
    ]
    st.add_statistics(rows, units, reps=2000)
    sac, koop, lqr, empty = rows
    assert sac["iqm"] == 1000.0 and sac["iqm_ci"] == [1000.0, 1000.0]
    assert sac["steps_target"] == pytest.approx(950.0)
    assert sac["steps_to_95"] == pytest.approx(10_000.0)  # IQM of 8..12 k
    assert sac["steps_to_95_ci"][0] <= 10_000 <= sac["steps_to_95_ci"][1]
    assert koop["iqm"] == pytest.approx(
        2300 / 3
    )  # 300, 300, 1000, 1000, 1000: mean of 300, 1000, 1000
    assert koop["steps_to_95"] == pytest.approx(math.inf)  # seed 1 censored in the middle half
    assert lqr["steps_to_95"] == 0.0 and lqr["n_runs"] == 1
    assert math.isnan(empty["iqm"]) and empty["n_runs"] == 0
    # JSON: inf / NaN -> null
    text = json.dumps(to_jsonable(rows))
    assert '"steps_to_95": null' in text


def test_steps_ratio_of_the_koopman_route_over_the_best_model_free():
    res = st.steps_ratio(_balance_units(), "balance", ["koopman_relift_sac"], reps=4000)
    assert res["model_free"]["method"] == "sac"
    assert res["model_free"]["steps"] == pytest.approx(10_000.0)
    # per seed: the smallest N that balances -> 5000, 5000, 1000, 1000, 1000; IQM -> 2333.3
    assert res["koopman"]["per_seed"] == {0: 5000, 1: 5000, 2: 1000, 3: 1000, 4: 1000}
    assert res["koopman"]["steps"] == pytest.approx(7000 / 3)
    assert res["ratio"] == pytest.approx(7000 / 3 / 10_000)
    lo, hi = res["ratio_ci"]
    assert lo <= res["ratio"] <= hi < 1.0  # the interval excludes 1
    assert res == st.steps_ratio(_balance_units(), "balance", ["koopman_relift_sac"], reps=4000)
    assert res["koopman"]["censored"] == 0.0 and res["ratio_upper_bound"] is None


def test_a_model_free_route_that_never_reaches_the_target_bounds_the_ratio():
    units = [u for u in _balance_units() if u["method"] != "sac"]
    for u in units:
        if u["method"] == "ppo":
            u["curve"][-1]["mean_return"] = 500.0  # PPO never balances in its 40-60 k steps
    res = st.steps_ratio(units, "balance", ["koopman_relift_sac"], target=950.0, reps=500)
    assert res["model_free"]["censored"] == 1.0 and res["ratio"] == 0.0
    assert res["ratio_upper_bound"] == pytest.approx(res["koopman"]["steps"] / 60_000)


def test_steps_ratio_needs_units():
    with pytest.raises(ValueError, match="no finite target"):
        st.steps_ratio([], "balance", ["koopman_sac"])
    with pytest.raises(ValueError, match="no evaluated units"):
        st.steps_ratio(_balance_units(), "balance", ["koopman_ppo"])


def test_performance_profiles_are_fractions_with_bands():
    prof = st.performance_profiles(
        {"a": [100.0, 500.0, 900.0, 1000.0], "b": [1000.0] * 4}, [0, 400, 950], reps=500
    )
    assert prof["a"]["profile"] == [1.0, 0.75, 0.25]
    assert prof["b"]["profile"] == [1.0, 1.0, 1.0]
    assert all(
        lo <= p <= hi
        for lo, p, hi in zip(*(prof["a"][k] for k in ("low", "profile", "high")), strict=True)
    )


def test_the_figures_are_written(tmp_path):
    from koopman_pendulum.rl import profiles

    units = _balance_units()
    prof = profiles.task_profiles(units, "balance", reps=200)
    assert set(prof) == {
        "ppo",
        "sac",
        "koopman_relift_sac N=1000",
        "koopman_relift_sac N=5000",
        "lqr",
    }
    rows = [{"task": "balance", "method": m, "n_real": None} for m in ("ppo", "sac", "lqr")]
    st.add_statistics(rows, units, reps=200)
    for path in (
        profiles.plot_profiles(units, "balance", tmp_path / "p.png", reps=200),
        profiles.plot_iqm(rows, "balance", tmp_path / "iqm.png"),
    ):
        assert path.is_file() and path.stat().st_size > 1000


def test_route_ratios_cover_every_task_and_route():
    out = st.route_ratios(_balance_units(), ["balance", "swingup"], reps=300)
    assert out["balance"]["koopman_rl"]["koopman"]["method"] == "koopman_relift_sac"
    assert "error" in out["balance"]["koopman_lqr"]  # no koopman_lqr units here
    assert "koopman_swing_rl" not in out["balance"]  # a swing-up route only
    assert set(out["swingup"]) == {"koopman_rl", "koopman_swing_rl", "koopman_lqr", "koopman_mpc"}
    assert all("error" in v for v in out["swingup"].values())


def test_unreached_model_free_methods_bound_the_ratio_by_the_smallest_budget():
    # Neither PPO (60 k steps) nor SAC (12 k) reaches 950: only "every model-free method needs
    # more than 12 k" is known, so the bound must use SAC's budget, not the first listed.
    units = _balance_units()
    for u in units:
        if u["method"] in ("ppo", "sac"):
            u["curve"][-1]["mean_return"] = 500.0
    res = st.steps_ratio(units, "balance", ["koopman_relift_sac"], target=950.0, reps=500)
    assert res["model_free"]["method"] == "sac"
    sac_budget = max(u["real_steps"] for u in units if u["method"] == "sac")
    assert res["ratio_upper_bound"] == pytest.approx(res["koopman"]["steps"] / sac_budget)


def test_results_markdown_shows_the_iqm_interval_and_the_ratio_verdict():
    from koopman_pendulum.rl.config import FULL
    from koopman_pendulum.rl.report import markdown, summarize

    units = _balance_units()
    rows = st.add_statistics(summarize(units), units, reps=2000)
    ratios = st.route_ratios(units, ["balance"], reps=2000)
    md = markdown(rows, FULL, ratios)
    sac = next(line for line in md.splitlines() if line.startswith("| sac |"))
    assert "1000.0 [1000.0, 1000.0]" in sac and "10000 [" in sac
    line = next(line for line in md.splitlines() if line.startswith("- `koopman_rl`"))
    assert "koopman_relift_sac: 2333 real steps" in line
    assert "fewer real steps, the interval excludes 1" in line
    assert "- `koopman_lqr`: – (no evaluated units" in md
    # a JSON round trip (inf -> null) reads the same
    back = json.loads(json.dumps(to_jsonable(ratios)))
    assert markdown(rows, FULL, back) == md


def test_late_gain_is_the_rise_of_the_best_return_in_the_last_quarter():
    steps = [i * 10_000 for i in range(21)]  # 0 .. 200 k, the last quarter is > 150 k
    still_rising = _unit("swingup", "sac", 0, None, [(s, s / 250.0) for s in steps])
    assert st.unit_late_gain(still_rising) == pytest.approx(800.0 - 600.0)
    flat = _unit("swingup", "sac", 1, None, [(s, min(s, 80_000) / 100.0) for s in steps])
    assert st.unit_late_gain(flat) == pytest.approx(0.0)
    # a collapse late in training is no gain: the best came before
    collapse = _unit(
        "swingup", "sac", 2, None, [(s, 500.0 if s <= 150_000 else 3.0) for s in steps]
    )
    assert st.unit_late_gain(collapse) == pytest.approx(-497.0)
    # a classical controller (no curve) and a curve with one checkpoint have no late gain
    assert math.isnan(st.unit_late_gain(_unit("swingup", "lqr", None, None, [], final=700.0)))
    assert math.isnan(st.unit_late_gain(_unit("swingup", "sac", 3, None, [(0, 1.0)])))
    with pytest.raises(ValueError, match="tail"):
        st.unit_late_gain(flat, tail=1.0)


def test_summary_rows_count_the_runs_that_levelled_off():
    from koopman_pendulum.rl.config import FULL
    from koopman_pendulum.rl.report import markdown, summarize

    steps = [i * 10_000 for i in range(21)]
    units = [
        # best return of the task: 800; the bar is 5 % of it (40)
        _unit("swingup", "sac", 0, None, [(s, min(s, 80_000) / 100.0) for s in steps]),
        _unit("swingup", "sac", 1, None, [(s, s / 250.0) for s in steps]),  # +200: rising
        _unit("swingup", "sac", 2, None, [(s, 760.0 + (s > 150_000) * 30.0) for s in steps]),
        _unit("swingup", "energy_swingup", None, None, [], final=700.0),
    ]
    rows = st.add_statistics(summarize(units), units, reps=500)
    sac = next(r for r in rows if r["method"] == "sac")
    assert sac["late_gain"] == pytest.approx([0.0, 200.0, 30.0])
    assert sac["levelled_off"] == [2, 3]
    energy = next(r for r in rows if r["method"] == "energy_swingup")
    assert energy["late_gain"] == [None] and energy["levelled_off"] == [0, 0]
    md = markdown(rows, FULL)
    assert "| levelled off |" in md
    line = next(line for line in md.splitlines() if line.startswith("| sac |"))
    assert "| 2/3 |" in line
    line = next(line for line in md.splitlines() if line.startswith("| energy_swingup |"))
    assert "| – |" in line


def test_ratios_to_the_classical_references_return():
    from koopman_pendulum.rl.config import FULL
    from koopman_pendulum.rl.report import markdown, summarize

    units = _balance_units()
    lqr = next(u for u in units if u["method"] == "lqr")
    lqr["final"]["mean_return"] = 300.0  # the target is the reference's own return
    assert st.reference_return(units, "balance") == 300.0
    ratios = st.route_ratios(units, ["balance"], to_reference=True, reps=500)
    res = ratios["balance"]["koopman_rl"]
    assert res["target"] == 300.0
    # every Koopman unit reaches 300 at its smallest budget, N = 1000; SAC at 8-12 k
    assert res["koopman"]["per_seed"] == dict.fromkeys(range(5), 1000)
    assert res["ratio"] == pytest.approx(1000 / 10_000)
    # without the reference unit there is no target: the task is left out
    no_ref = [u for u in units if u["method"] != "lqr"]
    assert st.route_ratios(no_ref, ["balance"], to_reference=True, reps=500) == {"balance": {}}
    assert math.isnan(st.reference_return(no_ref, "balance"))
    rows = st.add_statistics(summarize(units), units, reps=500)
    md = markdown(rows, FULL, st.route_ratios(units, ["balance"], reps=500), ratios)
    assert "### balance: real-step ratio to the classical reference" in md
    assert "Real steps to a return of 300 (that of the classical reference, lqr)" in md
