"""``koopman_models.io.store``: rollouts in files, read a window at a time, the same numbers as
numpy's arrays; the writer's checks; pickling as paths; temporary stores removed."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from koopman_models.data import as_trajectories
from koopman_models.fit.symmetry import check_symmetry, with_mirror_images
from koopman_models.io.store import StoredArray, StoreWriter, TrajectoryStore, states_range


def _rollouts(seed: int = 0, lengths=(7, 1, 12, 5)):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(n + 1, 3)), rng.normal(size=(n, 2))) for n in lengths]


@pytest.fixture
def written(tmp_path):
    rollouts = _rollouts()
    with StoreWriter(tmp_path / "s", 3, 2, 0.01) as writer:
        for x, u in rollouts:
            writer.append(x, u)
    return writer.store(), rollouts


def test_write_read_round_trip(written):
    store, rollouts = written
    assert len(store) == 4 and store.total_steps == 25
    assert (store.n_states, store.n_inputs, store.dt) == (3, 2, 0.01)
    for t, (x, u) in zip(store, rollouts, strict=True):
        assert t.states.shape == x.shape and t.inputs.shape == u.shape and t.n_steps == len(u)
        np.testing.assert_array_equal(np.asarray(t.states), x)
        np.testing.assert_array_equal(np.asarray(t.inputs), u)
        states, inputs, dt = t  # unpacks as a (states, inputs, dt) tuple
        assert dt == 0.01 and len(states) == len(x) and len(inputs) == len(u)
    for (x, u, dt), (x0, u0) in zip(store.load(), rollouts, strict=True):
        assert dt == 0.01
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(u, u0)
    # the store is what as_trajectories accepts: the same arrays
    for t, ref in zip(as_trajectories(store.load()), rollouts, strict=True):
        np.testing.assert_array_equal(t.states, ref[0])


INDICES = [
    0, -1, 3, slice(None), slice(2, 5), slice(-4, None), slice(None, None, 3),
    slice(10, 2, -2), slice(5, 5), slice(20, 30), (slice(1, 4), 2), (4, slice(0, 2)), (-2, -1),
    [0, 3, 3, 1], np.array([-1, 0]), np.array([], dtype=int), (np.array([1, 2]), np.array([0, 2])),
    (slice(None), [2, 0]), np.arange(13) % 2 == 0, (Ellipsis, 1), (None, slice(1, 3)), (2, None),
]  # fmt: skip


@pytest.mark.parametrize("key", INDICES, ids=[repr(k) for k in INDICES])
def test_an_index_gives_what_numpy_gives_on_the_same_array(written, key):
    store, rollouts = written
    stored, array = store[2].states, rollouts[2][0]
    assert isinstance(stored, StoredArray) and stored.shape == array.shape == (13, 3)
    got, want = stored[key], array[key]
    assert type(got) is type(want) and np.shape(got) == np.shape(want)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("key", [13, -14, [0, 13], (slice(None), 3)])
def test_an_index_outside_raises_index_error(written, key):
    store, _ = written
    with pytest.raises(IndexError):
        store[2].states[key]


def test_views_select_windows_and_slices(written):
    store, rollouts = written
    picked = store.select([3, 0])
    assert len(picked) == 2
    np.testing.assert_array_equal(np.asarray(picked[0].states), rollouts[3][0])
    np.testing.assert_array_equal(np.asarray(store[1:3][1].inputs), rollouts[2][1])
    assert len(store[::-1]) == 4 and store[-1].n_steps == 5
    windows = store.windows([(2, 3, 8), (0, 0, 7), (1, 0, 1)])
    assert windows.n_steps.tolist() == [5, 7, 1]
    np.testing.assert_array_equal(np.asarray(windows[0].states), rollouts[2][0][3:9])
    np.testing.assert_array_equal(np.asarray(windows[0].inputs), rollouts[2][1][3:8])
    np.testing.assert_array_equal(np.asarray(windows[1].states), rollouts[0][0])
    for bad in [(2, 3, 3), (1, 0, 2), (4, 0, 1), (0, -1, 2)]:
        with pytest.raises(ValueError, match="not a range of pairs"):
            store.windows([bad])
    with pytest.raises(TypeError):
        store["a"]
    with pytest.raises(IndexError):
        store[4]


def test_images_are_the_mirror_images_of_the_in_memory_fit(written):
    store, rollouts = written
    g = check_symmetry(((-1.0, 1.0, -1.0), (-1.0, 1.0)), 3, 2)
    angles = [0, 2]
    want = with_mirror_images(as_trajectories([(x, u, 0.01) for x, u in rollouts]), g, angles)
    imaged = with_mirror_images(store, g, angles)
    assert isinstance(imaged, TrajectoryStore) and len(imaged) == len(want) == 8
    assert imaged.image.tolist() == [False] * 4 + [True] * 4
    for t, ref in zip(imaged, want, strict=True):
        np.testing.assert_array_equal(np.asarray(t.states), ref.states)
        np.testing.assert_array_equal(np.asarray(t.inputs), ref.inputs)
        np.testing.assert_array_equal(t.states[1:4, 2], ref.states[1:4, 2])  # a window of it
    # a selection of an imaged store keeps the images
    np.testing.assert_array_equal(np.asarray(imaged.select([5])[0].states), want[5].states)
    with pytest.raises(ValueError, match="images already"):
        imaged.with_images(np.ones(3), np.ones(2))
    with pytest.raises(ValueError, match="take the windows first"):
        imaged.windows([(0, 0, 1)])
    with pytest.raises(ValueError, match="need scales"):
        store.with_images(np.ones(2), np.ones(2))


def test_states_range_is_that_of_the_concatenation(written):
    store, rollouts = written
    lo, hi = states_range(store)
    whole = np.concatenate([x for x, _ in rollouts])
    np.testing.assert_array_equal(lo, whole.min(axis=0))
    np.testing.assert_array_equal(hi, whole.max(axis=0))


def test_the_writer_checks_shapes_and_values(tmp_path):
    with StoreWriter(tmp_path / "s", 2, 1, 0.1) as w:
        w.append(np.zeros((3, 2)), np.zeros(2))  # 1-D inputs are one input column
        with pytest.raises(ValueError, match=r"rollout 1: states must have shape \(T\+1 >= 2, 2\)"):
            w.append(np.zeros((3, 3)), np.zeros((2, 1)))
        with pytest.raises(ValueError, match=r"rollout 1: inputs must have shape \(2, 1\)"):
            w.append(np.zeros((3, 2)), np.zeros((3, 1)))
        with pytest.raises(ValueError, match="rollout 1: states must have shape"):
            w.append(np.zeros((1, 2)), np.zeros((0, 1)))
        x = np.zeros((5, 2))
        x[3, 1] = np.nan
        with pytest.raises(ValueError, match=r"rollout 1: non-finite states nan at row 3, col"):
            w.append(x, np.zeros((4, 1)))
        u = np.zeros((4, 1))
        u[2, 0] = np.inf
        with pytest.raises(ValueError, match=r"rollout 1: non-finite inputs inf at row 2"):
            w.append(np.zeros((5, 2)), u)
        w.append(np.ones((4, 2)), np.ones((3, 1)))
    store = w.store()
    assert store.n_steps.tolist() == [2, 3]  # nothing of the refused rollouts was written
    np.testing.assert_array_equal(np.asarray(store[1].states), np.ones((4, 2)))
    for dt in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="dt must be a positive"):
            StoreWriter(tmp_path / f"d{dt}", 2, 1, dt)
    with pytest.raises(FileExistsError):  # a folder holds one store
        StoreWriter(tmp_path / "s", 2, 1, 0.1)


def test_a_store_pickles_as_paths_not_data(tmp_path):
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=(20_001, 4)), rng.normal(size=(20_000, 1))
    with StoreWriter.temporary(4, 1, 0.01) as w:
        w.append(x, u)
    with w.store() as store:
        view = store.windows([(0, 100, 300)]).with_images(-np.ones(4), -np.ones(1))
        blob = pickle.dumps(view)
        assert len(blob) < 2000  # the index and the folder, not 800 kB of rows
        copy = pickle.loads(blob)
        np.testing.assert_array_equal(np.asarray(copy[1].states), -x[100:301])
        copy.close()  # a copy does not own the folder
        assert store.folder.exists()
        row = pickle.loads(pickle.dumps(store[0].states))
        np.testing.assert_array_equal(row[5:7], x[5:7])
    assert not store.folder.exists()


def test_a_temporary_store_is_removed_on_close_and_on_an_error(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    writer = StoreWriter.temporary(1, 1, 0.1)
    with writer:
        writer.append(np.zeros((3, 1)), np.zeros((2, 1)))
    store = writer.store()
    assert store.folder.parent == tmp_path and (store.folder / "states.f64").exists()
    store.close()
    assert not store.folder.exists()
    with pytest.raises(FileNotFoundError, match=r"not on this machine .* or the store was closed"):
        np.asarray(store[0].states)
    store.close()  # a second close does nothing

    with pytest.raises(RuntimeError, match="stop"), StoreWriter.temporary(1, 1, 0.1) as failing:
        failing.append(np.zeros((3, 1)), np.zeros((2, 1)))
        raise RuntimeError("stop")
    assert not failing.folder.exists()

    with pytest.raises(KeyboardInterrupt):
        with StoreWriter.temporary(1, 1, 0.1) as w:
            w.append(np.zeros((3, 1)), np.zeros((2, 1)))
        with w.store():
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []

    kept = StoreWriter(tmp_path / "mine", 1, 1, 0.1)  # a folder of the caller's stays
    kept.append(np.zeros((3, 1)), np.zeros((2, 1)))
    kept.remove()
    kept.store().close()
    assert (tmp_path / "mine" / "states.f64").exists()
