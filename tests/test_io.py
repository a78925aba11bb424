"""Versioned .npz persistence (koopman_models.io.files)."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from _map_data import random_input_rollouts

from koopman_models import io
from koopman_models.data import Trajectory
from koopman_models.pq_edmd import PQEDMD


def _step(x: np.ndarray, u: float) -> list[float]:
    a, b, th = x
    return [0.9 * a + 0.1 * np.sin(th), 0.8 * b + 0.2 * u, th + 0.1 * a]


def _data(seed: int = 0, n_traj: int = 3, T: int = 60) -> list[Trajectory]:
    return random_input_rollouts(_step, 3, n_traj, T, seed)


MODELS = [
    {"family": "jacobi", "p": 3, "q": 0.8, "family_params": {"a": 5, "b": 3}},
    {"family": "laguerre", "p": 3, "q": 1.0, "trig": [2], "prune": "robust"},
    {"family": "hermite", "p": 3, "q": 1.0, "trig": [2], "trig_mode": "replace"},
    {"family": "legendre", "p": 2, "full_tensor": True, "scaling": "standard", "alpha": 1e-6},
    {"family": "chebyshev_t", "p": 2, "q": 1.0, "functions": {"e": (0, "exp")}},
    {"family": "gegenbauer", "indices": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])},
    {"family": "legendre", "p": 3, "q": 0.9, "trig": [2], "stabilize": "clip"},
]


@pytest.mark.parametrize("kwargs", MODELS)
def test_round_trip_bit_for_bit(kwargs, tmp_path):
    data = _data()
    model = PQEDMD(**kwargs).fit(data)
    path = model.save(tmp_path / "model.npz")
    loaded = PQEDMD.load(path)
    for name in ("A", "B", "C"):
        a, b = getattr(model, name), getattr(loaded, name)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.array_equal(model.indices_, loaded.indices_)
    assert np.array_equal(model.indices_initial_, loaded.indices_initial_)
    for key in ("dependent", "pruned"):
        assert np.array_equal(model.dropped_[key], loaded.dropped_[key])
    assert np.array_equal(model.scaling_.scale_, loaded.scaling_.scale_)
    assert np.array_equal(model.scaling_.offset_, loaded.scaling_.offset_)
    assert loaded.get_params().keys() == model.get_params().keys()
    for key in ("recovery_", "n_states_", "n_inputs_", "dt_", "constant_index_", "basis_size_"):
        assert getattr(loaded, key) == getattr(model, key)
    test = _data(seed=3, n_traj=1)[0]
    p1 = model.predict(test.states[0], test.inputs)
    p2 = loaded.predict(test.states[0], test.inputs)
    assert np.array_equal(p1, p2)  # bit for bit
    assert np.array_equal(model.lift(test.states), loaded.lift(test.states))
    assert np.array_equal(model.lift_jacobian(test.states), loaded.lift_jacobian(test.states))
    s1, s2 = model.score([test]), loaded.score([test])
    assert (s1["mean_abs"], s1["max_abs"]) == (s2["mean_abs"], s2["max_abs"])


def test_suffix_added_and_no_pickle(tmp_path):
    model = PQEDMD(p=2).fit(_data())
    path = model.save(tmp_path / "m")
    assert path.name == "m.npz" and path.exists()
    with np.load(path, allow_pickle=False) as npz:  # every member readable without pickle
        assert "__config__" in npz.files
        for name in npz.files:
            assert npz[name].dtype != object
        config = json.loads(str(npz["__config__"]))
    assert config["format"] == io.FORMAT_NAME and config["version"] == io.FORMAT_VERSION


def test_callable_embedding_cannot_be_saved(tmp_path):
    model = PQEDMD(p=2, functions={"f": (0, np.tanh)}).fit(_data())
    with pytest.raises(ValueError, match="callable"):
        model.save(tmp_path / "m.npz")


def _rewrite(path, tmp_path, *, config=None, drop=None, replace=None):
    with np.load(path, allow_pickle=False) as npz:
        members = {name: npz[name] for name in npz.files}
    if config is not None:
        cfg = json.loads(str(members["__config__"]))
        config(cfg)
        members["__config__"] = np.array(json.dumps(cfg))
    if drop:
        del members[drop]
    if replace:
        members.update(replace)
    out = tmp_path / "edited.npz"
    np.savez(out, **members)
    return out


@pytest.fixture
def saved(tmp_path):
    return PQEDMD(p=2, trig=[2]).fit(_data()).save(tmp_path / "m.npz")


def test_other_version_refused(saved, tmp_path):
    def bump(cfg):
        cfg["version"] = 99

    with pytest.raises(ValueError, match="version 99 is not supported"):
        PQEDMD.load(_rewrite(saved, tmp_path, config=bump))


def test_other_format_refused(saved, tmp_path):
    def other(cfg):
        cfg["format"] = "something.else"

    with pytest.raises(ValueError, match=r"format is 'something\.else'"):
        PQEDMD.load(_rewrite(saved, tmp_path, config=other))


def test_missing_array_refused(saved, tmp_path):
    with pytest.raises(ValueError, match="array 'C' is missing"):
        PQEDMD.load(_rewrite(saved, tmp_path, drop="C"))
    with pytest.raises(ValueError, match="'__config__' entry is missing"):
        PQEDMD.load(_rewrite(saved, tmp_path, drop="__config__"))


def test_bad_shapes_refused(saved, tmp_path):
    with np.load(saved) as npz:
        a = npz["A"]
    with pytest.raises(ValueError, match="array 'A' has shape"):
        PQEDMD.load(_rewrite(saved, tmp_path, replace={"A": a[:-1]}))

    def lie(cfg):  # consistent with the JSON, inconsistent with the other arrays
        cfg["arrays"]["A"] = [a.shape[0] - 1, a.shape[1]]

    edited = _rewrite(saved, tmp_path, config=lie, replace={"A": a[:-1]})
    with pytest.raises(ValueError, match=r"A has shape"):
        PQEDMD.load(edited)
    with pytest.raises(ValueError, match="dtype"):
        PQEDMD.load(_rewrite(saved, tmp_path, replace={"indices": np.zeros((2, 2))}))


def test_corrupt_files_refused(saved, tmp_path):
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(saved.read_bytes()[:200])
    with pytest.raises(ValueError, match="not a valid"):
        PQEDMD.load(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a model" * 10)
    with pytest.raises(ValueError, match="not a valid") as excinfo:
        PQEDMD.load(garbage)
    assert "allow_pickle" not in str(excinfo.value)  # never suggest unpickling a model file
    npy = tmp_path / "plain.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(ValueError, match="not a valid"):
        PQEDMD.load(npy)
    bad_json = _rewrite(saved, tmp_path, replace={"__config__": np.array("{not json")})
    with pytest.raises(ValueError, match="not valid JSON"):
        PQEDMD.load(bad_json)
    with pytest.raises(FileNotFoundError):
        PQEDMD.load(tmp_path / "missing.npz")


def test_non_finite_matrices_refused(saved, tmp_path):
    with np.load(saved) as npz:
        a = npz["A"].copy()
    a[1, 2] = np.nan
    with pytest.raises(ValueError, match="A has non-finite values"):
        PQEDMD.load(_rewrite(saved, tmp_path, replace={"A": a}))


def test_pickled_member_refused(saved, tmp_path):
    with zipfile.ZipFile(saved) as zf:
        assert "A.npy" in zf.namelist()
    obj = _rewrite(saved, tmp_path, replace={"A": np.array([{"x": 1}], dtype=object)})
    with pytest.raises(ValueError, match="not a valid"):
        PQEDMD.load(obj)
