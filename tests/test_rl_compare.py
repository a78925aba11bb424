"""``koopman-pendulum rl --quick`` end to end, on a reduced budget: every method, every output."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from koopman_pendulum.cli import main
from koopman_pendulum.rl.config import SURROGATE_METHODS, SWING_METHODS, TASK_METHODS

QUICK = ["--quick", "--no-progress", "--steps-scale", "0.25", "--eval-episodes", "1"]
QUICK += ["--eval-points", "1", "--stress"]


@pytest.mark.slow
def test_quick_run_writes_every_output_and_resumes(tmp_path, capsys):
    out = tmp_path / "rl"
    assert main(["rl", "--out", str(out), *QUICK]) == 0
    printed = capsys.readouterr().out
    assert "seeds: [0]" in printed and "budget:" in printed

    for task in TASK_METHODS:
        for name in (task, f"{task}_profiles", f"{task}_failures"):
            png = out / f"{name}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    md = (out / "results.md").read_text()
    assert "## balance" in md and "## swingup" in md
    assert "### balance: real-step ratio" in md and "return IQM [95 % CI]" in md

    res = json.loads((out / "results.json").read_text())
    for task, methods in TASK_METHODS.items():
        rows = {r["method"]: r for r in res["summary"] if r["task"] == task}
        assert set(rows) == set(methods), task
        for method, row in rows.items():
            assert method in md
            assert row["real_steps"] >= 0
            if not row["errors"]:
                assert row["return_mean"] is not None and 0 <= row["success_rate"] <= 1
    for unit in res["units"]:
        if unit["method"] in ("ppo", "sac", *SURROGATE_METHODS) and "final" in unit:
            assert unit["curve"][0]["train_steps"] == 0
            assert (
                out / "policies" / f"{unit['task']}__{unit['method']}__seed0"
                f"{'__N1000' if unit['n_real'] else ''}" / "model.zip"
            ).is_file()
        if unit["method"].startswith("koopman_") and "final" in unit:
            assert unit["real_steps"] == unit["model"]["real_steps"] > 0
            assert "H50" in unit["open_loop"]
    # The agents on the learned swing-up's model: its own cached model, at the smallest N only.
    swing = [u for u in res["units"] if u["method"] in SWING_METHODS]
    assert sorted(u["method"] for u in swing) == sorted(SWING_METHODS)
    assert all(u["model"]["signature"] == {"source": "learn_swingup"} for u in swing)
    assert (out / "models" / "swingup_seed0_N1000_learned.npz").is_file()
    from koopman_pendulum.rl.surrogate_gap import surrogate_gap

    gap = surrogate_gap(out, "swingup", SWING_METHODS, episodes=1)  # finds their models
    assert sorted(r["method"] for r in gap) == sorted(SWING_METHODS)
    assert all(r["surrogate_env"] == {"data_margin": 0.25} for r in gap)
    # Classical controllers: these must work.
    by = {(r["task"], r["method"]): r for r in res["summary"]}
    assert by[("balance", "lqr")]["success_rate"] == 1.0
    assert by[("swingup", "energy_swingup")]["success_rate"] == 1.0
    assert by[("balance", "lqr")]["stress_success_rate"] == 1.0  # encoders + Kalman in the loop
    assert all("stress_return" in r for r in res["summary"] if not r["errors"])

    # A rerun of one part comes from the cache.
    assert main(["rl", "--out", str(out), *QUICK, "--task", "balance", "--method", "lqr"]) == 0
    assert "[cached] balance__lqr__seedless" in capsys.readouterr().out
