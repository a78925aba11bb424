"""Thin entry point of ``koopman-pendulum rl``.

``python scripts/rl_compare.py [options]`` runs ``koopman-pendulum rl [options]``; the job
itself lives in :mod:`koopman_pendulum.rl` (installed with the project).
"""

from __future__ import annotations

import sys

from koopman_pendulum.cli import main

if __name__ == "__main__":
    sys.exit(main(["rl", *sys.argv[1:]]))
