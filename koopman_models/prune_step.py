"""The pruning step of a fit (``prune="robust" | "paper"``).

After the fit, the per-observable one-step errors of :mod:`koopman_models.pruning` (eq. 11 or
its robust variant; for bilinear fits the residual includes the ``u_i N_i ψ`` terms), the
threshold of eq. (12) and the mask of eq. (13); the dropped indices go
to ``dropped_["pruned"]`` and the model is refitted once on the kept observables (no iteration:
the paper prunes once, and a second pass would move the threshold again).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_models.least_squares import (
    LinearFit,
    QRFactorization,
    bilinear_regressors,
    solve_on,
    stack_input_matrix,
)
from koopman_models.pruning import accuracy_errors, prune_mask, pruning_threshold

__all__ = ["prune_and_refit"]


def prune_and_refit(
    fit: LinearFit,
    fac: QRFactorization,
    psi_x: np.ndarray,
    psi_y: np.ndarray,
    inputs: np.ndarray,
    alpha_set: np.ndarray,
    constant_full: int,
    variant: str,
    alpha: float,
    fit_info: dict[str, Any],
) -> tuple[LinearFit, np.ndarray]:
    """Prune ``fit`` once and refit on the kept observables.

    ``psi_x`` / ``psi_y`` hold the full basis; the errors and the threshold go to ``fit_info``
    (``"pruning_errors"``, ``"pruning_threshold"``). Returns the (re)fit and the pruned
    multi-indices, shape ``(j, m)``.
    """
    kept = fit.kept
    order1 = np.abs(alpha_set).sum(axis=1) == 1
    px, py = psi_x[:, kept], psi_y[:, kept]
    u_reg, b_reg = inputs, fit.b
    if fac.bilinear:  # the products u_i ψ_j are inputs of the one-step residual
        assert fit.n is not None
        u_reg = bilinear_regressors(px, inputs, fit.constant)
        b_reg = stack_input_matrix(fit.b, fit.n, fit.constant)
    errors = accuracy_errors(px, py, u_reg, fit.a, b_reg, variant=variant)
    prot_k = order1[kept]
    mask = prune_mask(errors, prot_k, constant_index=fit.constant)
    fit_info["pruning_errors"] = errors
    fit_info["pruning_threshold"] = pruning_threshold(errors, prot_k)
    if mask.all():
        return fit, np.zeros((0, alpha_set.shape[1]), dtype=np.int64)
    pruned = alpha_set[kept[~mask]]
    return solve_on(fac, kept[mask], constant_full, alpha), pruned
