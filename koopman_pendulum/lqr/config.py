"""Configuration of ``koopman-pendulum lqr``: data, sweep grid and evaluation grids, FULL / QUICK.

The options are in :mod:`koopman_pendulum.lqr.options`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

__all__ = ["FULL", "MISMATCH", "QUICK", "LqrConfig", "config_for"]

#: Test-plant mismatches: (parameter of ``CartPendulumParams``, factor on its nominal value).
MISMATCH: tuple[tuple[str, float], ...] = (
    ("pole_length", 0.8),
    ("pole_length", 1.2),
    ("pole_mass", 0.8),
    ("pole_mass", 1.2),
    ("cart_friction", 0.8),
    ("cart_friction", 1.2),
)


@dataclass(frozen=True)
class LqrConfig:
    """Size of the LQR experiment (see :data:`FULL` and :data:`QUICK`)."""

    #: rollouts around the upright (split 60/20/20 into train / validation / test)
    n_rollouts: int
    #: sweep grid: polynomial families, p and q (each swept without and with trig on θ)
    families: tuple[str, ...]
    p: tuple[int, ...]
    q: tuple[float, ...]
    #: region-of-attraction grid sizes: θ0 ∈ [−1, 1] rad, x0 ∈ [−0.4, 0.4] m, ω0 ∈ [−6, 6] rad/s
    n_theta: int
    n_x: int
    n_omega: int
    #: validation / test window [steps] (0.25 s: the horizon that matters for feedback)
    window: int = 25
    quick: bool = False

    def sweep_grid(self) -> dict[str, list]:
        """The keywords ``families``, ``p``, ``q`` of ``koopman_models.selection.sweep.sweep``."""
        return {"families": list(self.families), "p": list(self.p), "q": list(self.q)}


FULL = LqrConfig(
    n_rollouts=300,
    families=("legendre", "chebyshev_t", "hermite", "laguerre"),
    p=(2, 3, 4),
    q=(0.7, 1.0, 1.3),
    n_theta=41,
    n_x=17,
    n_omega=21,
)
#: ``--quick``: small data, sweep and grids (< 60 s).
QUICK = LqrConfig(
    n_rollouts=150,
    families=("legendre", "chebyshev_t"),
    p=(2, 3),
    q=(1.0, 1.3),
    n_theta=21,
    n_x=9,
    n_omega=11,
    quick=True,
)


def config_for(args: argparse.Namespace) -> LqrConfig:
    """:data:`QUICK` with ``--quick``, else :data:`FULL`."""
    return QUICK if args.quick else FULL
