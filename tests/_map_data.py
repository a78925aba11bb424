"""Rollouts of small discrete-time maps under uniform random inputs, for the model tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from koopman_models.data import Trajectory


def random_input_rollouts(
    step: Callable[[np.ndarray, float], np.ndarray],
    n_states: int,
    n_traj: int,
    T: int,
    seed: int,
    dt: float = 0.05,
) -> list[Trajectory]:
    """``n_traj`` rollouts of ``x+ = step(x, u)`` of ``T`` steps, ``x0`` and ``u`` ~ U(-1, 1).

    The draws per rollout are the inputs first, then the start (one generator of ``seed``).
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_traj):
        u = rng.uniform(-1, 1, T)
        x = np.empty((T + 1, n_states))
        x[0] = rng.uniform(-1, 1, n_states)
        for k in range(T):
            x[k + 1] = step(x[k], u[k])
        out.append(Trajectory(x, u, dt))
    return out
