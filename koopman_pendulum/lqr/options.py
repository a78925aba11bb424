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
    rig = parser.add_argument_group("a rig's model (no simulator data): design on a fitted model")
    rig.add_argument(
        "--model", type=Path, default=None,
        help="model file of `fit` or PQEDMD.save: design on it, write controller.json",
    )  # fmt: skip
    rig.add_argument(
        "--controller", choices=("lqr", "mpc"), default="lqr",
        help="with --model: the LQR, or the linear MPC with the track and input bounds",
    )  # fmt: skip
    rig.add_argument("--track-limit", type=float, default=None,
                     help="with --model: the rig's half travel [m] (required)")  # fmt: skip
    rig.add_argument("--u-min", type=float, default=-1.0, help="lowest command (normalized)")
    rig.add_argument("--u-max", type=float, default=1.0, help="highest command (normalized)")
