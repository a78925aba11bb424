"""The console entry point and its demo job, end to end."""

from __future__ import annotations

import pytest

from koopman_pendulum.cli import main


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as excinfo:
        main(["--help"])
    assert excinfo.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_unknown_subcommand_is_an_error():
    with pytest.raises(SystemExit) as excinfo:
        main(["no-such-job"])
    assert excinfo.value.code == 2


def test_demo_writes_figure_and_summary(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--rollouts", "2", "--steps", "50"]) == 0
    figure = tmp_path / "excited_rollouts.png"
    assert figure.stat().st_size > 10_000
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in lines[1:3]]
    assert [row[0] for row in rows] == ["0", "1"]
    assert all(row[1] == "50" for row in rows)


def test_fit_help_lists_the_log_options(capsys):
    with pytest.raises(SystemExit) as excinfo:
        main(["fit", "--help"])
    assert excinfo.value.code == 0
    out = capsys.readouterr().out
    for option in ("--estimate-velocities", "--counts-per-meter", "--counts-per-rev", "minari:"):
        assert option in out


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as excinfo:
        main(["demo", "--steps", "many"])
    assert excinfo.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err]
    assert err.startswith("koopman-pendulum demo: error: argument --steps")
