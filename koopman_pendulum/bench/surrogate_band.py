"""Does the surrogate env stay in the angle band under a sine input as long as the real env?

The check of the model-trust issue: a model of rollouts around the upright, selected by the
default :func:`koopman_models.basis_sweep.sweep`, becomes a
:class:`pendulum_env.surrogate.KoopmanSurrogateEnv` (balance task); both envs start from the same
state near the upright and get the same open-loop input ``u_t = amplitude · sin(ω t)``. The upright
is unstable, so the rod falls in both: the measure is the step at which each env terminates
(angle band ``|θ| > 0.5`` rad or track), and the angular speed there. A model that is accurate
*and* bounded falls when the plant falls; a lifted model with spurious unstable modes falls
early, at a much larger speed (the issue's first measurement: step 35 at ω = −32 rad/s with a
plain trig fit).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["BandResult", "fit_upright_model", "steps_in_band"]

#: The input of the check: ``0.3 sin(2π t)`` (1 Hz, the issue's 0.3 amplitude).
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
    returns the step of termination (``max_steps`` if none) and the last observed state."""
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


def fit_upright_model(n_rollouts: int = 40, seed: int = 0, **sweep_kw: Any) -> tuple[Any, Any]:
    """The default sweep's model (``trig=[2]``) of ``upright_rollouts(n_rollouts, seed=seed)``
    split 50 / 50 into training and validation. Returns ``(model, SweepResult)``."""
    from koopman_models.basis_sweep import sweep
    from pendulum_env.control_data import upright_rollouts
    from pendulum_env.rollouts import as_tuples, split_rollouts

    rolls = as_tuples(upright_rollouts(n_rollouts, seed=seed))
    train, val = split_rollouts(rolls, (0.5, 0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sweep(train, val, trig=[2], progress=False, **sweep_kw)
    return res.best, res
