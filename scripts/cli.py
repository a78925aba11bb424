"""Console entry point ``koopman-pendulum``: one subcommand per job.

Each subcommand lives in its own script module and is imported only when called, so that
``koopman-pendulum --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# subcommand -> (module, one-line help); each module has add_arguments(parser) and run(args).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("scripts.demo", "collect excited rollouts on the simulator, print and plot them"),
    "reproduce": (
        "scripts.reproduce_paper",
        "reproduce the paper's study: data, EDMD, p-q-EDMD, trig sweeps, encoders, figures",
    ),
    "rl": (
        "scripts.rl_compare",
        "compare PPO/SAC on the real env and on the Koopman surrogate with LQR baselines",
    ),
    "lqr": (
        "scripts.design_lqr",
        "design LQR balancing controllers on a Koopman model, region of attraction on the plant",
    ),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="koopman-pendulum", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(module_name)
        module.add_arguments(sub_parser)
        modules[name] = module
    args = parser.parse_args(argv)
    return int(modules[args.command].run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
