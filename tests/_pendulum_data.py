"""Excited cart-pendulum rollouts for tests, stepped with :mod:`pendulum_env.dynamics`.

Physics of ``DESIGN.md`` (Lagrangian cart with a point mass at the rod end, paper Table 1),
RK4 with substeps, state ``[x, v, θ, ω]``, ``θ = π`` hanging. Excitation of the paper: start at
rest hanging, ``u = A sin(ω t + φ)`` with ``A ∈ (0.1, 1)``, ``ω ∈ (π, 3π)``, ``φ ∈ (0, 2π)``
drawn per rollout, ``dt = 0.01``, rollouts of 222-245 samples.

Each rollout is a ``(states (T+1, 4), inputs (T, 1), dt)`` tuple, which ``Trajectory`` accepts.
"""

from __future__ import annotations

import numpy as np

from pendulum_env.dynamics import CartPendulumParams
from pendulum_env.dynamics import rk4_step as _rk4_step

DT = 0.01
_PARAMS = CartPendulumParams()  # the paper's Table 1


def rk4_step(s: np.ndarray, u: np.ndarray, dt: float = DT, substeps: int = 2) -> np.ndarray:
    """One sampling period of the project's RK4 (zero-order hold on ``u``), 2 sub-steps."""
    return _rk4_step(s, u, dt, substeps, _PARAMS)


def excited_rollout(
    rng: np.random.Generator, n_steps: int, dt: float = DT
) -> tuple[np.ndarray, np.ndarray, float]:
    """One rollout of ``n_steps`` inputs (``n_steps + 1`` states) with a random sinusoid."""
    amp = rng.uniform(0.1, 1.0)
    omega = rng.uniform(np.pi, 3 * np.pi)
    phase = rng.uniform(0.0, 2 * np.pi)
    t = np.arange(n_steps) * dt
    u = amp * np.sin(omega * t + phase)
    s = np.zeros((n_steps + 1, 4))
    s[0] = [0.0, 0.0, np.pi, 0.0]
    for k in range(n_steps):
        s[k + 1] = rk4_step(s[k], u[k], dt)
    return s, u[:, None], dt


def make_rollouts(
    n: int = 5, seed: int = 0, lengths: tuple[int, int] = (222, 245), scale: int = 1
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """``n`` excited rollouts of ``scale × U{lengths}`` samples each (``scale=10``: 10× horizon)."""
    rng = np.random.default_rng(seed)
    steps = rng.integers(lengths[0], lengths[1] + 1, size=n) * scale
    amp = rng.uniform(0.1, 1.0, size=n)
    omega = rng.uniform(np.pi, 3 * np.pi, size=n)
    phase = rng.uniform(0.0, 2 * np.pi, size=n)
    # All rollouts integrated together (batched RK4), then cut to their own lengths.
    t = np.arange(int(steps.max())) * DT
    u = amp[:, None] * np.sin(omega[:, None] * t[None, :] + phase[:, None])
    s = np.zeros((n, t.size + 1, 4))
    s[:, 0] = [0.0, 0.0, np.pi, 0.0]
    for k in range(t.size):
        s[:, k + 1] = rk4_step(s[:, k], u[:, k])
    return [(s[i, : steps[i] + 1].copy(), u[i, : steps[i], None].copy(), DT) for i in range(n)]


def make_dataset(seed: int = 0) -> dict[str, list[tuple[np.ndarray, np.ndarray, float]]]:
    """The paper's split: 5 training rollouts, 2 validation, 2 test (disjoint seeds)."""
    return {
        "train": make_rollouts(5, seed),
        "validation": make_rollouts(2, seed + 1000),
        "test": make_rollouts(2, seed + 2000),
    }
