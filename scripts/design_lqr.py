"""Thin entry point of ``koopman-pendulum lqr``.

``python scripts/design_lqr.py [options]`` runs ``koopman-pendulum lqr [options]``; the job
itself lives in :mod:`koopman_pendulum.lqr` (installed with the project).
"""

from __future__ import annotations

import sys

from koopman_pendulum.cli import main

if __name__ == "__main__":
    sys.exit(main(["lqr", *sys.argv[1:]]))
