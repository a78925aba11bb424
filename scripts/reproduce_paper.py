"""Thin entry point of ``koopman-pendulum reproduce``.

``python scripts/reproduce_paper.py [options]`` runs ``koopman-pendulum reproduce [options]``;
the job itself lives in :mod:`koopman_pendulum.reproduce` (installed with the project).
"""

from __future__ import annotations

import sys

from koopman_pendulum.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
