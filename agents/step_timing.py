"""Control-step timing: the median and the tail (p99) of per-step times, and a harness that
measures them.

A rig sampled at 100 Hz needs every control step, not the typical one, inside its 10 ms period,
so the statistics report the 99th percentile and the largest step beside the median. The
percentile is an observed step (``numpy.percentile(..., method="inverted_cdf")``: the smallest
time with at least 99 % of the steps at or below it), never an interpolation between two.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["step_time_stats", "time_steps"]


def step_time_stats(times: ArrayLike) -> dict[str, float]:
    """``{"n", "median", "p99", "max"}`` of per-step times [s].

    Raises
    ------
    ValueError
        On no times, or a negative or non-finite one.
    """
    t = np.asarray(times, dtype=float).ravel()
    if t.size == 0:
        raise ValueError("no step times to summarise")
    if not np.all(np.isfinite(t)) or (t < 0).any():
        raise ValueError("step times must be finite and >= 0 s")
    return {
        "n": int(t.size),
        "median": float(np.median(t)),
        "p99": float(np.percentile(t, 99, method="inverted_cdf")),
        "max": float(t.max()),
    }


def time_steps(
    step: Callable[[int], Any], n_steps: int, *, clock: Callable[[], float] = time.thread_time
) -> NDArray[np.float64]:
    """Durations [s] of ``step(k)`` for ``k = 0 … n_steps − 1``, each read on ``clock``.

    The default clock is this thread's CPU time (what one core spends on the step, whatever
    else the machine runs); pass :func:`time.perf_counter` for wall time.

    Raises
    ------
    ValueError
        On ``n_steps < 1``.
    """
    if int(n_steps) < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
    out = np.empty(int(n_steps))
    for k in range(out.size):  # one timed call per control step: the loop is the measurement
        t0 = clock()
        step(k)
        out[k] = clock() - t0
    return out
