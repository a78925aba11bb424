"""Options of ``koopman-pendulum fit`` (standard library only, for a fast ``--help``).

The default sweep grid comes from :mod:`koopman_pendulum.fit.config`, which is standard
library only too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import add_force, n_jobs, positive_float, positive_int
from koopman_pendulum.fit.config import DEFAULT

__all__ = ["add_arguments", "column_list"]


def column_list(text: str) -> list[str]:
    """A comma-separated list of column names (``"x,theta"``), none empty."""
    names = [name.strip() for name in text.split(",")]
    if not names or any(not name for name in names):
        raise argparse.ArgumentTypeError(f"expected comma-separated column names, got {text!r}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a column is listed twice in {text!r}")
    return names


def _positive_floats(text: str) -> list[float]:
    return [positive_float(v) for v in text.split(",")]


def _positive_ints(text: str) -> list[int]:
    return [positive_int(v) for v in text.split(",")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``fit`` subcommand."""
    parser.add_argument(
        "log",
        metavar="LOG",
        help="a CSV or Parquet log (one row per sample), or minari:DATASET_ID",
    )
    parser.add_argument("--out", type=Path, default=Path("results/fit"), help="output folder")
    add_force(parser)
    parser.add_argument("--time", default="t", help="time column [s] (default: t)")
    parser.add_argument(
        "--episode", help="episode column (default: one episode, split at time gaps)"
    )
    parser.add_argument(
        "--states",
        type=column_list,
        help="state columns, e.g. x,theta (positions only with --estimate-velocities)",
    )
    parser.add_argument("--inputs", type=column_list, help="input (command) columns, e.g. u")
    parser.add_argument(
        "--angles",
        type=column_list,
        default=[],
        help="state columns that are angles [rad] (trigonometric embedding), e.g. theta",
    )
    parser.add_argument(
        "--estimate-velocities",
        action="store_true",
        help="the states are [position, angle] only: add velocities with the offline Kalman "
        "filter, giving [x, v, θ, ω]",
    )
    parser.add_argument(
        "--dt", type=positive_float, help="sampling period [s] (default: from the time column)"
    )
    parser.add_argument(
        "--mirror",
        action="store_true",
        help="the dynamics are odd, (states, inputs) -> -(states, inputs) maps a motion onto a "
        "motion (a cart-pendulum with theta = 0 upright): fit every rollout with its mirror image",
    )
    parser.add_argument(
        "--linear",
        type=column_list,
        default=[],
        metavar="STATES",
        help="states that enter the basis only as themselves, in no product: coordinates the "
        "dynamics do not depend on (x, a cart's position on its rail)",
    )
    parser.add_argument(
        "--trig-mode",
        choices=("append", "replace"),
        help="the --angles as [θ, cos θ, sin θ] (append) or [cos θ, sin θ] (replace), with "
        "bilinear inputs and the re-lifted predictor; default: both modes",
    )
    parser.add_argument(
        "--counts-per-meter",
        type=positive_float,
        help="the non-angle states are encoder counts: divide by this",
    )
    parser.add_argument(
        "--counts-per-rev",
        type=positive_float,
        help="the angle states are encoder counts: times 2π / this, in rad",
    )
    parser.add_argument(
        "--angle-unit",
        choices=("deg", "rad", "counts"),
        help="unit of the --angles columns in the log (default: counts with --counts-per-rev, "
        "else rad); a column that moves more than half a turn per sample is refused",
    )
    parser.add_argument(
        "--window",
        type=positive_int,
        default=200,
        help="validation / test window [samples]: each is predicted open loop from its start",
    )
    parser.add_argument(
        "--families",
        type=column_list,
        default=list(DEFAULT.families),
        help="polynomial families of the sweep",
    )
    parser.add_argument(
        "--p", type=_positive_ints, default=list(DEFAULT.p), help="p values of the sweep"
    )
    parser.add_argument(
        "--q", type=_positive_floats, default=list(DEFAULT.q), help="q values of the sweep"
    )
    parser.add_argument("--n-jobs", type=n_jobs, default=1, help="joblib workers of the sweep")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler (tcp://host:8786): the blocked fits' blocks reduced on that "
        "cluster (extra: distributed; implies --fit-mode blocked)",
    )
    parser.add_argument(
        "--fit-mode",
        choices=("auto", "memory", "blocked"),
        default="auto",
        help="least squares in memory, or blocked (memory independent of the log's length); "
        "auto: blocked when the lifted data would exceed the in-memory limit (default)",
    )
