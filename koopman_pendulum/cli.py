"""Console entry point ``koopman-pendulum``: one subcommand per job.

The parsers come from each job's ``config`` module, which imports only the standard library; the
job module itself (numpy, scipy, koopman_models, ...) is imported only when its subcommand runs,
so that ``koopman-pendulum --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["SUBCOMMANDS", "Subcommand", "build_parser", "main"]


@dataclass(frozen=True)
class Subcommand:
    """A job: ``config`` has ``add_arguments(parser)``, ``job`` has ``run(args) -> int``."""

    config: str
    job: str
    help: str


SUBCOMMANDS: dict[str, Subcommand] = {
    "demo": Subcommand(
        "koopman_pendulum.demo.config",
        "koopman_pendulum.demo.job",
        "collect excited rollouts on the simulator, print and plot them",
    ),
    "reproduce": Subcommand(
        "koopman_pendulum.reproduce.config",
        "koopman_pendulum.reproduce.job",
        "reproduce the paper's study: data, EDMD, p-q-EDMD, trig sweeps, encoders, figures",
    ),
    "rl": Subcommand(
        "koopman_pendulum.rl.config",
        "koopman_pendulum.rl.job",
        "compare PPO/SAC on the real env and on the Koopman surrogate with LQR baselines",
    ),
    "lqr": Subcommand(
        "koopman_pendulum.lqr.config",
        "koopman_pendulum.lqr.job",
        "design LQR balancing controllers on a Koopman model, region of attraction on the plant",
    ),
    "swingup": Subcommand(
        "koopman_pendulum.swingup.config",
        "koopman_pendulum.swingup.job",
        "learn a swing-up from data only: constrained Koopman MPC, fit / episode / refit loop",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``koopman-pendulum`` parser with one subparser per job (imports no job module)."""
    parser = argparse.ArgumentParser(prog="koopman-pendulum", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, command in SUBCOMMANDS.items():
        sub_parser = sub.add_parser(name, help=command.help, description=command.help)
        importlib.import_module(command.config).add_arguments(sub_parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code."""
    args = build_parser().parse_args(argv)
    job = importlib.import_module(SUBCOMMANDS[args.command].job)
    return int(job.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
