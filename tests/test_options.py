"""The parameter groups of PQEDMD, its recommended preset, and the renamed stabilisation."""

from __future__ import annotations

import inspect
from dataclasses import fields

import numpy as np
import pytest

from koopman_models import PQEDMD, BasisOptions, FitOptions, PredictorOptions, Trajectory
from koopman_models.options import GROUPS, RECOMMENDED, group_of


def _signature_defaults() -> dict[str, object]:
    params = inspect.signature(PQEDMD.__init__).parameters
    return {k: v.default for k, v in params.items() if k != "self"}


def test_the_groups_partition_the_constructor_parameters_with_its_defaults():
    defaults = _signature_defaults()
    seen: list[str] = []
    for cls in GROUPS.values():
        for f in fields(cls):
            seen.append(f.name)
            assert f.default == defaults[f.name], f"{cls.__name__}.{f.name}"
    assert sorted(seen) == sorted(defaults), "every parameter in exactly one group"
    assert group_of("trig") == "basis" and group_of("alpha") == "fit"
    assert group_of("relift_margin") == "predictor"
    with pytest.raises(ValueError, match="no parameter"):
        group_of("gamma")


def test_compose_and_options_round_trip():
    model = PQEDMD.compose(
        BasisOptions("hermite", p=3, q=0.7, trig=[1]),
        FitOptions(inputs="bilinear", alpha=1e-6),
        PredictorOptions("relifted", relift_margin=1.0),
    )
    assert model.get_params()["family"] == "hermite"
    assert model.alpha == 1e-6 and model.relift_margin == 1.0
    again = PQEDMD.compose(**model.options())
    assert again.get_params() == model.get_params()
    with pytest.raises(TypeError, match="BasisOptions"):
        PQEDMD.compose(basis=FitOptions())


def test_set_params_works_on_a_composed_model():
    model = PQEDMD.compose(BasisOptions("laguerre", p=3)).set_params(p=4, inputs="bilinear")
    assert model.options()["basis"].p == 4 and model.options()["fit"].inputs == "bilinear"


def test_recommended_is_the_bilinear_relifted_trig_model_and_takes_overrides():
    model = PQEDMD.recommended(trig=[2], p=5)
    params = model.get_params()
    assert params["inputs"] == "bilinear" and params["predictor"] == "relifted"
    assert params["trig"] == [2] and params["trig_mode"] == "replace" and params["p"] == 5
    assert RECOMMENDED["predictor"].relift_margin == params["relift_margin"]
    assert PQEDMD.recommended().trig is None  # a system without angles


def _bilinear_rollout(rng, steps=60):
    """x1+ = 0.9 x1 + u,  x2+ = 0.8 x2 + 0.3 u x1: bilinear in (x, u), linear basis exact."""
    xs = [rng.uniform(-1, 1, 2)]
    u = rng.uniform(-0.5, 0.5, steps)
    for uk in u:
        x1, x2 = xs[-1]
        xs.append(np.array([0.9 * x1 + uk, 0.8 * x2 + 0.3 * uk * x1]))
    return Trajectory(np.array(xs), u, dt=0.1)


def test_the_recommended_model_recovers_a_bilinear_system_exactly():
    rng = np.random.default_rng(3)
    train = [_bilinear_rollout(rng) for _ in range(4)]
    test = [_bilinear_rollout(rng) for _ in range(2)]
    model = PQEDMD.recommended(p=2, relift_margin=None).fit(train)
    assert model.score(test)["mean_abs"] < 1e-9


def test_stabilize_none_is_the_old_name_of_whiten():
    rng = np.random.default_rng(0)
    train = [_bilinear_rollout(rng) for _ in range(4)]
    new = PQEDMD("legendre", 3, stabilize="whiten").fit(train)
    with pytest.warns(DeprecationWarning, match="renamed 'whiten'"):
        old = PQEDMD("legendre", 3, stabilize="none").fit(train)
    np.testing.assert_array_equal(old.A, new.A)
    assert old.fit_info_["stability"]["method"] == new.fit_info_["stability"]["method"]
