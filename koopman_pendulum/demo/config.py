"""Configuration of ``koopman-pendulum demo`` (standard library only, for a fast ``--help``).

The demo is small already: it has one size, :data:`FULL`, whose fields are the options' defaults.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from koopman_pendulum.arguments import nonnegative_int, positive_int

__all__ = ["FULL", "DemoConfig", "add_arguments"]


@dataclass(frozen=True)
class DemoConfig:
    """Output folder, seed of the first rollout, number of rollouts, samples per rollout."""

    out: Path = Path("results/demo")
    seed: int = 0
    rollouts: int = 3
    #: samples per rollout (dt = 0.01 s)
    steps: int = 245


FULL = DemoConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``demo`` subcommand (defaults from :data:`FULL`)."""
    parser.add_argument("--out", type=Path, default=FULL.out, help="output folder")
    parser.add_argument(
        "--seed", type=nonnegative_int, default=FULL.seed, help="seed of the first rollout"
    )
    parser.add_argument(
        "--rollouts", type=positive_int, default=FULL.rollouts, help="number of rollouts"
    )
    parser.add_argument(
        "--steps", type=positive_int, default=FULL.steps, help="samples per rollout (dt = 0.01 s)"
    )
