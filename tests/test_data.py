"""Trajectory validation and snapshot pairs (koopman_models.data)."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models.data import Trajectory, as_trajectories, snapshot_pairs


def _traj(T: int = 5, n: int = 2, r: int = 1, dt: float = 0.1, offset: float = 0.0) -> Trajectory:
    states = offset + np.arange((T + 1) * n, dtype=float).reshape(T + 1, n)
    inputs = offset + np.arange(T * r, dtype=float).reshape(T, r)
    return Trajectory(states, inputs, dt)


def test_shapes_and_1d_inputs():
    t = Trajectory(np.zeros((4, 3)), np.ones(3), dt=0.01)
    assert (t.n_states, t.n_inputs, t.n_steps, len(t)) == (3, 1, 3, 4)
    assert t.inputs.shape == (3, 1)
    assert t.states.dtype == np.float64


def test_frozen_and_read_only():
    t = _traj()
    with pytest.raises(AttributeError):
        t.dt = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        t.states[0, 0] = 5.0


def test_copy_not_view():
    s = np.zeros((3, 1))
    t = Trajectory(s, np.zeros(2), 0.1)
    s[0, 0] = 9.0
    assert t.states[0, 0] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_state_names_sample_and_column(bad):
    s = np.zeros((6, 3))
    s[4, 2] = bad
    with pytest.raises(ValueError, match=r"states at sample 4, state column 2"):
        Trajectory(s, np.zeros(5), 0.1)


def test_nonfinite_input_names_sample():
    u = np.zeros((5, 2))
    u[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"inputs at sample 3, input column 1"):
        Trajectory(np.zeros((6, 2)), u, 0.1)


def test_nonfinite_in_list_names_trajectory():
    good = (np.zeros((6, 2)), np.zeros(5), 0.1)
    s = np.zeros((6, 2))
    s[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"trajectory 1: non-finite .* sample 2, state column 0"):
        as_trajectories([good, (s, np.zeros(5), 0.1)])


def test_length_mismatch_states_both_lengths():
    with pytest.raises(ValueError, match=r"6 states need 5 inputs, got 4"):
        Trajectory(np.zeros((6, 2)), np.zeros(4), 0.1)
    with pytest.raises(ValueError, match=r"trajectory 2: .*got 7"):
        as_trajectories([_traj(), _traj(), (np.zeros((6, 2)), np.zeros(7), 0.1)])


@pytest.mark.parametrize("dt", [0.0, -0.1, np.nan, np.inf, "x"])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        Trajectory(np.zeros((3, 1)), np.zeros(2), dt)


def test_too_short_and_bad_ndim():
    with pytest.raises(ValueError, match="at least 2 states"):
        Trajectory(np.zeros((1, 2)), np.zeros((0, 1)), 0.1)
    with pytest.raises(ValueError, match="shape"):
        Trajectory(np.zeros((3, 2, 2)), np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="numeric"):
        Trajectory([["a", "b"], ["c", "d"]], np.zeros(1), 0.1)


def test_as_trajectories_forms():
    t = _traj()
    assert as_trajectories(t) == [t]
    one = as_trajectories((np.zeros((4, 2)), np.zeros(3), 0.2))
    assert len(one) == 1 and one[0].dt == 0.2
    many = as_trajectories([t, (np.zeros((4, 2)), np.zeros(3), 0.1)])
    assert len(many) == 2 and all(isinstance(x, Trajectory) for x in many)
    assert len(as_trajectories((t, t))) == 2
    with_default = as_trajectories([(np.zeros((4, 2)), np.zeros(3))], dt=0.1)
    assert with_default[0].dt == 0.1
    with pytest.raises(ValueError, match="no dt"):
        as_trajectories([(np.zeros((4, 2)), np.zeros(3))])


def test_as_trajectories_rejects():
    with pytest.raises(ValueError, match="empty"):
        as_trajectories([])
    with pytest.raises(ValueError, match="expected a Trajectory"):
        as_trajectories(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="trajectory 1: expected a Trajectory"):
        as_trajectories([_traj(), 5])


def test_consistency_across_trajectories():
    with pytest.raises(ValueError, match=r"trajectory 1 has 3 states, trajectory 0 has 2"):
        as_trajectories([_traj(n=2), _traj(n=3)])
    with pytest.raises(ValueError, match=r"trajectory 1 has 2 inputs, trajectory 0 has 1"):
        as_trajectories([_traj(r=1), _traj(r=2)])
    with pytest.raises(ValueError, match=r"trajectory 1 has dt=0.2"):
        as_trajectories([_traj(dt=0.1), _traj(dt=0.2)])


def test_snapshot_pairs_never_cross_trajectories():
    a = _traj(T=3, offset=0.0)
    b = _traj(T=4, offset=100.0)
    X, Y, U = snapshot_pairs([a, b])
    assert X.shape == (7, 2) and Y.shape == (7, 2) and U.shape == (7, 1)
    np.testing.assert_array_equal(X[:3], a.states[:-1])
    np.testing.assert_array_equal(Y[:3], a.states[1:])
    np.testing.assert_array_equal(X[3:], b.states[:-1])
    np.testing.assert_array_equal(Y[3:], b.states[1:])
    np.testing.assert_array_equal(U, np.concatenate([a.inputs, b.inputs]))
    # The last state of a never pairs with the first of b.
    assert not any(np.array_equal(x, a.states[-1]) for x in X)
