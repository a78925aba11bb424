"""The CLI builds every parser without loading numpy; the distribution installs no `scripts`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Packages the CLI must not import to show its help (each costs tens of milliseconds or more).
HEAVY = ("numpy", "scipy", "matplotlib", "gymnasium", "torch", "koopman_models", "pendulum_env")


def _imported_modules(code: str) -> set[str]:
    """Top-level names of every module ``python -X importtime -c code`` imported."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    names = set()
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            name = line.rsplit("|", 1)[1].strip()
            if name != "imported package":
                names.add(name.split(".")[0])
    assert names, proc.stderr[:500]  # -X importtime did report
    return names


def test_building_the_parser_imports_no_heavy_package():
    names = _imported_modules("import koopman_pendulum.cli as c; c.build_parser()")
    assert "koopman_pendulum" in names
    assert not names & set(HEAVY), sorted(names & set(HEAVY))


def test_help_runs_and_lists_every_job():
    proc = subprocess.run(
        [sys.executable, "-m", "koopman_pendulum.cli", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    for job in ("demo", "reproduce", "rl", "lqr", "fit", "swingup"):
        assert job in proc.stdout


@pytest.mark.parametrize("job", ["demo", "reproduce", "rl", "lqr", "fit", "swingup"])
def test_each_subcommand_help_imports_no_heavy_package(job):
    code = (
        "import koopman_pendulum.cli as c\n"
        "try:\n"
        f"    c.main([{job!r}, '--help'])\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0\n"
    )
    names = _imported_modules(code)
    assert not names & set(HEAVY), sorted(names & set(HEAVY))


def test_the_distribution_installs_no_scripts_package():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    include = meta["tool"]["setuptools"]["packages"]["find"]["include"]
    assert "koopman_pendulum*" in include
    assert not [p for p in include if p.split("*")[0].split(".")[0] == "scripts"], include
    assert meta["project"]["scripts"]["koopman-pendulum"] == "koopman_pendulum.cli:main"
    assert not (ROOT / "scripts" / "__init__.py").exists()
