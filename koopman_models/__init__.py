"""Koopman linear predictors from data: orthogonal-polynomial p-q bases with function embeddings.

The package works on arrays and knows nothing of any particular system. Public names are
imported lazily so that ``import koopman_models`` stays cheap.

Examples
--------
>>> from koopman_models import pq_indices
>>> pq_indices(n=4, p=3, q=1.3).shape
(32, 4)
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "pq_indices": "koopman_models.indices",
    "full_tensor_indices": "koopman_models.indices",
    "count_pq_indices": "koopman_models.indices",
    "get_family": "koopman_models.polynomials",
    "FAMILIES": "koopman_models.polynomials",
    "TrigEmbedding": "koopman_models.embeddings",
    "FunctionEmbedding": "koopman_models.embeddings",
    "PolynomialBasis": "koopman_models.basis",
    "AffineScaling": "koopman_models.basis",
    "Trajectory": "koopman_models.data",
    "as_trajectories": "koopman_models.data",
    "PQEDMD": "koopman_models.edmd",
    "sweep": "koopman_models.sweep",
    "SweepResult": "koopman_models.sweep",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'koopman_models' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
