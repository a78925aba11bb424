"""One place that limits the BLAS / OpenMP thread pools of a job (before numpy loads)."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

__all__ = ["BLAS_THREAD_VARIABLES", "limit_blas_threads"]

#: The environment variables that size the thread pools of OpenMP, OpenBLAS and MKL.
BLAS_THREAD_VARIABLES: tuple[str, ...] = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
)


def limit_blas_threads(
    variables: Sequence[str] = BLAS_THREAD_VARIABLES, *, only_before_numpy: bool = True
) -> bool:
    """Default ``variables`` to 1 thread (``os.environ.setdefault``: a user's value wins).

    The jobs' fits are small: extra BLAS threads only oversubscribe the cores, and with one thread
    the numbers do not depend on the number of joblib workers (loky gives each worker
    ``cpu_count // n_jobs``). The variables take effect only if numpy is not loaded yet, but
    child processes inherit them in any case. With ``only_before_numpy`` nothing is set once
    numpy is loaded (e.g. under pytest). Returns whether the variables were set.
    """
    if only_before_numpy and "numpy" in sys.modules:
        return False
    for var in variables:
        os.environ.setdefault(var, "1")
    return True
