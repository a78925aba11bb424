"""Argument types of the job options, checked at parse time (standard library only).

Each is an ``argparse`` ``type=`` callable: a bad value becomes an ``argparse`` error (exit code
2, one line) instead of a traceback deep in a job. :func:`output_folder_problem` is the check of
every job's ``--out``, run by :func:`koopman_pendulum.cli.main` before a job starts.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

__all__ = [
    "add_force",
    "n_jobs",
    "nonnegative_float",
    "nonnegative_int",
    "output_folder_problem",
    "positive_float",
    "positive_int",
]


def _parsed(text: str, kind: type, what: str) -> Any:
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def _int(text: str) -> int:
    return _parsed(text, int, "an integer")


def _float(text: str) -> float:
    return _parsed(text, float, "a number")


def positive_int(text: str) -> int:
    """An integer ``>= 1``."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer ``>= 0`` (seeds)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number ``> 0`` (``nan`` and ``inf`` are refused)."""
    value = _float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number ``>= 0`` (``nan`` and ``inf`` are refused)."""
    value = _float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def n_jobs(text: str) -> int:
    """A number of joblib workers: ``>= 1``, or negative for "all cores but ``-n - 1``"."""
    value = _int(text)
    if value == 0:
        raise argparse.ArgumentTypeError("must be a positive number of workers or -1 (all cores)")
    return value


def add_force(parser: argparse.ArgumentParser) -> None:
    """``--force`` of a job that cannot resume: replace another run's files in ``--out``."""
    parser.add_argument(
        "--force",
        action="store_true",
        help="--out holds another run: remove the files its manifest lists, then run",
    )


def output_folder_problem(path: Path) -> str | None:
    """Why ``path`` cannot be a job's output folder, or ``None`` when it can.

    It can when it is a writable folder, or when it does not exist and its nearest existing
    ancestor is a writable folder (the job creates it). Writability is tried with a temporary
    file that is removed at once (``os.access`` says yes to root even where nothing can be
    created, e.g. under ``/sys``); no folder is created here.
    """
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            return f"{path} exists and is not a folder"
        folder, problem = path, f"the folder {path} is not writable"
    else:
        folder = path.absolute().parent
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            return f"cannot create {path}: {folder} is not a folder"
        problem = f"cannot create {path}: the folder {folder} is not writable"
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return problem
    return None
