"""Common mistakes on the command line: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from koopman_pendulum.arguments import output_folder_problem
from koopman_pendulum.cli import main

#: Each subcommand with the arguments it needs besides --out.
JOBS = {
    "demo": [],
    "reproduce": ["--quick"],
    "rl": ["--quick"],
    "lqr": ["--quick"],
    "fit": ["log.csv", "--states", "x,theta", "--inputs", "u"],
}


def _one_line_exit_2(argv, capsys) -> str:
    with pytest.raises(SystemExit) as excinfo:
        main(argv)
    assert excinfo.value.code == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "error:" in err and "Traceback" not in err
    return err


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder nothing can be created in (chmod 555; for root, who ignores modes: /sys)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return folder
    folder.chmod(0o755)
    if os.path.isdir("/sys") and output_folder_problem(Path("/sys/koopman_test")) is not None:
        return Path("/sys")
    pytest.skip("no unwritable folder on this machine")


@pytest.mark.parametrize("job", sorted(JOBS))
def test_out_pointing_at_a_file(job, tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("keep me")
    err = _one_line_exit_2([job, *JOBS[job], "--out", str(target)], capsys)
    assert "--out" in err and "not a folder" in err
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("job", sorted(JOBS))
def test_out_in_an_unwritable_folder(job, tmp_path, capsys):
    folder = _unwritable_folder(tmp_path)
    err = _one_line_exit_2([job, *JOBS[job], "--out", str(folder / "results")], capsys)
    assert "not writable" in err
    if folder != Path("/sys"):
        folder.chmod(0o755)


def test_out_below_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    err = _one_line_exit_2(["demo", "--out", str(tmp_path / "afile" / "sub")], capsys)
    assert "is not a folder" in err


#: Refused option values, by the message of the option's type (koopman_pendulum.arguments).
BAD_VALUES: dict[str, list[list[str]]] = {
    "must be a positive integer": [
        ["demo", "--steps", "-5"],
        ["demo", "--rollouts", "0"],
        ["rl", "--eval-points", "-1"],
        ["rl", "--eval-points", "0"],
        ["rl", "--eval-episodes", "0"],
        ["rl", "--n-real", "0"],
        ["fit", "log.csv", "--p", "0"],
    ],
    "must be a non-negative integer": [["rl", "--seeds", "-1"]],
    "must be a finite number > 0": [["rl", "--steps-scale", v] for v in ("0", "nan", "inf")],
    "must be a finite number >= 0": [
        ["rl", "--surrogate-data-margin", v] for v in ("-0.1", "nan", "inf")
    ],
    "must be a positive number of workers": [
        ["lqr", "--n-jobs", "0"],
        ["reproduce", "--n-jobs", "0"],
    ],
    "expected an integer": [["rl", "--seeds", "x"], ["reproduce", "--n-jobs", "two"]],
    "expected a number": [["rl", "--surrogate-data-margin", "of"]],
}


@pytest.mark.parametrize(
    "argv, message", [(argv, message) for message, cases in BAD_VALUES.items() for argv in cases]
)
def test_bad_option_values(argv, message, tmp_path, capsys):
    err = _one_line_exit_2([*argv, "--out", str(tmp_path / "o")], capsys)
    option = argv[-2]
    assert f"argument {option}: {message}" in err, err
    assert not (tmp_path / "o").exists()


def test_rl_budget_refuses_explicit_zero_rather_than_using_the_default():
    import argparse

    from koopman_pendulum.rl.config import budget_for

    args = argparse.Namespace(
        quick=True, steps_scale=1.0, seeds=None, n_real=None, eval_episodes=0, eval_points=None
    )
    with pytest.raises(ValueError, match="--eval-episodes"):
        budget_for(args)
