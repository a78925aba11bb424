"""Configuration of ``koopman-pendulum swingup``: budgets of the learning loop, FULL / QUICK.

The options are in :mod:`koopman_pendulum.swingup.options`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FULL", "QUICK", "SwingupConfig", "config_for"]

#: Registered id of the swing-up task.
ENV_ID = "pendulum_env/CartPendulumSwingUp-v0"


@dataclass(frozen=True)
class SwingupConfig:
    """Budgets of one learning run (see :data:`FULL` and :data:`QUICK`)."""

    #: env steps in all (excitation included)
    max_real_steps: int
    #: excitation steps, in rollouts of ``excitation_rollout``
    excitation_steps: int
    excitation_rollout: int = 200
    #: sweep grid of the fits (Legendre degree bound p, Tikhonov alpha)
    grid_p: tuple[int, ...] = (3, 4)
    grid_alpha: tuple[float, ...] = (0.0, 1e-4)
    #: keyword arguments of agents.ConstrainedKoopmanMPC
    mpc_options: dict[str, Any] = field(default_factory=dict)
    #: every n-th step of the final episode becomes a GIF frame
    gif_stride: int = 4
    #: recovery from rest (agents.rest_recovery.recovery_sweep): start angles [rad] (None: the
    #: default 24-angle grid plus ±0.1, ±0.27, ±0.5) and the time limit of each run [s]
    recovery_thetas: tuple[float, ...] | None = None
    recovery_time: float = 20.0
    quick: bool = False

    def learn_options(self) -> dict[str, Any]:
        """Keywords of :func:`agents.learn_swingup`."""
        return {
            "max_real_steps": self.max_real_steps,
            "excitation_steps": self.excitation_steps,
            "excitation_rollout": self.excitation_rollout,
            "grid_p": self.grid_p,
            "grid_alpha": self.grid_alpha,
            "mpc_options": dict(self.mpc_options),
        }


FULL = SwingupConfig(max_real_steps=8000, excitation_steps=400)
#: ``--quick``: a small budget, one basis and three recovery starts of 8 s (about a minute); it
#: may end without success.
QUICK = SwingupConfig(
    max_real_steps=1800, excitation_steps=400, grid_p=(3,), grid_alpha=(1e-4,), gif_stride=8,
    recovery_thetas=(3.141592653589793, 1.5707963267948966, 0.27), recovery_time=8.0, quick=True,
)  # fmt: skip


def config_for(args: argparse.Namespace) -> SwingupConfig:
    """:data:`QUICK` with ``--quick``, else :data:`FULL`; ``--max-steps`` overrides the budget."""
    cfg = QUICK if args.quick else FULL
    if getattr(args, "max_steps", None):
        cfg = SwingupConfig(**{**cfg.__dict__, "max_real_steps": int(args.max_steps)})
    return cfg
