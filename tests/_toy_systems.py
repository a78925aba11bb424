"""Small systems that lie exactly in a model class, for recovery tests."""

from __future__ import annotations

import numpy as np

from koopman_models import Trajectory


def bilinear_rollout(x0, u) -> Trajectory:
    """x1+ = 0.9 x1 + 0.1 u,  x2+ = 0.8 x2 + 0.3 u x1 + 0.05 u (bilinear in Ψ = [1, x1, x2])."""
    xs = [np.asarray(x0, float)]
    for uk in u:
        x1, x2 = xs[-1]
        xs.append(np.array([0.9 * x1 + 0.1 * uk, 0.8 * x2 + 0.3 * uk * x1 + 0.05 * uk]))
    return Trajectory(np.array(xs), np.asarray(u)[:, None], dt=0.1)
