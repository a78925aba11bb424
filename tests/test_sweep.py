"""Sweep: deduplication, stability-aware selection, table output, joblib determinism."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from _pendulum_data import make_dataset

from koopman_models.selection.sweep import TABLE_COLUMNS, sweep

Q = [0.3, 0.5, 0.7, 0.9, 1.1, 1.3]


@pytest.fixture(scope="module")
def data() -> dict:
    return make_dataset(0)


@pytest.fixture(scope="module")
def jacobi(data: dict):
    return sweep(
        data["train"],
        data["validation"],
        families=["jacobi"],
        p=[2, 3, 5],
        q=Q,
        family_params={"jacobi": {"a": 5, "b": 3}},
        inputs="linear",
        predictor="lifted",
        progress=False,
    )


def test_dedup_fits_each_distinct_index_set_once(jacobi) -> None:
    # DESIGN.md: n = 4, p ∈ {2, 3, 5}, the q grid -> exactly 12 distinct sets.
    assert jacobi.n_fits == 12
    assert len(jacobi.rows) == 18
    sizes = sorted(r["n_initial"] for r in jacobi.table)
    assert sizes == [5, 9, 11, 15, 17, 23, 31, 32, 39, 70, 122, 172]
    for row in jacobi.rows:  # every grid point points at the row of its basis
        assert jacobi.table[row["id"]]["n_initial"] == row["n_initial"]
    assert sum(r["n_grid_points"] for r in jacobi.table) == 18


def test_selection_never_picks_an_unstable_model(jacobi) -> None:
    best = jacobi.best_row
    assert best is not None and best["selected"] and best["stable"]
    assert best["spectral_radius"] <= 1 + 1e-3
    assert sum(r["selected"] for r in jacobi.table) == 1
    stable = [r for r in jacobi.table if r["stable"]]
    assert best["val_mean_abs"] == min(r["val_mean_abs"] for r in stable)
    assert any(not r["stable"] for r in jacobi.table)
    assert np.isclose(
        jacobi.best.score(make_dataset(0)["validation"])["mean_abs"], best["val_mean_abs"]
    )
    for r in jacobi.table:
        if r["status"] == "unstable":
            assert r["spectral_radius"] > 1 + 1e-3


def test_unstable_model_with_the_smallest_short_horizon_error_loses(data, monkeypatch) -> None:
    import koopman_models.selection.sweep as run_mod

    real = run_mod.evaluate_group

    def fake(cfgs, *args):
        out = []
        for cfg, (row, extra, model) in zip(cfgs, real(cfgs, *args), strict=True):
            if cfg["p"] == 3:  # pretend: the best short-horizon error, but unstable
                row.update(val_mean_abs=1e-6, spectral_radius=1.2, status="unstable", stable=False)
            elif cfg["p"] == 4:  # pretend: stable spectrum, diverging extended rollout
                row.update(val_mean_abs=2e-6, long_max_dev=1e9, status="diverged", stable=False)
            out.append((row, extra, model))
        return out

    monkeypatch.setattr(run_mod, "evaluate_group", fake)
    res = sweep(
        data["train"],
        data["validation"],
        families=["legendre"],
        p=[2, 3, 4],
        q=[0.5],
        trig=[2],
        progress=False,
    )
    assert res.best_row is not None and res.best_row["p"] == 2
    assert res.best.p == 2


def test_table_csv_and_markdown(jacobi, tmp_path) -> None:
    path = jacobi.to_csv(tmp_path / "sweep.csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == TABLE_COLUMNS
    assert len(rows) == 1 + jacobi.n_fits
    assert all(len(r) == len(TABLE_COLUMNS) for r in rows)
    md = jacobi.to_markdown().splitlines()
    assert len(md) == 2 + jacobi.n_fits
    assert len({line.count("|") for line in md}) == 1
    assert "0.3;0.5;0.7;0.9" in md[2]  # all q giving the first basis


def _strip(table: list[dict]) -> list[dict]:
    def norm(v):  # NaN (rollout not run) compares unequal to itself
        return "nan" if isinstance(v, float) and np.isnan(v) else v

    return [{k: norm(v) for k, v in r.items() if k != "fit_time"} for r in table]


@pytest.mark.slow
def test_n_jobs_2_gives_the_same_table(data) -> None:
    kw = dict(families=["legendre", "hermite"], p=[2, 3], q=[0.5, 1.1], trig=[2], progress=False)
    one = sweep(data["train"], data["validation"], n_jobs=1, **kw)
    two = sweep(data["train"], data["validation"], n_jobs=2, keep_models=True, **kw)
    assert _strip(one.table) == _strip(two.table)
    assert one.best_row["id"] == two.best_row["id"]
    # Models fitted in worker processes come back whole (families, embeddings, scalings pickle).
    assert set(two.models) == {row["id"] for row in two.table if row["status"] != "error"}
    np.testing.assert_array_equal(two.best.A, one.best.A)


def test_every_fit_failing_raises_with_the_errors(data) -> None:
    with pytest.raises(ValueError, match=r"every fit of the sweep .* failed: .*too few"):
        sweep(
            data["train"][:1],
            data["validation"],
            families=["legendre"],
            p=[5],
            q=[1.3],
            trig=[2],
            progress=False,
        )


def test_bad_arguments(data) -> None:
    tr, va = data["train"], data["validation"]
    with pytest.raises(ValueError, match="validation"):
        sweep(tr, None)
    with pytest.raises(ValueError, match="empty sweep grid"):
        sweep(tr, va, p=[], progress=False)
    with pytest.raises(ValueError, match="criterion"):
        sweep(tr, va, criterion="r2", progress=False)
    with pytest.raises(ValueError, match="family_params"):
        sweep(tr, va, families=["legendre"], family_params={"jacobi": {"a": 1}}, progress=False)
    with pytest.raises(ValueError, match="unknown polynomial family 'zernike'"):
        sweep(tr, va, families=["legendre", "zernike"], progress=False)
    with pytest.raises(ValueError, match="gegenbauer"):
        sweep(tr, va, families=["gegenbauer"], family_params={"gegenbauer": {"alpha": -1}})
    with pytest.raises(ValueError, match="states"):
        sweep(tr, [(np.zeros((5, 2)), np.zeros((4, 1)), 0.01)], progress=False)


@pytest.mark.parametrize(("option", "value"), [("prune", "bogus"), ("stabilize", "magic")])
def test_unknown_option_values_fail_the_sweep_up_front(option, value, monkeypatch):
    import koopman_models.selection.sweep as bs
    import koopman_models.selection.sweep as run_mod

    def no_fit(*args, **kwargs):  # refused before any fit
        raise AssertionError("a candidate was fitted")

    monkeypatch.setattr(run_mod, "evaluate_group", no_fit)
    rng = np.random.default_rng(0)
    traj = [(rng.standard_normal((30, 2)), rng.standard_normal((29, 1)), 0.1) for _ in range(2)]
    with pytest.raises(ValueError, match=f"{option} must be None or one of .*'{value}'"):
        bs.sweep(traj[:1], traj[1:], families=["legendre"], p=[2], **{option: [value]})


def test_the_plan_is_the_sweep_grid_with_nothing_fitted(data, monkeypatch) -> None:
    import koopman_models.pq_edmd as pq_edmd
    from koopman_models.selection.sweep import run_sweep, sweep_plan

    def no_fit(*args, **kwargs):
        raise AssertionError("a plan fits nothing")

    with monkeypatch.context() as m:
        m.setattr(pq_edmd.PQEDMD, "fit", no_fit)
        plan = sweep_plan(4, families=["legendre", "hermite"], p=[2, 3], q=[1.0], trig=[2])
    assert plan.settings()["families"] == ("legendre", "hermite")
    res = run_sweep(plan, data["train"], data["validation"], progress=False)
    direct = sweep(data["train"], data["validation"], families=["legendre", "hermite"], p=[2, 3],
                   q=[1.0], trig=[2], progress=False)  # fmt: skip
    assert len(plan.candidates) == len(plan.configs) == len(direct.table)
    assert res.best_row["id"] == direct.best_row["id"]
    assert _strip(res.table) == _strip(direct.table)
    with pytest.raises(ValueError, match="sweep_plan"):
        sweep_plan(4, famlies=["legendre"])
    with pytest.raises(ValueError, match="the plan is for 3 states"):
        run_sweep(sweep_plan(3, families=["legendre"], p=[2]), data["train"], data["validation"])
