"""The stabilisation step of a fit (``stabilize=``).

The plain fit of a trig basis has spurious modes of modulus 1.1-2 even after the exact
dependencies are gone (near-dependencies the data barely excite), and long open-loop rollouts
explode. ``stabilize="clip"`` (and ``"norm"``, ``"none"``) replaces the final least squares by
:func:`koopman_models.stability.stable_fit` (see there); ``"schur_clip"`` / ``"reflect"``
post-process ``A`` without the data (:func:`koopman_models.stability.stabilize`). With pruning,
the pruning errors come from the plain fit and the stabilisation applies to the refit on the kept
observables.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from koopman_models.least_squares import LinearFit, bilinear_regressors, split_input_matrix
from koopman_models.params import STABLE_FIT_METHODS
from koopman_models.stability import stabilize, stable_fit

__all__ = ["stabilized"]


def stabilized(
    fit: LinearFit,
    psi_x: np.ndarray,
    psi_y: np.ndarray,
    inputs: np.ndarray,
    method: str,
    method_kw: Mapping[str, Any] | None,
    alpha: float,
    fit_info: dict[str, Any],
    bilinear: bool = False,
) -> LinearFit:
    """``fit`` stabilised by ``method``; ``psi_x`` / ``psi_y`` hold the full basis.

    The diagnostics of ``stable_fit`` go to ``fit_info["stability"]``. A bad ``method_kw``
    raises ValueError. A ``bilinear`` fit passes the products ``u_i ψ_j`` to ``stable_fit`` as
    further inputs (``ρ(A)`` is constrained; ``N`` is refitted with ``B``); the data-free methods
    change ``A`` only.
    """
    kept, const = fit.kept, fit.constant
    a_mat, b_mat, n_mat = fit.a, fit.b, fit.n
    r = inputs.shape[1]
    u_reg = bilinear_regressors(psi_x[:, kept], inputs, const) if bilinear else inputs
    kw = dict(method_kw or {})
    kw.pop("return_info", None)
    try:
        if method in STABLE_FIT_METHODS:
            # Data-aware: replaces the final least squares (whitened coordinates).
            a_mat, b_mat, st_info = stable_fit(
                psi_x[:, kept],
                psi_y[:, kept],
                u_reg,
                method=method,
                alpha=alpha,
                constant_index=const,
                return_info=True,
                **kw,
            )
            fit_info["stability"] = st_info
            if bilinear:
                b_mat, n_mat = split_input_matrix(np.asarray(b_mat, dtype=float), r, const)
        else:  # data-free Schur clipping / reflection of the fitted A
            data_free = "clip" if method == "schur_clip" else "reflect"
            a_mat = stabilize(a_mat, b_mat, method=data_free, constant_index=const, **kw)
    except TypeError as exc:
        raise ValueError(f"invalid stabilize_kw {kw!r}: {exc}") from exc
    a_mat = np.ascontiguousarray(a_mat, dtype=float)
    b_mat = np.ascontiguousarray(b_mat, dtype=float)
    return LinearFit(a_mat, b_mat, kept, const, n_mat)
