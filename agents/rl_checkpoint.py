"""Deprecated path of :mod:`agents.rl.checkpoint` (removed in the next release)."""

import sys
import warnings

import agents.rl.checkpoint

warnings.warn(
    "agents.rl_checkpoint moved to agents.rl.checkpoint", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = agents.rl.checkpoint
