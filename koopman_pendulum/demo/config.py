"""Configuration of ``koopman-pendulum demo``: its one size, :data:`FULL`.

The demo is small already: :data:`FULL`'s fields are the defaults of the options
(:mod:`koopman_pendulum.demo.options`, which imports this module: keep it standard library only).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["FULL", "DemoConfig"]


@dataclass(frozen=True)
class DemoConfig:
    """Output folder, seed of the first rollout, number of rollouts, samples per rollout."""

    out: Path = Path("results/demo")
    seed: int = 0
    rollouts: int = 3
    #: samples per rollout (dt = 0.01 s)
    steps: int = 245


FULL = DemoConfig()
