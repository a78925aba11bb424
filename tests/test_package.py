"""The public names of each package resolve to what the issues promise."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest


def test_koopman_models_sweep_is_the_function_even_after_submodule_imports():
    code = (
        "import koopman_models.selection.sweep as module\n"
        "import koopman_models.pq_edmd\n"
        "from koopman_models import sweep, PQEDMD, Trajectory, pq_indices\n"
        "assert callable(sweep) and sweep is module.sweep, sweep\n"
        "assert PQEDMD is koopman_models.pq_edmd.PQEDMD\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_koopman_models_never_imports_pendulum_env_or_agents():
    code = (
        "import sys, koopman_models\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('pendulum_env', 'agents')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_all_names_exist():
    for package in ("koopman_models", "pendulum_env"):
        module = importlib.import_module(package)
        for name in getattr(module, "__all__", ()):
            assert getattr(module, name) is not None, (package, name)


@pytest.mark.slow
def test_agents_exports_resolve_lazily():
    code = (
        "import sys, agents\n"
        "assert 'stable_baselines3' not in sys.modules and 'control' not in sys.modules\n"
        "from agents import KoopmanLQR, LinearizedLQR, EnergySwingUp, RLAgent, make_agent\n"
        "from agents import get_hyperparams, evaluate_agent, region_of_attraction\n"
        "assert all(callable(f) for f in (KoopmanLQR, RLAgent, make_agent, get_hyperparams))\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
