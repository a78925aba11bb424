r"""State recovery ``C`` of a fit.

Analytic when the constant and every order-one element are in the basis (always, except for
the p-q set with ``p = 1``): ``basis.recovery_matrix()`` maps :math:`\Psi \to t` exactly (from
:math:`\pi_1(t) = c_0 + c_1 t`), the inverse scaling maps :math:`t \to e`, and the rows of the
states are taken (``recovery_ == "analytic"``). Otherwise the least-squares projection of
eq. (8), :math:`C = X\,\Psi(X)^+`, by ``lstsq`` over all training states
(``recovery_ == "projection"``). With ``trig_mode="replace"`` the angles are not embedded
variables: ``C`` then returns the embedded variables ``e`` (``C.shape[0] == m``), and
:meth:`koopman_models.pq_edmd.PQEDMD.predict` applies the embedding's inverse (``atan2`` and
unwrapping in time, the first sample on the branch of ``x0``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

__all__ = ["recovery_matrix", "state_rows"]


def recovery_matrix(
    basis: Any,
    psi: np.ndarray,
    emb: np.ndarray,
    states: np.ndarray,
    target_rows: np.ndarray | None,
) -> tuple[np.ndarray, str]:
    """``(C, how)``: to the states, or to the embedded variables when ``target_rows`` is None.

    ``psi`` is the final basis at every training state, ``emb`` the embedded states.
    """
    # Exact: e_j = (ψ_{e_j} - c0 ψ_0) / (c1 s_j) - o_j / s_j, from π_1(t) = c0 + c1 t.
    rec = basis.recovery_matrix(to="e")
    if rec is not None:
        rec = np.asarray(rec, dtype=float)
        c_mat = rec if target_rows is None else rec[target_rows]
        return np.ascontiguousarray(c_mat), "analytic"
    # Eq. (8): C = X Ψ(X)^+ as a least-squares problem over all training states.
    target = emb if target_rows is None else states
    w, *_ = scipy.linalg.lstsq(psi, target, lapack_driver="gelsy", check_finite=False)
    return np.ascontiguousarray(w.T), "projection"


def state_rows(embedding: Any, n: int) -> np.ndarray:
    """Positions of the states among the embedded variables (append mode)."""
    rows = np.asarray(embedding.state_output_indices, dtype=int)
    if rows.shape != (n,) or (rows < 0).any():
        raise RuntimeError(f"embedding does not keep every state: {rows}")
    return rows
