"""Deprecated path of :mod:`agents.rest_recovery` (removed in the next release)."""

import sys
import warnings

import agents.rest_recovery

warnings.warn("agents.recovery moved to agents.rest_recovery", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = agents.rest_recovery
