"""Does the surrogate env stay in the angle band under a sine input as long as the real env?

The check of the model-trust issue: a model of rollouts around the upright, selected by the
default :func:`koopman_models.selection.sweep.sweep`, becomes a
:class:`pendulum_env.surrogate.KoopmanSurrogateEnv` (balance task); both envs start from the same
state near the upright and get the same open-loop input ``u_t = amplitude · sin(ω t)``. The upright
is unstable, so the rod falls in both: the measure is the step at which each env terminates
(angle band ``|θ| > 0.5`` rad or track), and the angular speed there. A model that is accurate
*and* bounded falls when the plant falls; a lifted model with spurious unstable modes falls
early, at a much larger speed (measured: step 35 at ω = −32 rad/s with a
plain trig fit).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "BandResult",
    "fit_plain_upright_model",
    "fit_upright_model",
    "steps_in_band",
    "upright_split",
]

#: The input of the check: ``0.3 sin(2π t)`` (1 Hz, amplitude 0.3).
SINE_AMPLITUDE = 0.3
SINE_OMEGA = 2.0 * math.pi


@dataclass
class BandResult:
    """Steps until termination of one env under the sine input, the reason, and the last state."""

    steps: int
    reason: str
    last_state: np.ndarray


def steps_in_band(
    env: Any,
    start: ArrayLike,
    *,
    amplitude: float = SINE_AMPLITUDE,
    omega: float = SINE_OMEGA,
    max_steps: int = 1000,
) -> BandResult:
    """Run ``env`` open loop from ``start`` under ``u = amplitude · sin(omega · t)`` [t in s];
    returns the step of termination (``max_steps`` if none) and the last observed state.

    Raises
    ------
    ValueError
        For ``max_steps`` < 1.
    """
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    obs, _ = env.reset(seed=0, options={"state": np.asarray(start, dtype=float)})
    dt = float(env.unwrapped.dt)
    reason = "none"
    for k in range(int(max_steps)):
        u = amplitude * math.sin(omega * k * dt)
        obs, _, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
        if terminated or truncated:
            reason = str(info.get("termination", "truncated" if truncated else "terminated"))
            return BandResult(k + 1, reason, np.asarray(obs, dtype=float))
    return BandResult(int(max_steps), reason, np.asarray(obs, dtype=float))


def upright_split(n_rollouts: int = 40, seed: int = 0) -> tuple[list[Any], list[Any]]:
    """``upright_rollouts(n_rollouts, seed=seed)`` as tuples, split 50 / 50 into training and
    validation."""
    from pendulum_env.control_data import upright_rollouts
    from pendulum_env.rollouts import as_tuples, split_rollouts

    train, val = split_rollouts(as_tuples(upright_rollouts(n_rollouts, seed=seed)), (0.5, 0.5))
    return train, val


def fit_upright_model(n_rollouts: int = 40, seed: int = 0, **sweep_kw: Any) -> tuple[Any, Any]:
    """The default sweep's model (``trig=[2]``) of :func:`upright_split`. Returns
    ``(model, SweepResult)``."""
    from koopman_models.selection.sweep import sweep

    train, val = upright_split(n_rollouts, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sweep(train, val, trig=[2], progress=False, **sweep_kw)
    return res.best, res


def fit_plain_upright_model(n_rollouts: int = 40, seed: int = 0) -> Any:
    """The issue's plain lifted trig fit, ``PQEDMD("chebyshev_t", 3, 0.7, trig=[2])``, on the
    training half of :func:`upright_split` (the reference that falls early)."""
    from koopman_models.pq_edmd import PQEDMD

    train, _ = upright_split(n_rollouts, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return PQEDMD(family="chebyshev_t", p=3, q=0.7, trig=[2]).fit(train)
