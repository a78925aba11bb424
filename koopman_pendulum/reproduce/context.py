"""The run-wide state of a reproduction: settings and the outputs collected by the stages."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from koopman_pendulum.reproduce.config import Grids

__all__ = ["Context", "timed"]


@dataclass
class Context:
    """Run-wide settings and collected outputs."""

    out: Path
    seed: int
    grids: Grids
    n_jobs: int
    progress: bool
    csv_rows: list[dict[str, Any]] = field(default_factory=list)
    md: list[str] = field(default_factory=list)
    json: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    figures: list[str] = field(default_factory=list)
    models: dict[str, str] = field(default_factory=dict)
    summary: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


@contextlib.contextmanager
def timed(ctx: Context, name: str) -> Iterator[None]:
    """Record the wall time of the block in ``ctx.timings[name]`` [s, 3 decimals]."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        ctx.timings[name] = round(time.perf_counter() - t0, 3)
