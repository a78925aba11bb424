"""Fits, scores and sweeps of a :class:`~koopman_models.io.store.TrajectoryStore` give the
numbers of the same rollouts held in memory; predictions and stress rollouts run in batches."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models import PQEDMD
from koopman_models.data import as_trajectories
from koopman_models.io.store import StoreWriter
from koopman_models.predict import rollout
from koopman_models.predict.metrics import ErrorTotals, trajectory_errors
from koopman_models.selection import candidate
from koopman_models.selection.candidate import StabilityRule, StressRollouts
from koopman_models.selection.sweep import sweep
from tests._pendulum_data import make_dataset


def _store(path, trajs):
    with StoreWriter(path, trajs[0][0].shape[1], trajs[0][1].shape[1], trajs[0][2]) as w:
        for x, u, _ in trajs:
            w.append(x, u)
    return w.store()


@pytest.fixture(scope="module")
def data():
    return make_dataset(0)


@pytest.fixture
def stores(tmp_path, data):
    return {k: _store(tmp_path / k, v) for k, v in data.items()}


def _windows(store, width):
    return store.windows([(e, a, a + width) for e in range(len(store))
                          for a in range(0, int(store.n_steps[e]) - width + 1, width)])  # fmt: skip


@pytest.mark.parametrize(
    "kw",
    [
        dict(family="legendre", p=3, q=1.0, trig=[2], stabilize="clip"),
        dict(family="legendre", p=3, q=1.0, trig=[2], inputs="bilinear", symmetry="mirror"),
    ],
    ids=["clip", "bilinear-mirror"],
)
def test_a_blocked_fit_of_a_store_is_the_blocked_fit_of_its_arrays(data, stores, kw):
    kw = dict(kw)
    if kw.pop("symmetry", None):
        kw["symmetry"] = ((-1.0,) * 4, (-1.0,))
    ref = PQEDMD(**kw).fit(data["train"], block_rows=97)
    got = PQEDMD(**kw).fit(stores["train"], block_rows=97)
    for name in ("A_", "B_", "N_", "C_", "t_range_"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert got.n_samples_ == ref.n_samples_
    # the in-memory fit of a store loads it: the in-memory fit of the arrays
    kw.pop("stabilize", None)
    mem = PQEDMD(**kw).fit(stores["train"])
    np.testing.assert_array_equal(mem.A_, PQEDMD(**kw).fit(data["train"]).A_)


def _assert_same_scores(got, want):
    assert got.keys() == want.keys()
    for key, value in want.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)


@pytest.mark.parametrize("predictor", ["lifted", "relifted"])
def test_scores_of_a_store_in_batches_equal_the_scores_of_the_arrays(
    data, stores, monkeypatch, predictor
):
    model = PQEDMD(family="legendre", p=3, q=1.0, trig=[2], predictor=predictor)
    model.set_params(relift_margin=0.25)
    model.fit(data["train"])
    windows = _windows(stores["validation"], 20)
    arrays = windows.load()
    whole = model.score(arrays)
    _assert_same_scores(model.score(windows), whole)
    # batches of a few windows: the same predictions, the sums added per batch
    per_window = 21 * (model.A_.shape[0] + rollout.STATE_COPIES * 4)
    monkeypatch.setattr(rollout.prediction_batches, "__defaults__", (3 * per_window,))
    sizes = [len(s) for s, _ in rollout.prediction_batches(model, windows)]
    assert sizes[:-1] == [3] * (len(sizes) - 1) and sum(sizes) == len(arrays) > 6
    batched = model.score(windows)
    for key in ("mean_abs", "max_abs", "rmse", "per_state_mean", "per_state_rmse"):
        np.testing.assert_allclose(batched[key], whole[key], rtol=1e-12, atol=0, err_msg=key)
    # a window alone in its batch (the last) takes matrix-vector products: other roundings
    np.testing.assert_allclose(batched["per_trajectory"], whole["per_trajectory"], rtol=1e-8)
    assert batched["n_samples"] == whole["n_samples"] and batched["finite"]


def test_error_totals_of_one_batch_are_trajectory_errors_and_of_several_their_sums():
    rng = np.random.default_rng(3)
    x, p = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    p[7, 1] = np.inf
    one = ErrorTotals([1])
    one.add(x, p)
    want = trajectory_errors(x, p, angle_states=[1])
    got = one.result()
    assert got.keys() == want.keys()
    for k in want:
        np.testing.assert_array_equal(got[k], want[k])
    parts = ErrorTotals()
    for a in range(0, 50, 20):
        parts.add(x[a : a + 20], x[a : a + 20] + 0.5)
    assert parts.result()["mean_abs"] == pytest.approx(0.5, rel=1e-15)
    assert parts.result()["n_samples"] == 50
    with pytest.raises(ValueError, match="no samples"):
        ErrorTotals().result()


def test_stress_rollouts_of_a_store_and_in_batches_give_the_same_deviations(
    data, stores, monkeypatch
):
    model = PQEDMD(family="legendre", p=3, q=1.0, trig=[2], predictor="relifted").fit(data["train"])
    ref = StabilityRule.for_data(
        as_trajectories(data["train"]), as_trajectories(data["validation"])
    )
    got = StabilityRule.for_data(stores["train"], stores["validation"])
    np.testing.assert_array_equal(got.center, ref.center)
    np.testing.assert_array_equal(got.width, ref.width)
    np.testing.assert_array_equal(got.stress.inputs, ref.stress.inputs)
    assert got.stress.labels == ref.stress.labels
    dev = ref.stress.deviations(model, ref.center, ref.width)
    np.testing.assert_array_equal(got.stress.deviations(model, got.center, got.width), dev)
    # batches of 3 rollouts: each batch's inputs are those rows of the whole batch
    monkeypatch.setattr(candidate, "STRESS_BATCH_FLOATS", 3 * 2451 * model.A_.shape[0])
    batches = got.stress._batches(model, 1)
    assert len(batches) == 5
    for sl in batches:
        np.testing.assert_array_equal(got.stress.batch_inputs(sl), ref.stress.inputs[sl])


def test_a_blocked_sweep_of_stores_selects_the_model_of_the_arrays(data, stores):
    grid = dict(families=["legendre"], p=[2, 3], q=[1.0], trig=[2], stabilize=[None, "clip"])
    val = _windows(stores["validation"], 100)
    ref = sweep(data["train"], val.load(), progress=False, fit_kw={"block_rows": 300}, **grid)
    got = sweep(stores["train"], val, progress=False, fit_kw={"block_rows": 300}, **grid)
    assert got.best_row["id"] == ref.best_row["id"]
    for a, b in zip(got.table, ref.table, strict=True):
        for key in ("status", "val_mean_abs", "val_max_abs", "spectral_radius", "long_max_dev"):
            assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key
    np.testing.assert_array_equal(got.best.A_, ref.best.A_)


def test_stored_stress_rollouts_hold_no_tiled_inputs(stores):
    st = StressRollouts.build(stores["train"], stores["validation"], ["validation", "train"])
    lengths = [*stores["validation"].n_steps, *stores["train"].n_steps]
    assert st.x0.shape == (7, 4) and st.n_steps.tolist() == [10 * n for n in lengths]
    assert not any(isinstance(v, np.ndarray) and v.ndim == 3 for v in vars(st).values())
