"""Collect sinusoidally excited rollouts of the cart-pendulum, print a summary and plot them.

Run as ``koopman-pendulum demo`` or ``python scripts/demo.py``. Heavy imports stay inside
:func:`run` so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys

from koopman_pendulum.demo.options import add_arguments

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    """Collect ``args.rollouts`` rollouts, print one line each, save ``excited_rollouts.png``."""
    from koopman_pendulum.demo.report import HEADER, plot, summary_line
    from koopman_pendulum.demo.stages import collect

    args.out.mkdir(parents=True, exist_ok=True)
    print(HEADER)
    rollouts = []
    for i in range(args.rollouts):
        states, inputs, dt = collect(args.seed + i, args.steps)
        rollouts.append((states, inputs, dt))
        print(summary_line(i, states, inputs))
    path = plot(rollouts, args.out / "excited_rollouts.png")
    print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    # Through the console entry point, for its one-line usage errors and Ctrl-C handling.
    from koopman_pendulum.cli import main

    raise SystemExit(main(["demo", *sys.argv[1:]]))
