r"""Open-loop rollouts of a lifted (bi)linear predictor.

:math:`z_{k+1} = A z_k + B u_k + \sum_i u_{k,i} N_i z_k`, :math:`\hat x_k = C z_k`:

The input checks of :meth:`koopman_models.pq_edmd.PQEDMD.predict` and the recursion itself (one
matrix product per step for the whole batch; no loop over trajectories).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_models.checks import as_float_array

__all__ = ["batched_inputs", "linear_rollout", "trajectory_predictions"]


def batched_inputs(x0: np.ndarray, inputs: Any, r: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(x0, u, batched)`` with ``x0`` of shape (B, n) and ``u`` of shape (B, T, r).

    ``x0`` is (n,) or (B, n) (already checked); ``inputs`` (T, r) or (T,) for ``r = 1``, batched
    (B, T, r) or (B, T). ValueError on other shapes and non-finite inputs.
    """
    if x0.ndim > 2:
        raise ValueError(f"x0 must have shape (n,) or (B, n), got {x0.shape}")
    batched = x0.ndim == 2
    u = as_float_array(inputs, "inputs")
    if batched:
        nb = x0.shape[0]
        if u.ndim == 2 and r == 1:
            u = u[..., None]
        if u.ndim != 3 or u.shape[0] != nb or u.shape[2] != r:
            raise ValueError(
                f"with x0 of shape {x0.shape}, inputs must have shape ({nb}, T, {r})"
                + (f" or ({nb}, T)" if r == 1 else "")
                + f", got {u.shape}"
            )
    else:
        if u.ndim == 1 and r == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != r:
            raise ValueError(
                f"inputs must have shape (T, {r})"
                + (" or (T,)" if r == 1 else "")
                + f" for x0 of shape {x0.shape}, got {u.shape}"
            )
        x0 = x0[None]
        u = u[None]
    if not np.all(np.isfinite(u)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(u))[0])
        raise ValueError(f"inputs have a non-finite value at index {bad}")
    return x0, u, batched


def linear_rollout(
    z0: np.ndarray,
    u: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    n: np.ndarray | None = None,
) -> np.ndarray:
    """``C z_k`` for ``k = 0 … T``, shape (B, T+1, rows of C).

    ``z0`` has shape (B, d), ``u`` (B, T, r); ``n`` (r, d, d) adds the bilinear terms
    ``Σ_i u_i N_i z_k`` (None or all zeros: the linear recursion).

    Overflow gives inf/nan entries silently (the caller reports divergence).
    """
    nb, n_steps, _ = u.shape
    a_t = a.T
    bu = u @ b.T  # (B, T, d): input contributions precomputed in one product
    z = np.empty((nb, n_steps + 1, a_t.shape[0]))
    z[:, 0] = z0
    bilinear = n is not None and bool(np.any(n))
    if bilinear:
        assert n is not None
        r = u.shape[2]
        d = a.shape[0]
        g = np.concatenate([a_t] + [n[i].T for i in range(r)], axis=1)  # (d, (1 + r) d)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_steps):
            if bilinear:
                w = z[:, k] @ g
                zn = w[:, :d] + bu[:, k]
                for i in range(r):
                    zn += u[:, k, i : i + 1] * w[:, (i + 1) * d : (i + 2) * d]
                z[:, k + 1] = zn
            else:
                np.add(z[:, k] @ a_t, bu[:, k], out=z[:, k + 1])
        return z @ c.T


def trajectory_predictions(model: Any, trajectories: Any) -> list[np.ndarray]:
    """Open-loop predictions of ``model`` along each trajectory: from its first state under its
    inputs, ``(n_steps + 1, n_states)`` each (``model``: a fitted ``PQEDMD``).

    A re-lifted model runs one batched rollout (its per-step cost is overhead-bound): the inputs
    are padded at the end to the longest trajectory and each prediction is cut to its own length
    (the rollout is causal, so the padding changes nothing). Other models predict one trajectory
    at a time.
    """
    if model.predictor != "relifted":
        return [model.predict(t.states[0], t.inputs) for t in trajectories]
    n_max = max(t.n_steps for t in trajectories)
    u = np.zeros((len(trajectories), n_max, model.n_inputs_))
    for i, t in enumerate(trajectories):
        u[i, : t.n_steps] = t.inputs
    x_hat = model.predict(np.stack([t.states[0] for t in trajectories]), u)
    return [x_hat[i, : t.n_steps + 1] for i, t in enumerate(trajectories)]
