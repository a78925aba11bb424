"""The rollouts shared between the clipping margins of one re-lifted fit give the same numbers.

:func:`koopman_pendulum.reproduce.heldout.relifted_predictions` (held-out hook) and
:meth:`koopman_models.selection.candidate.StressRollouts.deviations_by_margin` (the sweep's
stability rule) run every margin of a fit in one batched rollout; each result must equal, bit for
bit, the one computed on its own by ``model.predict``.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from _pendulum_data import make_rollouts

from koopman_models.data import as_trajectories
from koopman_models.model_factory import make_model
from koopman_models.selection.candidate import StabilityRule
from koopman_pendulum.reproduce import heldout
from koopman_pendulum.reproduce.heldout import relifted_predictions

MARGINS = (0.25, 1.0, 3.0)


@pytest.fixture(scope="module")
def data() -> dict:
    trajs = make_rollouts(8, seed=4, lengths=(100, 120))
    evalsets = {"test": trajs[5:7], "long": make_rollouts(1, seed=5, lengths=(60, 70), scale=4)}
    return {"train": trajs[:3], "val": trajs[3:5], "evalsets": evalsets}


def _models(train: list) -> list:
    models = []
    for mode in ("append", "replace"):
        cfg = {
            "family": "legendre",
            "p": 2,
            "q": 1.1,
            "trig": [2],
            "trig_mode": mode,
            "inputs": "bilinear",
            "predictor": "relifted",
        }
        models.append(make_model(cfg).fit(train))
    return models


def _with_margin(model, margin):
    other = copy.copy(model)
    other.relift_margin = margin
    return other


def test_heldout_predictions_equal_one_rollout_per_trajectory(data) -> None:
    for fitted in _models(data["train"]):
        for mu in MARGINS:
            model = _with_margin(fitted, mu)
            got = relifted_predictions(model, data["evalsets"], MARGINS)
            assert got is not None
            for name, trajs in data["evalsets"].items():
                for pred, t in zip(got[name], trajs, strict=True):
                    want = model.predict(t[0][0], t[1])
                    assert pred.shape == want.shape
                    assert np.array_equal(pred, want, equal_nan=True), (name, mu)


def test_heldout_predictions_kept_for_one_fit_only(data) -> None:
    first, second = _models(data["train"])
    relifted_predictions(first, data["evalsets"], MARGINS)
    kept = heldout._LAST["preds"]
    relifted_predictions(_with_margin(first, 1.0), data["evalsets"], MARGINS)
    assert heldout._LAST["preds"] is kept  # same fit: no new rollout
    relifted_predictions(second, data["evalsets"], MARGINS)
    assert heldout._LAST["preds"] is not kept  # another fit: its own rollouts


def test_heldout_predictions_not_shared_for_lifted_or_unclipped(data) -> None:
    lifted, _ = _models(data["train"])
    lifted = copy.copy(lifted)
    lifted.predictor = "lifted"
    assert relifted_predictions(lifted, data["evalsets"], MARGINS) is None
    _, relifted = _models(data["train"])
    assert relifted_predictions(relifted, data["evalsets"], (None,)) is None


def test_stress_deviations_by_margin_equal_one_rollout_per_margin(data) -> None:
    tr, va = as_trajectories(data["train"]), as_trajectories(data["val"])
    rule = StabilityRule.for_data(tr, va, stress=("validation", "train"), angles=(2,))
    for fitted in _models(data["train"]):
        got = rule.stress.deviations_by_margin(
            fitted, MARGINS, rule.center, rule.width, rule.angles
        )
        for mu, dev in zip(MARGINS, got, strict=True):
            model = _with_margin(fitted, mu)
            want = rule.stress.deviations(model, rule.center, rule.width, rule.angles)
            assert np.array_equal(dev, want), mu
