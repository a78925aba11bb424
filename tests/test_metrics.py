"""Prediction errors (koopman_models.predict.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models.predict.metrics import angle_difference, trajectory_errors


def test_paper_definitions():
    xt = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])
    xp = np.array([[0.0, 1.0], [1.5, 2.0], [2.0, 1.0]])
    e = trajectory_errors(xt, xp)
    absd = np.abs(xt - xp)
    assert e["mean_abs"] == pytest.approx(absd.mean())  # ε
    assert e["max_abs"] == 3.0  # ε_M
    np.testing.assert_allclose(e["per_state_mean"], [0.5 / 3, 4.0 / 3])
    np.testing.assert_allclose(e["per_state_max"], [0.5, 3.0])
    assert e["rmse"] == pytest.approx(np.sqrt((absd**2).mean()))
    assert e["n_samples"] == 3 and e["finite"]


def test_leading_axes_are_samples():
    rng = np.random.default_rng(0)
    xt, xp = rng.normal(size=(2, 4, 5, 3))
    e = trajectory_errors(xt, xp)
    e2 = trajectory_errors(xt.reshape(-1, 3), xp.reshape(-1, 3))
    assert e["mean_abs"] == e2["mean_abs"] and e["n_samples"] == 20


def test_angle_aware():
    xt = np.array([[np.pi - 0.01, 1.0]])
    xp = np.array([[-np.pi + 0.01, 1.0]])
    naive = trajectory_errors(xt, xp)
    aware = trajectory_errors(xt, xp, angle_states=[0])
    assert naive["max_abs"] == pytest.approx(2 * np.pi - 0.02)
    assert aware["max_abs"] == pytest.approx(0.02)
    # A multiple of 2π is no error; π is the largest possible.
    assert trajectory_errors([[4 * np.pi]], [[0.0]], angle_states=[0])["max_abs"] < 1e-12
    assert angle_difference(np.pi, 0.0) == pytest.approx(np.pi)
    assert angle_difference(-np.pi, 0.0) == pytest.approx(np.pi)


def test_nonfinite_predictions_are_scored_not_raised():
    xt = np.zeros((3, 2))
    xp = np.array([[0.0, 0.0], [np.inf, 0.0], [np.nan, 0.0]])
    e = trajectory_errors(xt, xp, angle_states=[0])
    assert not e["finite"]
    assert e["max_abs"] == np.inf and e["mean_abs"] == np.inf
    assert e["per_state_max"][1] == 0.0


def test_bad_arguments():
    with pytest.raises(ValueError, match="shape"):
        trajectory_errors(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="angle state 5"):
        trajectory_errors(np.zeros((3, 2)), np.zeros((3, 2)), angle_states=[5])
    with pytest.raises(ValueError, match="no samples"):
        trajectory_errors(np.zeros((0, 2)), np.zeros((0, 2)))
