"""koopman_pendulum.rl.progress and ``rl --report-only``: the state of every planned unit from the
output folder alone, and a report that never mixes in units of another signature."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from koopman_pendulum.cli import main
from koopman_pendulum.rl.cache import with_digest
from koopman_pendulum.rl.config import EVAL_EPISODE_COST, THROUGHPUT, budget_for, planned_units
from koopman_pendulum.rl.options import add_arguments
from koopman_pendulum.rl.progress import progress_table, run_status, unit_status
from koopman_pendulum.rl.units import Runner


def _runner(out: Path, *extra: str) -> Runner:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--quick", "--out", str(out), "--no-progress", *extra])
    return Runner(args, budget_for(args))


def _key(runner: Runner, method: str, task: str = "balance"):
    return next(k for k in planned_units(runner.b, [task], [method]) if k.method == method)


def _state(sig: dict, step: int) -> dict:
    """A checkpoint's state.json as agents.rl.checkpoint.save_checkpoint writes it."""
    records = [{"train_steps": step, "real_steps": step, "mean_return": 1.0}]
    return {
        "algorithm": "sac",
        "num_timesteps": step,
        "payload": {"signature": sig, "records": records},
    }


def test_an_empty_folder_plans_every_unit_with_its_nominal_time(tmp_path):
    runner = _runner(tmp_path / "out")
    statuses = run_status(runner, ["balance"], ["sac", "koopman_sac", "lqr"])
    assert [s["name"] for s in statuses] == [
        "balance__sac__seed0",
        "balance__koopman_sac__seed0__N1000",
        "balance__lqr__seedless",
    ]
    assert {s["state"] for s in statuses} == {"to run"}
    steps = runner.b.timesteps["balance"]["sac"]
    evals = runner.b.eval_points * runner.b.eval_episodes * EVAL_EPISODE_COST
    assert statuses[0]["seconds_left"] == pytest.approx(steps / THROUGHPUT["sac"] + evals)
    assert statuses[2]["seconds_left"] == 0.0 and statuses[2]["steps"] is None


def test_a_checkpoint_of_the_signature_is_in_progress_and_another_is_not(tmp_path):
    runner = _runner(tmp_path / "out")
    key = _key(runner, "sac")
    sig = runner.rl_signature(key.task, key.method, key.n_real)
    folder = runner.checkpoints / "balance__sac__seed0" / "step_500"
    folder.mkdir(parents=True)
    (folder / "state.json").write_text(json.dumps(_state(sig, 500)))
    s = unit_status(runner, key)
    assert s["state"] == "in progress" and s["at"] == 500
    full = unit_status(_runner(tmp_path / "empty"), key)["seconds_left"]
    assert 0 < s["seconds_left"] < full
    assert "at 500 of 1000 training steps" in progress_table([s])
    # another budget: the checkpoint will not be used, the unit starts afresh
    (folder / "state.json").write_text(json.dumps(_state({**sig, "timesteps": 9}, 500)))
    s = unit_status(runner, key)
    assert s["state"] == "to run" and "another signature" in s["note"] and s["at"] == 0
    (folder / "state.json").write_text("{not json")
    assert "damaged checkpoint step_500" in unit_status(runner, key)["note"]


def _unit(runner: Runner, key, sig: dict, **extra) -> dict:
    unit = {
        "task": key.task,
        "method": key.method,
        "seed": key.seed,
        "n_real": key.n_real,
        "signature": sig,
        "real_steps": 0,
        "wall_time": 1.0,
        "final": {"mean_return": 1000.0, "std_return": 0.0, "success_rate": 1.0},
        **extra,
    }
    return runner.store("balance__lqr__seedless", unit)


def test_cached_units_are_done_only_with_the_jobs_signature(tmp_path):
    runner = _runner(tmp_path / "out")
    key = _key(runner, "lqr")
    sig = runner.classical_signature(None)
    _unit(runner, key, sig)
    s = unit_status(runner, key)
    assert s["state"] == "done" and s["unit"]["final"]["mean_return"] == 1000.0
    _unit(runner, key, sig, error="the model diverged")
    s = unit_status(runner, key)
    assert s["state"] == "error" and "diverged" in s["note"] and s["unit"] is not None
    _unit(runner, key, {**sig, "eval_episodes": 99})
    s = unit_status(runner, key)
    assert s["state"] == "to run" and s["unit"] is None and "another signature" in s["note"]
    path = runner.units / "balance__lqr__seedless.json"
    path.write_text(path.read_text()[:50])
    s = unit_status(runner, key)
    assert s["state"] == "to run" and "damaged unit file" in s["note"]
    table = progress_table([s])
    assert "| balance | lqr | 0 | 0 | 0 | 1 |" in table and "1 units: 0 done" in table


@pytest.mark.slow
def test_report_only_reports_the_finished_units_and_trains_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["rl", "--quick", "--task", "balance", "--out", str(out), "--no-progress"]
    assert main([*argv, "--method", "lqr", "koopman_lqr"]) == 0
    # a unit of another signature left in the folder (e.g. an older budget) is not mixed in
    path = out / "units" / "balance__lqr__seedless.json"
    unit = json.loads(path.read_text())
    unit["signature"]["eval_episodes"] = 99
    unit["final"]["mean_return"] = 123.456
    path.write_text(json.dumps(with_digest(unit)))
    capsys.readouterr()
    assert main([*argv, "--method", "lqr", "koopman_lqr", "sac", "--report-only"]) == 0
    printed = capsys.readouterr().out
    assert "[run]" not in printed and not (out / "units" / "balance__sac__seed0.json").exists()
    assert "| balance | sac | 0 | 0 | 0 | 1 |" in printed
    assert "| balance | koopman_lqr | 1 | 0 | 0 | 0 |" in printed
    assert "balance__lqr__seedless: to run, unit file of another signature" in printed
    md = (out / "results.md").read_text()
    assert "| koopman_lqr | 1000 |" in md and "123.4" not in md and "| lqr |" not in md
    assert json.loads((out / "results.json").read_text())["backend"] == "none (--report-only)"


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "no units in"),
        (["--force"], "drop --force"),
        (["--scheduler", "tcp://127.0.0.1:1"], "drop --force / --scheduler"),
    ],
)
def test_report_only_refuses_what_it_cannot_do_in_one_line(tmp_path, capsys, extra, message):
    argv = ["rl", "--quick", "--report-only", "--out", str(tmp_path / "none"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "none").exists()


def test_the_time_left_is_also_given_at_the_pace_measured_in_the_folder():
    from koopman_pendulum.rl.config import UnitKey
    from koopman_pendulum.rl.progress import measured_throughput

    def status(method, state, seconds_left=0.0, **unit):
        key = UnitKey("rl", "swingup", method, 0, None if method == "sac" else 4000)
        return {
            "name": method,
            "key": key,
            "state": state,
            "note": "",
            "unit": unit or None,
            "at": 0,
            "steps": 1,
            "seconds_left": seconds_left,
        }

    statuses = [
        status("sac", "done", train_steps=1000, wall_time=12.0, eval_time=2.0),  # 100 steps/s
        status("koopman_sac", "done", train_steps=3000, wall_time=31.0, eval_time=1.0),  # 100
        status("koopman_ppo", "done", train_steps=10_000, wall_time=10.0),  # 1000 steps/s
        status("koopman_relift_sac", "to run", seconds_left=3600.0),
    ]
    assert measured_throughput(statuses) == pytest.approx({"ppo": 1000.0, "sac": 100.0})
    table = progress_table(statuses)
    assert "nominal training time left 1.0 h" in table
    hours = THROUGHPUT["sac"] / 100.0
    assert f"(training steps/s: PPO 1000, SAC 100): {hours:.1f} h on one worker" in table
    assert measured_throughput(statuses[3:]) == {}
    assert "at the pace" not in progress_table(statuses[3:])


def test_the_learned_swing_up_agents_run_at_the_smallest_budget_only():
    """learn_swingup stops at its first success, so a larger N would train on the same model:
    the plan (and its nominal time) has one N for the swing methods, every N for the others."""
    from koopman_pendulum.rl.config import FULL, SWING_METHODS

    methods = ["koopman_relift_sac", *SWING_METHODS]
    keys = planned_units(FULL, ["swingup", "balance"], methods)
    swing_up = [k for k in keys if k.task == "swingup"]
    ns = {m: sorted({k.n_real for k in swing_up if k.method == m}) for m in methods}
    assert ns == {"koopman_relift_sac": [4000, 20000], **{m: [4000] for m in SWING_METHODS}}
    assert {k.task for k in keys if k.method in SWING_METHODS} == {"swingup"}
    assert all(k.kind == "rl" for k in keys)
    per_run = {a: FULL.timesteps["swingup"][a] / THROUGHPUT[a] for a in ("ppo", "sac")}
    evals = (FULL.eval_points + 1) * FULL.eval_episodes * EVAL_EPISODE_COST
    runs = {"sac": 2 + 1, "ppo": 1}  # per seed
    expected = sum(n * (per_run[a] + evals) for a, n in runs.items()) * len(FULL.seeds)
    assert FULL.estimate(("swingup",), tuple(methods))["swingup"] == pytest.approx(expected)
    assert FULL.estimate(("balance",), tuple(SWING_METHODS))["balance"] == 0.0
