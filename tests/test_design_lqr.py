"""`koopman-pendulum lqr --quick` end to end: every output exists and is well formed."""

from __future__ import annotations

import json

import pytest

from koopman_pendulum.cli import main

CONTROLLERS = ("linearized_lqr", "koopman_lqr_a", "koopman_lqr_b", "koopman_mpc_c")

pytestmark = pytest.mark.slow  # one module fixture runs the whole lqr job


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    path = tmp_path_factory.mktemp("lqr")
    assert main(["lqr", "--quick", "--out", str(path), "--n-jobs", "1"]) == 0
    return path


def test_json_summary_and_targets(out):
    results = json.loads((out / "results.json").read_text())
    assert results["default_design"] in CONTROLLERS
    figures = results["figures"]
    assert set(CONTROLLERS) <= set(figures)
    floor = figures["linearized_lqr"]
    for name in ("linearized_lqr", "koopman_lqr_a"):
        for condition in ("nominal", "noise_kalman"):
            # The target: every start with |θ0| <= 0.2 rad at rest is balanced.
            rate = figures[name][condition]["small_angle_rate_at_rest_centre"]
            assert rate == 1.0, (name, condition)
    # The Koopman floor design's region is at least the linearized LQR's.
    koopman = figures["koopman_lqr_a"]["nominal"]
    for grid in ("x_map", "omega_map"):
        assert koopman[grid]["area"] >= floor["nominal"][grid]["area"] - 1e-12, grid
        assert 0 < koopman[grid]["n_success"] <= koopman[grid]["n_starts"]


def test_figures_and_markdown(out):
    for name in CONTROLLERS:
        for condition in ("nominal", "noise_kalman"):
            for grid in ("x_map", "omega_map"):
                png = out / f"roa_{name}_{condition}_{grid}.png"
                assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
                assert png.stat().st_size > 5_000
    assert (out / "trajectories.png").stat().st_size > 10_000
    summary = (out / "summary.md").read_text()
    assert "| controller | condition |" in summary and "pole_length_x0.8" in summary


def test_selected_model_loads(out):
    from koopman_models import PQEDMD

    model = PQEDMD.load(out / "model.npz")
    assert model.to_statespace().dt == pytest.approx(0.01)
