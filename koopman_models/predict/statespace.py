r"""Linear models of a bilinear lifted predictor at an operating point.

One lifted step :math:`z^+ = A z + B u + \sum_i u_i N_i z` has the derivatives
:math:`\partial z^+/\partial z = A + \sum_i u_i N_i` and
:math:`\partial z^+/\partial u_i = B_{:,i} + N_i z`: at the operating point
:math:`(z_{op}, u_{op})` the state matrix is :math:`A + \sum_i u_{op,i} N_i` and the input matrix
:math:`B + [N_1 z_{op}, \dots, N_r z_{op}]`. For ``N = 0`` both reduce to ``A`` and ``B``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_models.checks import as_float_array

__all__ = ["operating_point_matrices"]


def operating_point_matrices(
    a: np.ndarray, b: np.ndarray, n: np.ndarray, z_op: np.ndarray | None, u_op: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(A_op, B_op)``; ``z_op`` (d,) or None (input matrix ``B``), ``u_op`` (r,) or None (0).

    Raises
    ------
    ValueError
        For a ``z_op`` or ``u_op`` of the wrong shape or with non-finite values.
    """
    r = b.shape[1]
    a_op = np.array(a, dtype=float)
    b_op = np.array(b, dtype=float)
    if u_op is not None:
        u = np.atleast_1d(as_float_array(u_op, "u_op"))
        if u.shape != (r,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u_op must be {r} finite input value(s), got {u_op!r}")
        a_op += np.einsum("i,ijk->jk", u, n)
    if z_op is not None:
        z = np.asarray(z_op, dtype=float)
        if z.shape != (a.shape[0],):
            raise ValueError(f"x_op must be one state (n,), its lift has shape {z.shape}")
        b_op += np.einsum("ijk,k->ji", n, z)
    return a_op, b_op
