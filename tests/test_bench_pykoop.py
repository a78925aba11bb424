"""scripts/bench_vs_pykoop.py on a tiny ``--quick`` problem: JSON shape, selection on validation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("pykoop")

from _scripts import load_script

from koopman_pendulum.bench.methods import PYKOOP_METHODS
from koopman_pendulum.bench.protocols import LARGE_SWING_LIMIT, protocol_data
from koopman_pendulum.bench.pykoop_compare import METHODS, REFIT_METHODS, run_case
from koopman_pendulum.bench.subgrids import SUBGRIDS

pytestmark = pytest.mark.slow

RECORD_KEYS = {
    "config",
    "val_mean_abs",
    "test_mean_abs",
    "test_max_abs",
    "bounded_10x",
    "long_max_dev",
    "fit_time",
    "cpu_time",
    "test_pykoop_score",
}


def _script():
    return load_script("bench_vs_pykoop")


@pytest.fixture(scope="module")
def quick_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert (
        _script().main(
            ["--quick", "--seeds", "0", "--protocols", "paper", "--out", str(out), "--n-jobs", "1"]
        )
        == 0
    )
    return out, json.loads((out / "paper_seed0.json").read_text())


def test_json_shape(quick_case):
    out, case = quick_case
    assert (case["protocol"], case["seed"], case["quick"]) == ("paper", 0, True)
    assert set(case["methods"]) == set(METHODS + REFIT_METHODS)
    for name, rec in case["methods"].items():
        assert RECORD_KEYS <= set(rec), name
        assert isinstance(rec["bounded_10x"], bool)
        assert rec["fit_time"] >= 0
    assert case["methods"]["pykoop_relifted"]["config"]["relift_state"] is True
    assert case["methods"]["pykoop_lifted"]["config"]["relift_state"] is False
    for k in PYKOOP_METHODS:
        lifting = case["methods"][k]["config"]["lifting"]
        assert ("bilinear" in k) == (lifting == "bilinear"), k
    assert case["methods"]["ours"]["config"]["selected_as"] in ("stable", "least_diverging")
    ours = case["methods"]["ours"]["test_mean_abs"]
    pk = min(case["methods"][k]["test_mean_abs"] for k in PYKOOP_METHODS)
    assert case["ratio"] == pytest.approx(ours / pk)
    best = min(PYKOOP_METHODS, key=lambda k: case["methods"][k]["test_mean_abs"])
    assert case["best_pykoop"]["selected"].startswith(case["methods"][best]["config"]["lifting"])
    scores = [case["methods"][k]["test_pykoop_score"] for k in PYKOOP_METHODS]
    assert case["pykoop_score_ahead"] == all(
        case["methods"]["ours"]["test_pykoop_score"] > (v if v is not None else -np.inf)
        for v in scores
    )
    cpu = case["cpu"]  # --n-jobs 1: our sweep's CPU seconds are measured in this process
    assert cpu["ours"] > 0 and cpu["pykoop_grid"] > 0
    assert cpu["ratio"] == pytest.approx(cpu["ours"] / cpu["pykoop_grid"])
    for k in PYKOOP_METHODS:  # each lifting's grid is counted once
        assert case["methods"][k]["cpu_time"] <= cpu["pykoop_grid"]
    for name in REFIT_METHODS:  # refitted on train + validation (ours: if it passes the rule)
        refit = case["methods"][name]["config"]["refit"]
        assert refit == "train+validation" or (name == "ours_refit" and refit.startswith("train"))
    assert case["methods"]["ours_refit"]["bounded_10x"] or refit != "train+validation"
    assert case["methods"]["ours"]["n_checked"] >= 1
    assert set(case["subgrids"]) == set(SUBGRIDS)
    low_p = case["subgrids"]["p <= 3"]  # the quick grid has p <= 3 only: the same model
    assert low_p["same_as_default"]
    assert low_p["selected"]["test_mean_abs"] == case["methods"]["ours"]["test_mean_abs"]
    assert "| default |" in (out / "summary.md").read_text()
    assert case["data"]["train"]["n_rollouts"] == 3
    assert "| paper | 1 |" in (out / "summary.md").read_text()


def test_resume_reads_the_cached_case(quick_case, capsys):
    out, _ = quick_case
    _script().main(["--quick", "--seeds", "0", "--protocols", "paper", "--out", str(out)])
    assert "(cached)" in capsys.readouterr().out


def test_selection_uses_validation_only(quick_case):
    """Replacing the test rollouts by noise changes no selected configuration."""
    _, case = quick_case
    data = protocol_data("paper", 0, quick=True)
    rng = np.random.default_rng(1)
    data["test"] = [
        (s + rng.normal(0, 1, s.shape), rng.uniform(-1, 1, u.shape), dt)
        for s, u, dt in data["test"]
    ]
    noisy = json.loads(json.dumps(run_case(data, quick=True, n_jobs=1)))
    for name in METHODS + REFIT_METHODS:
        want, got = case["methods"][name], noisy["methods"][name]
        assert got["config"] == want["config"], name
        assert got["val_mean_abs"] == pytest.approx(want["val_mean_abs"], rel=1e-9), name
        assert got["test_mean_abs"] != want["test_mean_abs"], name  # the noise is scored


def test_protocols():
    large = protocol_data("large", 0, quick=True)
    for s, _, _ in large["train"] + large["validation"] + large["test"]:
        assert np.max(np.abs(s[:, 2] - np.pi)) <= LARGE_SWING_LIMIT
    up = protocol_data("upright", 0, quick=True)
    assert all(math.isclose(dt, 0.01) for _, _, dt in up["train"])
    assert max(abs(s[0, 2]) for s, _, _ in up["train"]) <= 0.25
    with pytest.raises(ValueError, match="unknown protocol"):
        protocol_data("nope", 0)


def test_cross_validated_methods_ignore_the_test_rollouts():
    """Every method cross-validated on the same folds; the test rollouts enter only the scores."""
    from koopman_pendulum.bench.cross_validation import CV_METHODS, run_cv_case

    data = protocol_data("upright", 0, quick=True)
    case = run_cv_case(data, folds=2, quick=True)
    assert set(case["methods"]) == set(CV_METHODS) and case["fold_check"] is True
    ours = case["methods"]["ours_cv"]
    assert ours["config"]["folds"] == 2 and ours["config"]["selected_as"] == "stable"
    pk = min(case["methods"][k + "_cv"]["test_mean_abs"] for k in PYKOOP_METHODS)
    assert case["ratio_cv"] == pytest.approx(ours["test_mean_abs"] / pk)
    rng = np.random.default_rng(2)
    data["test"] = [(s + rng.normal(0, 1, s.shape), u, dt) for s, u, dt in data["test"]]
    noisy = run_cv_case(data, folds=2, quick=True)
    for name in CV_METHODS:
        assert noisy["methods"][name]["config"] == case["methods"][name]["config"], name
        assert noisy["methods"][name]["test_mean_abs"] != case["methods"][name]["test_mean_abs"]


def test_cv_aggregate_selects_every_method_from_the_same_fold_errors():
    """Another aggregate re-selects the baselines from their recorded fold errors (reused, not
    recomputed) and ranks ours the same way."""
    from koopman_models.selection.cv import aggregate_fold_errors
    from koopman_pendulum.bench.cross_validation import run_cv_case
    from koopman_pendulum.bench.methods import pykoop_method
    from koopman_pendulum.bench.pykoop_pipelines import LIFTINGS

    data = protocol_data("upright", 0, quick=True)
    base = run_cv_case(data, folds=2, quick=True)
    rec = base["fold_errors"]["pykoop"]
    assert np.array(rec["errors"]["pykoop_relifted"]).shape == (2, len(rec["options"]))
    case = run_cv_case(data, folds=2, quick=True, aggregate="log_mean", reuse=base["fold_errors"])
    assert case["fold_errors"] == base["fold_errors"]  # the same seconds: reused
    for predictor in ("pykoop_relifted", "pykoop_lifted"):
        errors = np.array(rec["errors"][predictor])
        for lifting in LIFTINGS:  # each lifting selected among its own options
            cols = [j for j, o in enumerate(rec["options"]) if o[0] == lifting]
            score = aggregate_fold_errors(errors[:, cols], "log_mean")
            name = pykoop_method(lifting, predictor == "pykoop_relifted")
            cfg = case["methods"][name + "_cv"]["config"]
            want = rec["options"][cols[int(np.argmin(score))]]
            assert [cfg["lifting"], cfg["order"], cfg["alpha"]] == want
            assert cfg["aggregate"] == "log_mean"
    dmd = base["fold_errors"]["dmd"]
    score = aggregate_fold_errors(np.array(dmd["errors"]["dmd"]), "log_mean")
    assert case["methods"]["dmd_cv"]["config"]["alpha"] == dmd["options"][int(np.argmin(score))]
    assert case["methods"]["ours_cv"]["config"]["aggregate"] == "log_mean"
    # fold errors of other options are not taken: computed again
    other = {"pykoop": {**rec, "options": rec["options"][:1]}}
    again = run_cv_case(data, folds=2, quick=True, reuse=other)
    assert again["fold_errors"]["pykoop"]["options"] == rec["options"]


def test_mirror_cases_are_kept_apart_from_plain_ones(quick_case, tmp_path, capsys):
    """``--symmetry mirror`` recomputes a case run without it (never reads it from the cache),
    records the prior, and gives pykoop the same mirrored training data as ours."""
    import shutil

    from koopman_pendulum.bench.methods import pykoop_fit, pykoop_predictor, with_mirrors
    from pendulum_env.constants import MIRROR_SYMMETRY as MIRROR

    src, plain = quick_case
    assert plain["symmetry"] == "none"
    out = tmp_path / "bench"
    shutil.copytree(src, out)
    argv = ["--quick", "--seeds", "0", "--protocols", "paper", "--out", str(out), "--n-jobs", "1"]
    capsys.readouterr()
    assert _script().main([*argv, "--symmetry", "mirror"]) == 0
    assert "(cached)" not in capsys.readouterr().out
    case = json.loads((out / "paper_seed0.json").read_text())
    assert case["symmetry"] == "mirror"
    assert _script().main([*argv, "--symmetry", "mirror"]) == 0
    assert "(cached)" in capsys.readouterr().out
    train = protocol_data("paper", 0, quick=True)["train"]
    x0, u = train[0][0][0], train[0][1]
    a = pykoop_predictor(pykoop_fit(train, 2, 0.0, MIRROR), True)(x0, u)
    b = pykoop_predictor(pykoop_fit(with_mirrors(train, MIRROR), 2, 0.0), True)(x0, u)
    np.testing.assert_allclose(a, b)


def test_cells_on_a_dask_cluster_match_the_local_run(quick_case, tmp_path):
    """``--scheduler``: the cell runs as a task on a worker (recorded in its JSON) and selects
    and scores as the in-process run does."""
    distributed = pytest.importorskip("distributed")
    _, local = quick_case
    out = tmp_path / "dask"
    argv = ["--quick", "--seeds", "0", "--protocols", "paper", "--out", str(out)]
    cluster = distributed.LocalCluster(
        n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None
    )
    try:
        assert _script().main([*argv, "--scheduler", cluster.scheduler_address]) == 0
    finally:
        cluster.close()
    case = json.loads((out / "paper_seed0.json").read_text())
    assert case["worker"].startswith("tcp://")
    for name in METHODS + REFIT_METHODS:
        assert case["methods"][name]["config"] == local["methods"][name]["config"], name
        want = local["methods"][name]["test_mean_abs"]
        assert case["methods"][name]["test_mean_abs"] == pytest.approx(want, rel=1e-9), name


def test_an_unreachable_scheduler_is_one_line_and_exit_code_2(tmp_path, capsys):
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    argv = ["--quick", "--seeds", "0", "--protocols", "paper", "--out", str(tmp_path)]
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = _script().main([*argv, "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cannot reach the Dask scheduler" in err[0]
    assert not list(tmp_path.glob("*.json"))
