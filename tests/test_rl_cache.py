"""The rl job's cache: invalid units and models are recomputed with a warning naming the file,
errors are never reused, foreign files are ignored, and Ctrl-C keeps what was finished."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from koopman_pendulum.cli import main
from koopman_pendulum.rl.cache import CacheWarning

ROOT = Path(__file__).resolve().parents[1]
LQR_UNIT = "balance__lqr__seedless.json"
KLQR_UNIT = "balance__koopman_lqr__seed0__N1000.json"


def run_rl(out: Path, *methods: str) -> int:
    argv = ["rl", "--quick", "--task", "balance", "--method", *methods]
    return main([*argv, "--out", str(out), "--no-progress"])


@pytest.fixture(scope="module")
def first_run(tmp_path_factory) -> Path:
    """A quick balance run of lqr and koopman_lqr (a few seconds), copied by each test."""
    out = tmp_path_factory.mktemp("rl") / "out"
    assert run_rl(out, "lqr", "koopman_lqr") == 0
    return out


@pytest.fixture
def out(first_run, tmp_path) -> Path:
    import shutil

    dest = tmp_path / "out"
    shutil.copytree(first_run, dest)
    return dest


def test_units_carry_a_checksum_and_are_reused(out, capsys):
    unit = json.loads((out / "units" / LQR_UNIT).read_text())
    assert len(unit["digest"]) == 64
    assert run_rl(out, "lqr") == 0
    assert "[cached] balance__lqr__seedless" in capsys.readouterr().out


def test_truncated_unit_is_recomputed_and_later_runs_work(out, capsys):
    path = out / "units" / LQR_UNIT
    path.write_text(path.read_text()[:100])
    with pytest.warns(CacheWarning, match=LQR_UNIT):
        assert run_rl(out, "lqr", "koopman_lqr") == 0
    assert "[run] balance__lqr__seedless" in capsys.readouterr().out
    json.loads(path.read_text())  # rewritten whole
    assert run_rl(out, "lqr") == 0


def test_edited_return_is_not_reused(out, capsys):
    path = out / "units" / LQR_UNIT
    path.write_text(path.read_text().replace('"mean_return": ', '"mean_return": 123456', 1))
    with pytest.warns(CacheWarning, match=LQR_UNIT):
        assert run_rl(out, "lqr") == 0
    assert "123456" not in (out / "results.md").read_text()


def test_edit_within_range_is_caught_by_the_checksum(out):
    path = out / "units" / LQR_UNIT
    unit = json.loads(path.read_text())
    unit["final"]["success_rate"] = 0.5 if unit["final"]["success_rate"] != 0.5 else 0.25
    path.write_text(json.dumps(unit))
    with pytest.warns(CacheWarning, match="checksum"):
        assert run_rl(out, "lqr") == 0


def test_unit_without_checksum_from_older_runs_is_still_reused_when_valid(out, capsys):
    path = out / "units" / LQR_UNIT
    unit = json.loads(path.read_text())
    del unit["digest"]
    path.write_text(json.dumps(unit))
    assert run_rl(out, "lqr") == 0
    assert "[cached] balance__lqr__seedless" in capsys.readouterr().out


def test_non_finite_number_is_not_reused(out):
    path = out / "units" / LQR_UNIT
    unit = json.loads(path.read_text())
    del unit["digest"]
    unit["final"]["mean_return"] = None  # what to_jsonable makes of NaN
    path.write_text(json.dumps(unit))
    with pytest.warns(CacheWarning, match="mean_return"):
        assert run_rl(out, "lqr") == 0


def test_foreign_files_are_ignored(out, recwarn):
    (out / "units" / "notes.json").write_text('{"hello": 1}')
    (out / "units" / "README.txt").write_text("my notes")
    assert run_rl(out, "lqr") == 0
    assert not [w for w in recwarn if issubclass(w.category, CacheWarning)]
    assert (out / "units" / "notes.json").read_text() == '{"hello": 1}'


def test_corrupt_cached_model_is_refitted_not_cached_as_an_error(out, capsys):
    model = out / "models" / "balance_seed0_N1000.npz"
    model.write_bytes(b"garbage")
    (out / "units" / KLQR_UNIT).unlink()
    with pytest.warns(CacheWarning, match="balance_seed0_N1000.npz"):
        assert run_rl(out, "koopman_lqr") == 0
    unit = json.loads((out / "units" / KLQR_UNIT).read_text())
    assert "error" not in unit and "final" in unit
    assert model.read_bytes()[:2] == b"PK"  # a valid npz again


def test_errors_are_reported_but_never_reused(out, monkeypatch, capsys):
    import agents.model_data

    def no_model(*args, **kwargs):
        raise ValueError("no stable Koopman model on these data (test)")

    for p in (out / "models").glob("*"):
        p.unlink()
    (out / "units" / KLQR_UNIT).unlink()
    monkeypatch.setattr(agents.model_data, "fit_koopman_model", no_model)
    assert run_rl(out, "koopman_lqr") == 0
    unit = json.loads((out / "units" / KLQR_UNIT).read_text())
    assert "no stable Koopman model" in unit["error"]
    assert "no stable Koopman model" in (out / "results.md").read_text()
    assert not list((out / "models").glob("*.json"))  # the failed fit is not cached
    monkeypatch.undo()
    capsys.readouterr()
    assert run_rl(out, "koopman_lqr") == 0
    assert "[retry] balance__koopman_lqr__seed0__N1000" in capsys.readouterr().out
    assert "final" in json.loads((out / "units" / KLQR_UNIT).read_text())


@pytest.mark.slow
def test_ctrl_c_exits_130_keeps_finished_units_and_resumes(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "koopman_pendulum.cli", "rl", "--quick", "--task", "balance"]
    cmd += ["--method", "ppo", "--seeds", "0", "1", "2", "--steps-scale", "0.5"]
    cmd += ["--eval-points", "1", "--out", str(out), "--no-progress"]
    first = out / "units" / "balance__ppo__seed0.json"
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), proc.communicate()[1][-2000:]
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    err = stderr.decode()
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err and str(out) in err
    assert "Traceback" not in err
    json.loads(first.read_text())  # the finished unit is whole
    assert not (out / "units" / "balance__ppo__seed2.json").exists()
    assert not [p for p in (out / "units").iterdir() if p.name.startswith(".")]  # no temp files
    rerun = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert "[cached] balance__ppo__seed0" in rerun.stdout
    assert "[run] balance__ppo__seed2" in rerun.stdout


@pytest.mark.slow
def test_the_data_margin_is_in_the_surrogate_units_signature_only(out, capsys):
    """The re-lifted surrogate's HALT margin (0.25 by default, --surrogate-data-margin): recorded
    by (and so re-running) the surrogate-trained units, while the cached classical units of the
    same folder stay valid."""
    argv = ["rl", "--quick", "--task", "balance", "--method", "koopman_lqr", "koopman_relift_ppo"]
    argv += ["--steps-scale", "0.25", "--eval-points", "1", "--no-progress", "--out", str(out)]
    relift = out / "units" / "balance__koopman_relift_ppo__seed0__N1000.json"
    assert main(argv) == 0
    assert f"[cached] {KLQR_UNIT[:-5]}" in capsys.readouterr().out
    assert json.loads(relift.read_text())["signature"]["surrogate_env"] == {"data_margin": 0.25}
    assert "surrogate_env" not in json.loads((out / "units" / KLQR_UNIT).read_text())["signature"]
    assert main([*argv, "--surrogate-data-margin", "0.25"]) == 0  # the default, spelt out
    assert "[cached] balance__koopman_relift_ppo__seed0__N1000" in capsys.readouterr().out
    assert main([*argv, "--surrogate-data-margin", "off"]) == 0  # another surrogate: run again
    assert "[run] balance__koopman_relift_ppo__seed0__N1000" in capsys.readouterr().out
    assert "surrogate_env" not in json.loads(relift.read_text())["signature"]


def test_the_learned_swing_up_model_is_fitted_once_kept_apart_and_never_cached_failed(
    out, monkeypatch
):
    """Runner.model(learned=True): learn_swingup runs once per (seed, N), its model is cached
    beside (not over) the excitation model of the same (seed, N), a failure is not cached."""
    import argparse

    import koopman_pendulum.rl.units as units
    from koopman_models.io.loading import load_model
    from koopman_pendulum.rl.config import budget_for
    from koopman_pendulum.rl.options import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--quick", "--out", str(out), "--no-progress"])
    runner = units.Runner(args, budget_for(args))
    excitation = load_model(out / "models" / "balance_seed0_N1000.npz")
    calls = []

    def fake(seed, n_real):
        calls.append((seed, n_real))
        if n_real == 7:
            raise ValueError("learn_swingup produced no controller within 7 steps")
        return excitation, {"real_steps": 900, "val_mean_abs": 0.1}, None

    monkeypatch.setattr(units, "learned_swingup", fake)
    first, info = runner.model("swingup", 0, 1000, learned=True)
    again, info2 = runner.model("swingup", 0, 1000, learned=True)
    assert (
        calls == [(0, 1000)] and info2 == info and info["signature"] == {"source": "learn_swingup"}
    )
    assert (out / "models" / "swingup_seed0_N1000_learned.npz").is_file()
    assert not (out / "models" / "swingup_seed0_N1000.npz").exists()
    assert again.A.shape == first.A.shape
    for _ in range(2):
        with pytest.raises(ValueError, match="no controller"):
            runner.model("swingup", 0, 7, learned=True)
    assert calls[1:] == [(0, 7), (0, 7)] and not list((out / "models").glob("*N7*"))
    with pytest.raises(ValueError, match="a swing-up model, not 'balance'"):
        runner.model("balance", 0, 1000, learned=True)


def test_the_learned_mpc_unit_leaves_its_model_for_the_swing_methods(out, monkeypatch):
    """The koopman_mpc swing-up unit caches learn_swingup's model as Runner.model(learned=True)
    would, so the swing methods reuse it: learn_swingup runs once per seed, not twice."""
    import argparse

    import koopman_pendulum.rl.units as units
    from agents.swingup import EnergySwingUp
    from koopman_models.io.loading import load_model
    from koopman_pendulum.rl.config import budget_for
    from koopman_pendulum.rl.options import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--quick", "--out", str(out), "--no-progress", "--eval-episodes", "1"]
    )
    runner = units.Runner(args, budget_for(args))
    excitation = load_model(out / "models" / "balance_seed0_N1000.npz")
    calls = []

    def fake(seed, n_real):
        calls.append((seed, n_real))
        return excitation, {"real_steps": 900, "val_mean_abs": 0.1}, EnergySwingUp()

    monkeypatch.setattr(units, "learned_swingup", fake)
    unit = runner.classical("swingup", "koopman_mpc", 0, 1000)
    assert unit["real_steps"] == 900 and "error" not in unit
    model, info = runner.model("swingup", 0, 1000, learned=True)
    assert calls == [(0, 1000)]
    assert info["signature"] == {"source": "learn_swingup"} and info["real_steps"] == 900
    assert model.A.shape == excitation.A.shape
    # Run again without its unit (e.g. the swing methods ran first): a valid model is kept;
    # with --force it is rewritten.
    meta = out / "models" / "swingup_seed0_N1000_learned.json"
    before = meta.read_bytes()
    (out / "units" / "swingup__koopman_mpc__seed0__N1000.json").unlink()
    runner.classical("swingup", "koopman_mpc", 0, 1000)
    assert calls == [(0, 1000)] * 2 and meta.read_bytes() == before
    runner.args.force = True
    runner.classical("swingup", "koopman_mpc", 0, 1000)
    assert calls == [(0, 1000)] * 3 and meta.read_bytes() != before
