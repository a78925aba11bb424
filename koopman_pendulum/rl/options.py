"""Options of ``koopman-pendulum rl`` (standard library only, for a fast ``--help``).

The choices of ``--task`` and ``--method`` come from :mod:`koopman_pendulum.rl.config`, which is
standard library only too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from koopman_pendulum.rl.config import METHODS, TASKS

__all__ = ["add_arguments"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``rl`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/rl"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="a few thousand steps, one seed")
    parser.add_argument("--task", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument(
        "--method", nargs="+", choices=METHODS, default=list(METHODS), help="methods to run"
    )
    parser.add_argument(
        "--seeds", nargs="+", type=nonnegative_int, help="seeds (default: 0-4; quick: 0)"
    )
    parser.add_argument(
        "--n-real", nargs="+", type=positive_int, help="Koopman data budgets N (all tasks)"
    )
    parser.add_argument(
        "--steps-scale", type=positive_float, default=1.0, help="multiply every training budget"
    )
    parser.add_argument("--eval-episodes", type=positive_int, help="episodes per evaluation")
    parser.add_argument(
        "--eval-points", type=positive_int, help="checkpoint evaluations per training run"
    )
    parser.add_argument("--stress", action="store_true", help="also evaluate with encoder noise")
    parser.add_argument(
        "--force",
        action="store_true",
        help="recompute cached results (and replace another job's files in --out)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="go on in an --out that holds files of no recognised run (a folder of an earlier rl "
        "run is resumed without it)",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: report the finished units, list the missing ones and the time left",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler (tcp://host:8786): run the units on that cluster (extra: distributed)",
    )
    parser.add_argument("--torch-threads", type=positive_int, default=1, help="torch CPU threads")
    parser.add_argument(
        "--surrogate-data-margin",
        type=_margin_or_off,
        metavar="MU|off",
        help="surrogate episodes end outside the model's data box widened by MU (MOReL's HALT; "
        "default: 0.25 on the re-lifted surrogate, off on the lifted one)",
    )


def _margin_or_off(text: str) -> float | str:
    """``off`` or a finite number ``>= 0``."""
    return "off" if text.strip().lower() == "off" else nonnegative_float(text)
