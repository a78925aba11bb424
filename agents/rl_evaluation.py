"""Deprecated path of :mod:`agents.rl.evaluation` (removed in the next release)."""

import sys
import warnings

import agents.rl.evaluation

warnings.warn(
    "agents.rl_evaluation moved to agents.rl.evaluation", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = agents.rl.evaluation
