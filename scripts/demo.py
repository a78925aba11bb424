"""Thin entry point of ``koopman-pendulum demo``.

``python scripts/demo.py [options]`` runs ``koopman-pendulum demo [options]``; the job
itself lives in :mod:`koopman_pendulum.demo` (installed with the project).
"""

from __future__ import annotations

import sys

from koopman_pendulum.cli import main

if __name__ == "__main__":
    sys.exit(main(["demo", *sys.argv[1:]]))
