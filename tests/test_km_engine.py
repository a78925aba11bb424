"""The selection engine's public pieces: make_model, extra_scores, select_best, load_model, dt."""

from __future__ import annotations

import functools
import math
import os

import numpy as np
import pytest
from _pendulum_data import make_dataset

from koopman_models import PQEDMD, load_model, make_model, select_best, sweep
from koopman_models.io.files import invalid_file


@pytest.fixture(scope="module")
def data() -> dict:
    return make_dataset(0)


def _test_scores(model, row, *, test):
    """Held-out scores added to a sweep row (module level: picklable for joblib)."""
    score = model.score(test)
    return {"test_mean_abs": float(score["mean_abs"]), "seen_status": row["status"]}


@pytest.fixture(scope="module")
def swept(data: dict):
    hook = functools.partial(_test_scores, test=data["test"])
    return sweep(
        data["train"],
        data["validation"],
        families=["legendre", "laguerre"],
        p=[2, 3],
        q=[0.7, 1.1],
        trig=[2],
        stabilize=[None, "clip"],
        keep_models=True,
        progress=False,
        extra_scores=hook,
    )


# -- make_model ------------------------------------------------------------------------------


def test_make_model_equals_what_the_sweep_fits(swept, data) -> None:
    assert len(swept.configs) == len(swept.table)
    for row, cfg in zip(swept.table, swept.configs, strict=True):
        model = swept.models[row["id"]]
        refit = make_model(cfg).fit(data["train"])
        assert refit.get_params() == model.get_params()
        assert np.array_equal(refit.A, model.A) and np.array_equal(refit.C, model.C)


def test_make_model_defaults_and_errors() -> None:
    model = make_model({"family": "hermite", "p": 3, "full_tensor": True, "q": None})
    assert model.q == 1.0 and model.full_tensor is True
    assert make_model({"family": "legendre", "p": 2, "alpha": 1}).alpha == 1.0
    assert make_model({"family": "legendre", "p": 2, "scaling": "none"}).scaling == "none"
    with pytest.raises(ValueError, match="needs"):
        make_model({"p": 2})
    with pytest.raises(ValueError, match="unknown model configuration keys"):
        make_model({"family": "legendre", "p": 2, "n_initial": 5})


def test_full_tensor_sweep_runs(data) -> None:
    res = sweep(data["train"], data["validation"], families=["legendre"], p=[1, 2],
                full_tensor=True, inputs="linear", predictor="lifted", progress=False)  # fmt: skip
    assert res.n_fits == 2 and all(r["q"] is None for r in res.table)


# -- extra_scores ----------------------------------------------------------------------------


@pytest.mark.slow
def test_extra_scores_land_in_every_fitted_row(swept) -> None:
    fitted = [r for r in swept.table if r["status"] != "error"]
    assert fitted and any(not r["stable"] for r in fitted)  # unstable rows scored too
    for row in fitted:
        model = swept.models[row["id"]]
        assert row["seen_status"] == row["status"]
        assert row["test_mean_abs"] == float(model.score(make_dataset(0)["test"])["mean_abs"])


@pytest.mark.slow
def test_extra_scores_same_with_workers(swept, data) -> None:
    hook = functools.partial(_test_scores, test=data["test"])
    par = sweep(data["train"], data["validation"], families=["legendre", "laguerre"], p=[2, 3],
                q=[0.7, 1.1], trig=[2], stabilize=[None, "clip"], progress=False, n_jobs=2,
                extra_scores=hook)  # fmt: skip
    for a, b in zip(swept.table, par.table, strict=True):
        assert a["test_mean_abs"] == b["test_mean_abs"]
        assert a["val_mean_abs"] == b["val_mean_abs"]
    assert par.best_row["id"] == swept.best_row["id"]


def _clashing(model, row):
    return {"stable": True}


def _not_a_mapping(model, row):
    return [1.0]


@pytest.mark.parametrize("hook, match", [(_clashing, "own columns"), (_not_a_mapping, "mapping")])
def test_bad_extra_scores_refused(data, hook, match) -> None:
    with pytest.raises(ValueError, match=match):
        sweep(data["train"], data["validation"], families=["legendre"], p=[2], q=[1.0],
              progress=False, extra_scores=hook)  # fmt: skip
    with pytest.raises(ValueError, match="callable"):
        sweep(data["train"], data["validation"], families=["legendre"], p=[2], q=[1.0],
              progress=False, extra_scores=3)  # fmt: skip


# -- select_best -----------------------------------------------------------------------------


def test_select_best_is_the_sweeps_rule(swept) -> None:
    assert select_best(swept.table) is swept.best_row
    assert swept.best_row["selected"]


def test_select_best_ties_unstable_and_fallback() -> None:
    rows = [
        {"id": 0, "stable": False, "val_mean_abs": 0.01, "val_max_abs": 0.1},
        {"id": 1, "stable": True, "val_mean_abs": 0.2, "val_max_abs": 0.3},
        {"id": 2, "stable": True, "val_mean_abs": 0.2, "val_max_abs": 0.2},
        {"id": 3, "stable": True, "val_mean_abs": math.inf, "val_max_abs": 0.0},
        {"id": 4, "stable": True, "val_mean_abs": math.nan, "val_max_abs": math.nan},
    ]
    assert select_best(rows)["id"] == 1  # tie: the first
    assert select_best(rows, "max_abs")["id"] == 3
    assert select_best(rows[:1]) is None
    assert select_best(rows[:1], fallback_unstable=True)["id"] == 0
    assert select_best(rows, fallback_unstable=True)["id"] == 1  # stable rows first
    assert (
        select_best([{"stable": False, "val_mean_abs": math.inf}], fallback_unstable=True) is None
    )
    assert select_best([]) is None
    with pytest.raises(ValueError, match="criterion"):
        select_best(rows, "rmse")


# -- load_model ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(data: dict) -> PQEDMD:
    return PQEDMD(p=2, trig=[2]).fit(data["train"])


def test_load_model_accepts_models_and_paths(fitted, tmp_path) -> None:
    assert load_model(fitted) is fitted
    path = fitted.save(tmp_path / "m.npz")
    for source in (path, str(path)):
        loaded = load_model(source)
        assert np.array_equal(loaded.A, fitted.A)


def test_load_model_errors(fitted, tmp_path, data) -> None:
    with pytest.raises(ValueError, match="fitted PQEDMD"):
        load_model(PQEDMD())
    with pytest.raises(ValueError, match="fitted PQEDMD"):
        load_model(object())
    with pytest.raises(FileNotFoundError, match="no such model file"):
        load_model(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a model")
    with pytest.raises(ValueError, match=r"garbage\.npz"):
        load_model(garbage)
    # No inputs: refused unless require_inputs=False.
    no_inputs = PQEDMD(p=2, trig=[2]).fit(data["train"])  # made autonomous by hand
    no_inputs.B_ = np.zeros((no_inputs.A_.shape[0], 0))
    no_inputs.N_ = np.zeros((0, *no_inputs.A_.shape))
    no_inputs.n_inputs_ = 0
    path = no_inputs.save(tmp_path / "autonomous.npz")
    with pytest.raises(ValueError, match=r"no inputs .*autonomous\.npz"):
        load_model(path)
    assert load_model(path, require_inputs=False).n_inputs_ == 0
    # Inconsistent matrices on an object.
    broken = PQEDMD(p=2, trig=[2]).fit(data["train"])
    broken.B_ = broken.B_[:-1]
    with pytest.raises(ValueError, match="inconsistent model matrices"):
        load_model(broken)
    broken = PQEDMD(p=2, trig=[2]).fit(data["train"])
    broken.C_ = broken.C_[:, :-1]
    with pytest.raises(ValueError, match="inconsistent model matrices"):
        load_model(broken)


# -- dt -------------------------------------------------------------------------------------


def test_score_and_sweep_refuse_another_dt(fitted, data) -> None:
    other = [(s, u, 0.02) for s, u, _ in data["validation"]]
    with pytest.raises(ValueError, match=r"dt=0\.02 s.*dt=0\.01 s"):
        fitted.score(other)
    with pytest.raises(ValueError, match=r"validation has dt=0\.02 s, train has dt=0\.01 s"):
        sweep(data["train"], other, families=["legendre"], p=[2], q=[1.0], progress=False)


def test_save_is_atomic(fitted, tmp_path, monkeypatch) -> None:
    path = fitted.save(tmp_path / "m.npz")
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", fail)
    with pytest.raises(OSError, match="disk full"):
        fitted.save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["m.npz"]  # no temporary file left


@pytest.mark.parametrize("bad_dt", [-1.0, "fast", None, 0.0])
def test_bad_dt_in_a_file_refused(fitted, tmp_path, bad_dt) -> None:
    import json

    path = fitted.save(tmp_path / "m.npz")
    with np.load(path) as npz:
        members = {k: npz[k] for k in npz.files}
    cfg = json.loads(str(members["__config__"]))
    cfg["attributes"]["dt_"] = bad_dt
    members["__config__"] = np.array(json.dumps(cfg))
    edited = tmp_path / "edited.npz"
    np.savez(edited, **members)
    with pytest.raises(ValueError, match=r"edited\.npz.*dt_"):
        PQEDMD.load(edited)


def test_invalid_file_names_the_path() -> None:
    assert "some/file.npz" in str(invalid_file("some/file.npz", "broken"))
