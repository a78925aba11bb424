"""Freed memory handed back to the system at once, for a job that reads its data a window at a
time.

glibc's ``malloc`` keeps freed memory for reuse: it raises its mmap threshold after a large
block is freed (so later blocks of that size come from the heap) and gives the heap's top back
only above a trim threshold (128 KiB at first, raised with the mmap threshold). A fit of a long
log read from files frees as much as it allocates, yet its resident memory grew with the log:
measured on ``koopman-pendulum fit`` (``scripts/bench_fit.py`` logs, 1 M and 3 M rows), peaks
of 325 and 349 MB while the memory in use (``tracemalloc``) was the same; ``malloc_trim(0)``
before the stress rollouts brought both peaks to 326 MB. With the mmap threshold fixed at
128 KiB and the heap trimmed whenever its top is free (:func:`release_freed_memory`), the peaks
were 321 and 327 MB at the same CPU time (3 M rows: user 63.2 s against 63.0 s, system 4.1 s
against 2.9 s).
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["MMAP_THRESHOLD_BYTES", "release_freed_memory"]

#: glibc's ``mallopt`` parameters (``malloc.h``).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: Blocks from this size up are mapped on their own and unmapped when freed (glibc's initial
#: value, kept fixed instead of raised).
MMAP_THRESHOLD_BYTES = 128 * 1024


def release_freed_memory() -> bool:
    """Make ``malloc`` give freed memory back to the system (module doc) for the rest of the
    process; False where the C library has no ``mallopt`` (not glibc: nothing is changed)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mapped = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    trimmed = mallopt(M_TRIM_THRESHOLD, 0)
    return bool(mapped and trimmed)
