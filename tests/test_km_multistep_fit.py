"""PQEDMD(multistep=H) and stabilize="soc": wiring into the fit, acceptance, params, files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from koopman_models import PQEDMD
from tests._pendulum_data import make_rollouts


def _split(seed):
    data = make_rollouts(8, seed=seed)
    return data[:5], data[5:]


def _quiet_fit(**kw):
    train = kw.pop("train")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return PQEDMD("legendre", q=1.0, trig=[2], **kw).fit(train)


@pytest.mark.parametrize(
    "seed, kw",
    [
        (0, {"p": 2}),
        (1, {"p": 2}),
        (0, {"p": 2, "inputs": "bilinear", "stabilize": "clip"}),
        (1, {"p": 2, "inputs": "bilinear"}),
        (0, {"p": 3}),
        (0, {"p": 2, "inputs": "bilinear", "predictor": "relifted"}),
        (1, {"p": 2, "inputs": "bilinear", "predictor": "relifted"}),
    ],
)
def test_multistep_is_no_worse_than_one_step_on_validation_rollouts(seed, kw):
    train, val = _split(seed)
    one = _quiet_fit(train=train, **kw)
    ms = _quiet_fit(train=train, multistep=50, **kw)
    info = ms.fit_info_["multistep"]
    e1, e2 = one.score(val)["mean_abs"], ms.score(val)["mean_abs"]
    assert e2 <= e1 * (1 + 1e-12), (info["reason"], e1, e2)
    if info["accepted"]:
        assert info["solution"] == "multistep"
        assert info["criterion_after"] < info["criterion_before"]
        assert not np.array_equal(ms.A, one.A)
    else:
        assert info["solution"] == "one-step"
        np.testing.assert_array_equal(ms.A, one.A)
        np.testing.assert_array_equal(ms.B, one.B)


def test_accepted_refinements_exist_and_improve_validation():
    train, val = _split(1)
    one = _quiet_fit(train=train, p=2)
    ms = _quiet_fit(train=train, p=2, multistep=50)
    assert ms.fit_info_["multistep"]["accepted"]
    assert ms.score(val)["mean_abs"] < 0.5 * one.score(val)["mean_abs"]  # 84.9 -> 0.28 measured


def test_a_rejected_refinement_warns_and_says_so_in_fit_info():
    train, _ = _split(3)
    one = _quiet_fit(train=train, p=2)
    with pytest.warns(RuntimeWarning, match="multistep refinement not kept"):
        ms = PQEDMD("legendre", p=2, q=1.0, trig=[2], multistep=10).fit(train)
    info = ms.fit_info_["multistep"]
    assert info["accepted"] is False and info["solution"] == "one-step"
    assert "did not decrease" in info["reason"]
    np.testing.assert_array_equal(ms.A, one.A)


def test_a_bilinear_model_is_refined_with_its_n():
    train, val = _split(1)
    one = _quiet_fit(train=train, p=2, inputs="bilinear")
    ms = _quiet_fit(train=train, p=2, inputs="bilinear", multistep=50)
    assert ms.fit_info_["multistep"]["accepted"]
    c = ms.constant_index_
    assert not np.allclose(ms.N, one.N)
    np.testing.assert_array_equal(ms.N[:, :, c], one.N[:, :, c])  # u·1 duplicates B: pinned
    np.testing.assert_array_equal(ms.N[:, c, :], 0.0)  # constant's row
    np.testing.assert_array_equal(ms.A[c], np.eye(ms.A.shape[0])[c])
    assert ms.score(val)["mean_abs"] < one.score(val)["mean_abs"]


def test_after_a_stable_fit_the_refinement_keeps_the_bound():
    train, _ = _split(0)
    ms = _quiet_fit(train=train, p=2, inputs="bilinear", stabilize="clip", multistep=50)
    assert ms.fit_info_["multistep"]["accepted"]
    assert ms.spectral_radius() <= 1.0


@pytest.mark.parametrize("bad", [0, -3, 2.5, 3.0, True, "10"])
def test_bad_multistep_is_a_clear_error(bad):
    train, _ = _split(0)
    with pytest.raises(ValueError, match="multistep must be None or an integer"):
        PQEDMD(p=2, multistep=bad).fit(train)


@pytest.mark.parametrize("bad", [[1, 2], {"horizon": 3}, {"criterion": min}])
def test_bad_multistep_kw_is_a_clear_error(bad):
    train, _ = _split(0)
    with pytest.raises(ValueError, match="multistep_kw"):
        PQEDMD(p=2, multistep=5, multistep_kw=bad).fit(train)


def test_a_horizon_longer_than_the_rollouts_is_a_clear_error():
    train, _ = _split(0)
    with pytest.raises(ValueError, match="lower the multistep horizon"):
        PQEDMD(p=2, multistep=10_000).fit(train)


def test_save_load_keeps_multistep_and_its_options(tmp_path):
    train, val = _split(1)
    kw = {"reg": 0.5, "max_iter": 20, "scales": np.ones(4)}
    ms = _quiet_fit(train=train, p=2, multistep=50, multistep_kw=kw)
    loaded = PQEDMD.load(ms.save(tmp_path / "m.npz"))
    assert loaded.multistep == 50
    assert loaded.multistep_kw == {"reg": 0.5, "max_iter": 20, "scales": [1.0, 1.0, 1.0, 1.0]}
    x0, u = val[0][0][0], val[0][1]
    np.testing.assert_array_equal(loaded.predict(x0, u), ms.predict(x0, u))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        refit = PQEDMD(**loaded.get_params()).fit(train)
    np.testing.assert_array_equal(refit.A, ms.A)  # the saved parameters reproduce the fit


@pytest.mark.parametrize("inputs", ["linear", "bilinear"])
def test_soc_stable_fit_through_pqedmd(inputs):
    train, val = _split(0)
    plain = PQEDMD("legendre", p=3, q=1.0, trig=[2], inputs=inputs).fit(train)
    soc = PQEDMD("legendre", p=3, q=1.0, trig=[2], inputs=inputs, stabilize="soc").fit(train)
    clip = PQEDMD("legendre", p=3, q=1.0, trig=[2], inputs=inputs, stabilize="clip").fit(train)
    assert plain.spectral_radius() > 1.0  # the plain fit is unstable on these data
    assert soc.spectral_radius() <= 1.0 + 1e-9
    assert soc.fit_info_["stability"]["method"] == "soc"
    if inputs == "bilinear":  # ρ(A) ≤ 1 does not bound A + u N: lifted rollouts may diverge
        assert np.any(soc.N) and soc.N.shape == plain.N.shape
        return
    # SOC starts from the clipped solution: about as accurate (measured within ±3 %)
    e_soc, e_clip = soc.score(val)["mean_abs"], clip.score(val)["mean_abs"]
    assert np.isfinite(e_soc) and e_soc < 1.5 * e_clip


def test_bad_soc_options_are_a_clear_error():
    train, _ = _split(0)
    with pytest.raises(ValueError, match="stabilize_kw"):
        PQEDMD(p=2, stabilize="soc", stabilize_kw={"margin": 0.1}).fit(train)
