"""Options of ``koopman-pendulum reproduce`` (standard library only, for a fast ``--help``).

The protocols and grids are in :mod:`koopman_pendulum.reproduce.config`, which imports the
library constants (numpy): this module must not import it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import add_force, n_jobs

__all__ = ["add_arguments"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``reproduce`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder")
    add_force(parser)
    parser.add_argument("--seed", type=int, default=0, help="root seed of all the data")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smaller grids and fewer families (same code path), for a smoke test",
    )
    parser.add_argument(
        "--n-jobs", type=n_jobs, default=2, help="joblib workers for the sweeps (-1: all cores)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
