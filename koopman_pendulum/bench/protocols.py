"""The four data protocols of the pykoop benchmark: train / validation / test rollouts per seed.

Every method of the benchmark gets the same rollouts (tuples ``(states (T+1, 4), inputs (T, 1),
dt)``, states ``[x, v, θ, ω]``, θ = π hanging, dt = 0.01 s):

``paper``
    :func:`~pendulum_env.datasets.collect_excitation_rollouts` with the paper's excitation
    (``A ∈ (0.1, 1)``, ``ω ∈ (π, 3π)`` rad/s): 10 rollouts of 245 steps, 5 training rollouts cut
    to 222 steps (1110 pairs, as in the paper), 3 validation, 2 test.
``resonant``
    ``A ∈ (0.3, 0.8)``, ``ω ∈ (4.5, 6)`` rad/s (around the hanging resonance, ≈ 5.4 rad/s),
    500 steps; 5 / 3 / 2.
``large``
    Large swings: ``A ∈ (0.7, 1)``, ``ω ∈ (4.6, 5.2)`` rad/s, 500 steps; the softening of the
    pendulum lowers its resonance at large amplitude, which these frequencies follow, so the
    swings reach about ±2.4 rad around hanging. Rollouts that go over the top
    (``max |θ - π| > 2.6`` rad, about 1 in 10 draws) are dropped: 5 / 3 / 2 of the rest.
``upright``
    :func:`~pendulum_env.control_data.upright_rollouts` (starts near the upright, piecewise
    constant random commands, a rollout ends when ``|wrap θ| > 0.8`` or at 150 steps): 40
    rollouts, split 50 / 25 / 25 %.

``quick=True`` gives tiny versions (fewer and shorter rollouts) for the tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_models.checks import check_choice
from pendulum_env.control_data import upright_rollouts
from pendulum_env.datasets import collect_excitation_rollouts
from pendulum_env.rollouts import as_tuples, split_rollouts

__all__ = ["LARGE_SWING_LIMIT", "PROTOCOLS", "protocol_data"]

#: Rollouts of the ``large`` protocol whose ``max |θ - π|`` exceeds this [rad] are dropped.
LARGE_SWING_LIMIT = 2.6

#: name -> (amplitude range, omega range [rad/s], steps); None: the paper's ranges.
_EXCITATION: dict[str, tuple[Any, Any, int]] = {
    "paper": (None, None, 245),
    "resonant": ((0.3, 0.8), (4.5, 6.0), 500),
    "large": ((0.7, 1.0), (4.6, 5.2), 500),
}
PROTOCOLS: tuple[str, ...] = ("paper", "resonant", "large", "upright")


def protocol_data(protocol: str, seed: int, *, quick: bool = False) -> dict[str, list[Any]]:
    """``{"train", "validation", "test"}`` lists of rollout tuples of one protocol and seed.

    Raises
    ------
    ValueError
        On an unknown protocol.
    """
    check_choice(protocol, PROTOCOLS, "protocol")
    if protocol == "upright":
        rolls = as_tuples(upright_rollouts(12 if quick else 40, seed=seed))
        tr, va, te = split_rollouts(rolls, (0.5, 0.25, 0.25))
        return {"train": tr, "validation": va, "test": te}
    amp, omega, steps = _EXCITATION[protocol]
    if quick:
        steps = min(steps, 80)
    kw: dict[str, Any] = {}
    if amp is not None:
        kw.update(amplitude=amp, omega=omega)
    n_keep = 6 if quick else 10
    if protocol == "large":
        rolls = as_tuples(collect_excitation_rollouts(2 * n_keep, steps, seed=seed, **kw))
        rolls = [r for r in rolls if np.max(np.abs(r[0][:, 2] - np.pi)) <= LARGE_SWING_LIMIT]
        if len(rolls) < n_keep:
            raise RuntimeError(f"only {len(rolls)} large-swing rollouts below the limit")
        rolls = rolls[:n_keep]
    else:
        rolls = as_tuples(collect_excitation_rollouts(n_keep, steps, seed=seed, **kw))
    n_tr, n_va = (3, 2) if quick else (5, 3)
    train = rolls[:n_tr]
    if protocol == "paper" and not quick:
        train = [(s[:223], u[:222], dt) for s, u, dt in train]  # 5 x 222 pairs, as the paper
    return {"train": train, "validation": rolls[n_tr : n_tr + n_va], "test": rolls[n_tr + n_va :]}
