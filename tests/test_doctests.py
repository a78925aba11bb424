"""Every ``>>>`` example in the packages runs and prints what it shows.

The old import paths (:mod:`koopman_models.compat`, the ``agents`` shims) are not collected: they
only warn and hand over the new module, whose examples run under its own name.
"""

from __future__ import annotations

import doctest
import importlib
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("koopman_models", "pendulum_env", "agents", "koopman_pendulum")
#: The shims of moved modules: importing them only warns.
SHIMS = {"agents.recovery", "agents.rl_checkpoint", "agents.rl_evaluation", "agents.hyperparams"}


def _module_names() -> list[str]:
    names = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name = ".".join(parts)
            if name not in SHIMS and ">>>" in path.read_text(encoding="utf-8"):
                names.append(name)
    return names


@pytest.mark.parametrize("name", _module_names())
def test_the_examples_of_the_module_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an example that writes a file writes it here
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in finder.find(module, name) if t.examples]
    assert tests, f"{name} has '>>>' but no example was found"
    for test in tests:
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_the_shim_list_is_the_agents_deprecated_modules():
    for name in SHIMS:
        text = (ROOT / (name.replace(".", "/") + ".py")).read_text(encoding="utf-8")
        assert "DeprecationWarning" in text, name
