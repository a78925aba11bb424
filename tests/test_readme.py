"""The README's commands and its tour stay true."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_two_opening_commands_are_the_main_job_and_the_ci_test_command():
    commands = re.findall(r"```bash\n(.*?)\n```", README, flags=re.S)[:2]
    assert "koopman-pendulum reproduce" in commands[0]
    assert commands[1] == "bash scripts/test.sh"
    assert "bash scripts/test.sh" in (ROOT / ".ci" / "run").read_text()


@pytest.mark.slow
def test_the_tour_runs(tmp_path, monkeypatch, capsys):
    code = re.search(r"```python\n(.*?)```", README, flags=re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme_tour"})
    assert (tmp_path / "laguerre.npz").stat().st_size > 0
    lines = capsys.readouterr().out.splitlines()
    recommended, n_shape = lines[0].split(" ", 1)
    assert 0.0 < float(recommended) < 0.05  # ε of the recommended model on the test rollouts
    assert n_shape.startswith("(1, ")  # one input: N is (1, d, d)
    assert 0.0 < float(lines[1]) < 0.5  # ε of the stabilized plain trig model
