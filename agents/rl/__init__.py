"""stable-baselines3 agents: construction (:mod:`.agent`), rl-zoo3 hyperparameters
(:mod:`.hyperparams`), checkpoints (:mod:`.checkpoint`) and evaluation (:mod:`.evaluation`).

The names of :mod:`.agent` are reached here lazily (``from agents.rl import make_agent`` keeps
working), so that ``agents.rl.hyperparams`` is read without importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(f"module 'agents.rl' has no attribute {name!r}")
    return getattr(importlib.import_module("agents.rl.agent"), name)
