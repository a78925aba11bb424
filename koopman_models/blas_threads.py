"""One BLAS thread for the small dense problems of this package.

The fits here are QR / least squares / eigen-decompositions of at most a few thousand rows by a
few hundred columns. Threaded BLAS gains nothing at that size and, as soon as another process
keeps a core busy, its spinning threads stall: measured on 2 cores with one core busy, a trig
Legendre fit (p = 5, q = 1.3, 201 observables, 1110 samples) took 3.1 s with 2 OpenBLAS threads
and 0.17 s with 1, and a 2-family sweep 56 s against 1.0 s. Results also do not depend on the
machine's thread count (ill-conditioned fits amplify its rounding differences).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

from threadpoolctl import ThreadpoolController

__all__ = ["single_blas_thread"]

F = TypeVar("F", bound=Callable[..., Any])


@functools.cache
def _controller() -> ThreadpoolController:
    # Built once (scanning the loaded libraries costs ~0.5 ms); numpy and scipy.linalg are
    # imported by then, since every caller lives in a module that imports them.
    return ThreadpoolController()


def single_blas_thread(func: F) -> F:
    """Decorate ``func`` to run with BLAS limited to one thread (restored afterwards)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with _controller().limit(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
