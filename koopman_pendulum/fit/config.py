"""Configuration of ``koopman-pendulum fit``: a rig's log (or a Minari dataset) to a model.

Imports only the standard library (the CLI builds its parser from here without numpy).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from koopman_pendulum.arguments import n_jobs, positive_float, positive_int

__all__ = ["DEFAULT", "MINARI_PREFIX", "FitConfig", "add_arguments", "column_list"]

#: ``LOG`` of the form ``minari:DATASET_ID`` reads a Minari dataset instead of a file.
MINARI_PREFIX = "minari:"


@dataclass(frozen=True)
class FitConfig:
    """The fixed choices of the fit job (the options cover the log's layout)."""

    #: train / validation / test fractions (of the episodes, or of each episode's samples when
    #: the log has fewer than 3 episodes)
    fractions: tuple[float, float, float] = (0.6, 0.2, 0.2)
    #: the sweep grid. The library's default (7 families × 4 p × 6 q, × 2 fits) takes minutes on
    #: a 10,000-row log, and even 2 families × 3 p × 3 q about 6 s; this grid keeps ``fit``
    #: within seconds (``--families`` / ``--p`` / ``--q`` widen it). On trig bases the families
    #: differ little (legendre and chebyshev_t gave the same errors within 1e-4 on the
    #: benchmark log), q = 1.3 at p = 4 reaches 250 observables and diverged
    families: tuple[str, ...] = ("legendre",)
    p: tuple[int, ...] = (2, 3, 4)
    q: tuple[float, ...] = (0.7, 1.0)
    #: plain least squares and the stability-constrained fit, as the paper reproduction's trig
    #: sweeps: trig bases are nearly rank-deficient and the plain fit on noisy encoder data
    #: often has spurious eigenvalues just above 1; validation (with the 10× test) chooses
    stabilize: tuple[str | None, ...] = (None, "clip")
    #: relative tolerance of the sampling period: every time step within ``dt (1 ± tol)``
    dt_tolerance: float = 0.05
    #: a time step longer than this many ``dt`` splits an episode (when there is no episode
    #: column, or inside an episode)
    gap_factor: float = 1.5
    #: the fewest samples of an episode, and the fewest snapshot pairs in all
    min_episode_samples: int = 10
    min_total_samples: int = 100
    #: test predictions plotted
    n_plotted: int = 3


DEFAULT = FitConfig()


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
