"""Progress bars on a terminal only; a log redirected to a file gets one line per stage.

:func:`show_progress` is tqdm's ``disable=None`` rule for the libraries that take a plain
``progress`` flag (``koopman_models``' sweeps, stable-baselines3's ``progress_bar``): a bar
redraws itself with carriage returns, which in a file become one long unreadable line.
"""

from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["show_progress"]


def show_progress(requested: bool, *streams: TextIO | None) -> bool:
    """``requested`` and every stream a bar may draw on (default ``sys.stderr``) is a TTY."""
    for stream in streams or (sys.stderr,):
        isatty = getattr(stream, "isatty", None)
        if stream is None or isatty is None or not isatty():
            return False
    return bool(requested)
