"""Deprecated path of :mod:`agents.rl.hyperparams` (removed in the next release)."""

import sys
import warnings

import agents.rl.hyperparams

warnings.warn("agents.hyperparams moved to agents.rl.hyperparams", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = agents.rl.hyperparams
