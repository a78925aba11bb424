"""Koopman linear predictors from data: orthogonal-polynomial p-q bases with function embeddings.

The package works on arrays and knows nothing of any particular system.

Examples
--------
>>> from koopman_models import pq_indices
>>> pq_indices(n=4, p=3, q=1.3).shape
(32, 4)
"""

from __future__ import annotations

# Imported eagerly, so that every public name is the object itself. No submodule shares a public
# name (the sweep lives in ``selection.sweep``): an import of such a submodule would rebind it.
from koopman_models import compat
from koopman_models.bases.basis import AffineScaling, PolynomialBasis
from koopman_models.bases.embeddings import FunctionEmbedding, TrigEmbedding, build_embedding
from koopman_models.bases.indices import count_pq_indices, full_tensor_indices, pq_indices
from koopman_models.bases.polynomials import FAMILIES, get_family
from koopman_models.data import Trajectory, as_trajectories
from koopman_models.io.loading import load_model
from koopman_models.model_factory import make_model
from koopman_models.options import BasisOptions, FitOptions, PredictorOptions
from koopman_models.pq_edmd import PQEDMD, NotFittedError
from koopman_models.selection.cv import CrossValidatedSweep, cross_validated_sweep, reselect
from koopman_models.selection.rule import select_best
from koopman_models.selection.sweep import SweepResult, sweep
from koopman_models.version import VERSION

__version__ = VERSION

compat.install(__name__, compat.KOOPMAN_MODELS_MOVED)

__all__ = [
    "FAMILIES",
    "PQEDMD",
    "AffineScaling",
    "BasisOptions",
    "CrossValidatedSweep",
    "FitOptions",
    "FunctionEmbedding",
    "NotFittedError",
    "PolynomialBasis",
    "PredictorOptions",
    "SweepResult",
    "Trajectory",
    "TrigEmbedding",
    "as_trajectories",
    "build_embedding",
    "count_pq_indices",
    "cross_validated_sweep",
    "full_tensor_indices",
    "get_family",
    "load_model",
    "make_model",
    "pq_indices",
    "reselect",
    "select_best",
    "sweep",
]
