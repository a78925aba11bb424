"""Options of ``koopman-pendulum demo`` (standard library only, for a fast ``--help``).

The defaults come from :mod:`koopman_pendulum.demo.config`, which is standard library only too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import add_force, nonnegative_int, positive_int
from koopman_pendulum.demo.config import FULL

__all__ = ["add_arguments"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``demo`` subcommand (defaults: :data:`koopman_pendulum.demo.config.FULL`)."""
    parser.add_argument("--out", type=Path, default=FULL.out, help="output folder")
    add_force(parser)
    parser.add_argument(
        "--seed", type=nonnegative_int, default=FULL.seed, help="seed of the first rollout"
    )
    parser.add_argument(
        "--rollouts", type=positive_int, default=FULL.rollouts, help="number of rollouts"
    )
    parser.add_argument(
        "--steps", type=positive_int, default=FULL.steps, help="samples per rollout (dt = 0.01 s)"
    )
