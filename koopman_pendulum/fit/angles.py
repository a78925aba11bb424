"""Angle columns that cannot be radians: refused, or a warning when they may not be.

Within a rollout, a step above :data:`MAX_ANGLE_STEP` between two samples, or a swing of more
than a full turn and back by more than a full turn (:func:`swing_back_and_forth`; a rod turns
over the top and past hanging, then all the way back: degrees read as radians do this on every
swing), is a LogError naming the rows and ``--angle-unit``. A span above :data:`MAX_ANGLE_SPAN`
otherwise gives a warning (a rod may really turn over twice in one direction).

:class:`AngleCheck` takes the rollouts one at a time (a log read from files holds one episode
at a time) and gives the error or warnings :func:`angle_plausibility` gives on all of them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from koopman_pendulum.fit.log import LogError, RowNames

__all__ = [
    "MAX_ANGLE_SPAN",
    "MAX_ANGLE_STEP",
    "AngleCheck",
    "angle_plausibility",
    "swing_back_and_forth",
]

#: Largest change of an angle between two samples [rad]: half a turn per sample cannot be told
#: from the opposite turn (aliasing), so a larger step means the column is not in radians.
MAX_ANGLE_STEP = math.pi
#: Span of an angle within one rollout [rad] above which the report warns: two full turns, far
#: beyond the excitation's swings (about ±1.5 rad around hanging); degrees read as radians.
MAX_ANGLE_SPAN = 4 * math.pi


def swing_back_and_forth(theta: np.ndarray) -> float:
    """The largest ``h`` such that ``theta`` rises by ``h`` and falls back by ``h`` after it (or
    falls and rises back): ``max_j min(θ_j - min θ_{≤j}, θ_j - min θ_{≥j})`` over peaks, and
    the same over valleys. Vectorised with running minima."""
    best = 0.0
    for v in (theta, -theta):
        left = np.minimum.accumulate(v)
        right = np.minimum.accumulate(v[::-1])[::-1]
        best = max(best, float(np.max(np.minimum(v - left, v - right))))
    return best


class AngleCheck:
    """The checks of the module doc over rollouts given one at a time (:meth:`add`), in the
    order of a check column by column: :meth:`result` raises the first angle column's first
    problem (in rollout order), else gives the warnings.

    ``layout``: a :class:`koopman_pendulum.fit.prepare.LogLayout` (its ``states``, ``angles``
    and ``angle_unit``).
    """

    def __init__(self, layout: Any) -> None:
        self.unit = f"(--angle-unit {layout.angle_unit})"
        self.columns = [(j, n) for j, n in enumerate(layout.states) if n in layout.angles]
        self.errors: dict[int, str] = {}  # column: the message of its first problem
        self.spans: dict[int, tuple[float, str]] = {j: (0.0, "") for j, _ in self.columns}

    def add(self, states: np.ndarray, rows: RowNames) -> None:
        """One rollout's readings (rad already; columns as ``layout.states``) and rows."""
        advice = "if it is logged in degrees, pass --angle-unit deg"
        for j, name in self.columns:
            if j in self.errors:
                continue
            theta = states[:, j]
            step = np.abs(np.diff(theta))
            k = int(np.argmax(step))
            if step[k] > MAX_ANGLE_STEP:
                self.errors[j] = (
                    f"column {name!r} changes by {step[k]:.4g} rad {self.unit} from {rows(k)} "
                    f"to {rows(k + 1)}, more than half a turn per sample: not an "
                    f"angle in this unit; {advice}"
                )
                continue
            swing = swing_back_and_forth(theta)
            if swing > 2 * math.pi:
                self.errors[j] = (
                    f"column {name!r} swings {swing:.4g} rad {self.unit} and back in the rollout "
                    f"starting at {rows(0)}, more than a full turn each way: not an "
                    f"angle in this unit; {advice}"
                )
                continue
            span = float(theta.max() - theta.min())
            if span > self.spans[j][0]:
                self.spans[j] = (span, rows(0))

    def result(self) -> list[str]:
        """The warnings; a LogError for the first angle column with a problem."""
        warnings = []
        for j, name in self.columns:
            if j in self.errors:
                raise LogError(self.errors[j])
            span_max, span_at = self.spans[j]
            if span_max > MAX_ANGLE_SPAN:
                warnings.append(
                    f"column {name!r} spans {span_max / (2 * math.pi):.1f} turns {self.unit} in "
                    f"the rollout starting at {span_at}: if it is not in that unit, pass "
                    "--angle-unit deg, rad or counts"
                )
        return warnings


def angle_plausibility(rollouts: list[tuple[np.ndarray, RowNames]], layout: Any) -> list[str]:
    """Refuse angle columns that cannot be radians; warnings for ones that may not be (module
    doc). ``rollouts``: the states of each rollout (converted to rad already) and its rows'
    names."""
    check = AngleCheck(layout)
    for states, rows in rollouts:
        check.add(states, rows)
    return check.result()
