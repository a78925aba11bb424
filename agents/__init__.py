"""Controllers for the cart-pendulum: LQR baselines, Koopman LQR, energy swing-up, SB3 agents,
the constrained Koopman MPC and the data-only swing-up learning loop (:func:`learn_swingup`).

Every controller is an :class:`agents.policy.Policy` (stable-baselines3's
``predict(obs, state, episode_start, deterministic)``), so one closed-loop evaluation serves all of
them: batched on the plant (:mod:`agents.evaluation`) or through SB3 envs
(:mod:`agents.rl.evaluation`), each run judged by an :class:`agents.success.SuccessCriterion`.

Public names are imported lazily (``agents.KoopmanLQR`` loads :mod:`agents.lqr` on first use), so
``import agents`` stays cheap and does not pull in python-control or the models.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "LinearizedLQR": "agents.lqr",
    "KoopmanLQR": "agents.lqr",
    "KoopmanMPC": "agents.mpc",
    "lqr_gain": "agents.lqr",
    "EnergySwingUp": "agents.swingup",
    "ConstrainedKoopmanMPC": "agents.constrained_mpc",
    "KoopmanDynamics": "agents.koopman_dynamics",
    "learn_swingup": "agents.swingup_learning",
    "SwingUpResult": "agents.swingup_learning",
    "recovery_sweep": "agents.rest_recovery",
    "RecoveryResult": "agents.rest_recovery",
    "simulate": "agents.evaluation",
    "region_of_attraction": "agents.evaluation",
    "evaluate_controller": "agents.evaluation",
    "Measurement": "agents.evaluation",
    "Policy": "agents.policy",
    "save_controller": "agents.controller_files",
    "load_controller": "agents.controller_files",
    "load_runtime": "agents.runtime",
    "design_rig_lqr": "agents.rig_design",
    "design_rig_mpc": "agents.rig_design",
    "check_swingup_env": "agents.swingup_learning",
    "StatePolicy": "agents.policy",
    "SuccessCriterion": "agents.success",
    "BALANCE_SETTLED": "agents.success",
    "BALANCE_HELD": "agents.success",
    "SWINGUP_CAUGHT": "agents.success",
    "RLAgent": "agents.rl.agent",
    "make_agent": "agents.rl.agent",
    "get_hyperparams": "agents.rl.hyperparams",
    "evaluate_agent": "agents.rl.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'agents' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
