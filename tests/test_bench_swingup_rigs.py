"""scripts/bench_swingup_rigs.py: rigs inside their ranges, feasibility on the true parameters,
resume only on a matching cached spec, the hold/swing split and the summary."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest

from tests._scripts import load_script

bench = load_script("bench_swingup_rigs")


def test_rigs_are_drawn_inside_their_ranges() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        rig = bench.draw_rig(rng)
        assert rig.keys() == bench.RIG_RANGES.keys()
        for key, (lo, hi) in bench.RIG_RANGES.items():
            assert lo <= rig[key] <= hi


def test_the_nominal_rig_is_feasible_and_a_weak_motor_is_not() -> None:
    assert bench.energy_feasible({})
    assert not bench.energy_feasible({"force_gain": 0.5, "cart_friction": 10.0})


def test_a_cached_unit_is_reused_only_for_its_own_spec(tmp_path) -> None:
    spec = {"name": "rig00-clean", "rig": {"pole_length": 0.4}, "condition": "clean"}
    (tmp_path / "units").mkdir()
    (tmp_path / "units" / "rig00-clean.json").write_text(json.dumps({"spec": spec, "x": 1}))
    assert bench.cached(tmp_path, spec)["x"] == 1
    assert bench.cached(tmp_path, {**spec, "rig": {"pole_length": 0.5}}) is None
    (tmp_path / "units" / "rig00-clean.json").write_text("{broken")
    assert bench.cached(tmp_path, spec) is None


def test_hold_and_swing_are_split_at_the_last_hold_time() -> None:
    dt, n_swing, n_hold = 0.01, 300, 500
    u = np.r_[np.full(n_swing, 0.5), np.full(n_hold - 200, 0.3), np.full(200, 0.1)]
    x = np.r_[np.zeros(1), np.linspace(0, 0.3, n_swing), np.full(n_hold, -0.02)]
    ep = SimpleNamespace(inputs=u, true_states=np.column_stack([x, 0 * x, 0 * x, 0 * x]))
    effort = bench.episode_effort(SimpleNamespace(final_episode=ep, dt=dt, success=True))
    assert effort["hold_rms_u"] == pytest.approx(np.sqrt((300 * 0.09 + 200 * 0.01) / 500))
    assert effort["settled_rms_u"] == pytest.approx(0.1)  # the last 2 s of the hold
    assert effort["settled_mean_abs_x"] == pytest.approx(0.02)
    assert effort["hold_mean_abs_x"] == pytest.approx(0.02)
    assert effort["swing_energy_u"] == pytest.approx(0.25 * n_swing * dt)
    assert effort["swing_max_abs_x"] == pytest.approx(0.3)
    assert bench.episode_effort(SimpleNamespace(final_episode=ep, dt=dt, success=False)) == {}


def test_variants_and_specs() -> None:
    assert bench.variant('raw={"smooth_estimates": false}') == ("raw", {"smooth_estimates": False})
    with pytest.raises(argparse.ArgumentTypeError):
        bench.variant("raw=[1]")
    args = SimpleNamespace(
        variants=[("default", {})], conditions=["clean", "encoder"], seed=0, nominal_seeds=1,
        recovery_stride=3, recovery_time=12.0,
    )  # fmt: skip
    specs = bench.unit_specs(args, [{"pole_length": 0.4}])
    assert [s["name"] for s in specs] == [
        "rig00-clean", "rig00-encoder", "nominal-s0-clean", "nominal-s0-encoder",
    ]  # fmt: skip
    assert [s["budget"] for s in specs] == [5000, 8000, 5000, 8000]


def test_summary_counts_success_and_recovery() -> None:
    def unit(name: str, ok: bool, steps: int) -> dict:
        return {
            "spec": {"name": name, "condition": "clean", "variant": "default",
                     "rig": {"track_limit": 0.8}},
            "success": ok, "real_steps": steps, "learning_steps": steps - 800,
            "recovery": 9, "recovery_of": 10, "hold_rms_u": 0.01, "hold_final_abs_x": 0.04,
            "step_cpu_median": 4e-3, "step_cpu_p99": 6e-3, "invalid_qp_steps": 0,
        }  # fmt: skip

    s = bench.summarise([unit("rig00-clean", True, 3000), unit("rig01-clean", False, 5000)])
    g = s["randomized-clean-default"]
    assert (g["units"], g["success"], g["median_real_steps"]) == (2, 1, 3000)
    assert (g["recovery"], g["recovery_of"]) == (18, 20)
    assert g["max_hold_final_abs_x_over_track"] == pytest.approx(0.05)
    assert "rig01-clean" in bench.table([unit("rig01-clean", False, 5000)])
