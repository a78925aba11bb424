r"""Open-loop rollouts of a lifted (bi)linear predictor.

:math:`z_{k+1} = A z_k + B u_k + \sum_i u_{k,i} N_i z_k`, :math:`\hat x_k = C z_k`:

The input checks of :meth:`koopman_models.pq_edmd.PQEDMD.predict` and the recursion itself (one
matrix product per step for the whole batch; no loop over trajectories).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from koopman_models.checks import as_float_array
from koopman_models.io.store import StoredTrajectory

__all__ = [
    "PREDICTION_BATCH_FLOATS",
    "STATE_COPIES",
    "batched_inputs",
    "linear_rollout",
    "prediction_batches",
    "trajectory_predictions",
]

#: Values of one batch of :func:`prediction_batches` (8 Mi floats, 64 MiB): as many
#: trajectories as their lifted rollouts and the copies of states and predictions that
#: scoring takes, ``(T + 1) × (d + 10 n)`` values each, fit in. Long logs give thousands of
#: validation and test windows; scored at once, 8000 windows of 200 steps with 77 observables
#: would hold about 1 GB.
PREDICTION_BATCH_FLOATS = 8 * 2**20
#: Copies of a trajectory's states (n values per sample) a scored batch holds: the states
#: and predictions, their concatenations, the differences, their absolute values and
#: squares, masks (measured with tracemalloc: about 8; 10 leaves room).
STATE_COPIES = 10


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


def prediction_batches(
    model: Any, trajectories: Sequence[Any], max_floats: int = PREDICTION_BATCH_FLOATS
) -> Iterator[tuple[list[np.ndarray], list[np.ndarray]]]:
    """The states of consecutive batches of ``trajectories`` and ``model``'s predictions of
    them (:func:`trajectory_predictions`), in order: ``(states, predictions)`` lists per batch.

    A batch holds as many trajectories as fit in ``max_floats`` values, ``(T + 1) × (d +``
    :data:`STATE_COPIES` ``n)`` each (at least one trajectory): memory bounded by the batch,
    whatever the number of trajectories; stored trajectories (:mod:`koopman_models.io.store`)
    are read a batch at a time. Data that fit in one batch are predicted as
    :func:`trajectory_predictions` predicts them whole.
    """
    d = int(np.shape(getattr(model, "A_", np.zeros((1, 1))))[0])
    width = d + STATE_COPIES * int(getattr(model, "n_states_", 1))
    steps = getattr(trajectories, "n_steps", None)  # a store's index; else read each one's
    steps = [t.n_steps for t in trajectories] if steps is None else steps
    start, floats = 0, 0
    for i, n_steps in enumerate([*steps, None]):
        size = 0 if n_steps is None else (int(n_steps) + 1) * width
        if i > start and (n_steps is None or floats + size > max_floats):
            batch = [_read(trajectories[k]) for k in range(start, i)]
            yield [t.states for t in batch], trajectory_predictions(model, batch)
            start, floats = i, 0
        floats += size


def _read(trajectory: Any) -> Any:
    """A stored trajectory with its rows read (numpy arrays); any other as it is."""
    if isinstance(trajectory, StoredTrajectory):
        return StoredTrajectory(
            np.asarray(trajectory.states), np.asarray(trajectory.inputs), trajectory.dt
        )
    return trajectory
