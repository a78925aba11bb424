"""Options of ``koopman-pendulum lqr`` (standard library only, for a fast ``--help``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import add_force, n_jobs, nonnegative_int

__all__ = ["add_arguments"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``lqr`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/lqr"), help="output folder")
    add_force(parser)
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of data and noise")
    parser.add_argument("--quick", action="store_true", help="small data, sweep and grids (<60 s)")
    parser.add_argument(
        "--n-jobs", type=n_jobs, default=1, help="joblib workers of the sweep (-1: all cores)"
    )
