"""Console entry point ``koopman-pendulum``: one subcommand per job.

The parsers come from each job's ``options`` module, which imports only the standard library; the
job's ``config`` and ``job`` modules (numpy, scipy, koopman_models, ...) are imported only when
its subcommand runs, so that ``koopman-pendulum --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

from koopman_pendulum.arguments import output_folder_problem

__all__ = [
    "EXIT_INTERRUPTED",
    "SUBCOMMANDS",
    "CommandLineParser",
    "Subcommand",
    "build_parser",
    "main",
]


@dataclass(frozen=True)
class Subcommand:
    """A job: ``options`` has ``add_arguments(parser)``, ``job`` has ``run(args) -> int``.

    ``resumes_from``: the job can go on with an earlier run's files in ``--out``
    (:mod:`koopman_pendulum.run_folder`); a folder holding one of these subfolders and no
    manifest is taken as one of its earlier runs. ``None``: the job cannot resume.
    """

    options: str
    job: str
    help: str
    resumes_from: tuple[str, ...] | None = None


SUBCOMMANDS: dict[str, Subcommand] = {
    "demo": Subcommand(
        "koopman_pendulum.demo.options",
        "koopman_pendulum.demo.job",
        "collect excited rollouts on the simulator, print and plot them",
    ),
    "reproduce": Subcommand(
        "koopman_pendulum.reproduce.options",
        "koopman_pendulum.reproduce.job",
        "reproduce the paper's study: data, EDMD, p-q-EDMD, trig sweeps, encoders, figures",
    ),
    "rl": Subcommand(
        "koopman_pendulum.rl.options",
        "koopman_pendulum.rl.job",
        "compare PPO/SAC on the real env and on the Koopman surrogate with LQR baselines",
        resumes_from=("units", "checkpoints"),
    ),
    "lqr": Subcommand(
        "koopman_pendulum.lqr.options",
        "koopman_pendulum.lqr.job",
        "design LQR balancing controllers on a Koopman model, region of attraction on the plant",
    ),
    "fit": Subcommand(
        "koopman_pendulum.fit.options",
        "koopman_pendulum.fit.job",
        "fit a Koopman model on a rig's CSV/Parquet log or a Minari dataset",
    ),
    "swingup": Subcommand(
        "koopman_pendulum.swingup.options",
        "koopman_pendulum.swingup.job",
        "learn a swing-up from data only: constrained Koopman MPC, fit / episode / refit loop",
    ),
}


class CommandLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line: ``prog: error: message (see prog -h)``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: Exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    """The ``koopman-pendulum`` parser with one subparser per job (imports no job module)."""
    parser = CommandLineParser(prog="koopman-pendulum", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, command in SUBCOMMANDS.items():
        sub_parser = sub.add_parser(name, help=command.help, description=command.help)
        importlib.import_module(command.options).add_arguments(sub_parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code.

    Usage errors (bad option values, an ``--out`` that is a file or not writable, in use by
    another run or holding another run's files: :mod:`koopman_pendulum.run_folder`) exit with
    code 2 and one line on stderr before the job starts; Ctrl-C ends the job with a short message
    and :data:`EXIT_INTERRUPTED` (what the job finished stays in ``--out``: every file is written
    atomically, the manifest says ``failed``, and ``rl`` resumes from its cached units).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"{parser.prog} {args.command}"
    command = SUBCOMMANDS[args.command]
    out = getattr(args, "out", None)
    if out is not None:
        problem = output_folder_problem(out)
        if problem is not None:
            parser.exit(2, f"{prog}: error: argument --out: {problem}\n")
    job = importlib.import_module(command.job)
    if out is None or getattr(args, "report_only", False):  # writes only reports of a folder
        return _run_job(job, args, prog, out)
    from koopman_pendulum.run_folder import FolderRefused, run_folder  # numpy: after --help

    marker = command.resumes_from
    try:
        with run_folder(
            out,
            job=args.command,
            command=[parser.prog, *argv],
            options=vars(args),
            resumable=marker is not None,
            resume=getattr(args, "resume", False),
            force=getattr(args, "force", False),
            recognises=None
            if marker is None
            else lambda folder: any((folder / name).is_dir() for name in marker),
        ) as run:
            run.exit_code = _run_job(job, args, prog, out)
    except FolderRefused as exc:
        parser.exit(2, f"{prog}: error: argument --out: {exc}\n")
    return run.exit_code


def _run_job(job: object, args: argparse.Namespace, prog: str, out: object) -> int:
    """``job.run(args)`` as an exit code; Ctrl-C is :data:`EXIT_INTERRUPTED` and a message."""
    try:
        return int(job.run(args) or 0)
    except KeyboardInterrupt:
        kept = f"; finished results are kept in {out}" if out is not None else ""
        print(f"\n{prog}: interrupted{kept}", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
