"""Configuration of ``koopman-pendulum swingup``: budgets of the learning loop, FULL / QUICK.

Imports only the standard library (the CLI builds its parser from here without numpy).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from koopman_pendulum.arguments import nonnegative_int, positive_int

__all__ = ["FULL", "QUICK", "SwingupConfig", "add_arguments", "config_for"]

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
    #: recovery from rest (agents.recovery.recovery_sweep): start angles [rad] (None: the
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``swingup`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/swingup"), help="output folder")
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of excitation and resets"
    )
    parser.add_argument("--quick", action="store_true", help="small budget (about a minute)")
    parser.add_argument(
        "--encoder", action="store_true",
        help="learn through KalmanVelocityEstimator(EncoderNoise(env))",
    )  # fmt: skip
    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="budget of env steps (default 8000, quick 1800)",
    )
    parser.add_argument(
        "--env-kwargs", type=env_kwargs, default={}, metavar="K=V,...",
        help="rig keywords of gym.make, e.g. pole_length=0.25,pole_mass=0.06,cart_friction=9",
    )  # fmt: skip


class EnvKwargsError(argparse.ArgumentTypeError, ValueError):
    """A malformed ``--env-kwargs`` item (argparse reports its message; a ValueError in code)."""


def env_kwargs(text: str) -> dict[str, float]:
    """``"a=1,b=2"`` as ``{"a": 1.0, "b": 2.0}`` (the ``--env-kwargs`` option, checked when the
    options are parsed: a malformed item is an argparse error, one line and exit code 2)."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise EnvKwargsError(f"item {item!r} is not KEY=VALUE")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise EnvKwargsError(f"item {item!r}: {value!r} is not a number") from None
    return out
