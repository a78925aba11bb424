"""From a log's columns to checked rollouts: episodes, sampling period, units, velocities, split.

Conventions: the input logged on the row of ``x_k`` is the command applied from ``t_k`` to
``t_{k+1}`` (so the last row's input is not used); a time step longer than ``gap_factor · dt``
ends a rollout (a pause of the logger or a new run without an episode column); velocities are
estimated per rollout with :func:`pendulum_env.estimation.kalman_velocity` (which starts each
rollout at rest).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from koopman_pendulum.fit.config import FitConfig
from koopman_pendulum.fit.log import LogError, RowNames, parse_numbers

__all__ = [
    "ANGLE_UNITS",
    "MAX_ANGLE_SPAN",
    "MAX_ANGLE_STEP",
    "FitData",
    "LogLayout",
    "angle_plausibility",
    "episodes_from_columns",
    "split_and_window",
    "swing_back_and_forth",
]

#: Units an angle column may be logged in (``--angle-unit``).
ANGLE_UNITS = ("rad", "deg", "counts")
#: Largest change of an angle between two samples [rad]: half a turn per sample cannot be told
#: from the opposite turn (aliasing), so a larger step means the column is not in radians.
MAX_ANGLE_STEP = math.pi
#: Span of an angle within one rollout [rad] above which the report warns: two full turns, far
#: beyond the excitation's swings (about ±1.5 rad around hanging); degrees read as radians.
MAX_ANGLE_SPAN = 4 * math.pi

Rollout = tuple[np.ndarray, np.ndarray, float]


@dataclass(frozen=True)
class LogLayout:
    """Which columns of the log are what (from the command line)."""

    time: str
    episode: str | None
    states: list[str]
    inputs: list[str]
    angles: list[str]
    estimate_velocities: bool = False
    dt: float | None = None
    counts_per_meter: float | None = None
    counts_per_rev: float | None = None
    #: unit of the angle columns in the log: "rad", "deg" or "counts" (``counts_per_rev``)
    angle_unit: str = "rad"

    def columns(self) -> list[str]:
        """Every column read from the log."""
        extra = [self.episode] if self.episode else []
        return list(dict.fromkeys([self.time, *extra, *self.states, *self.inputs]))

    def check(self) -> None:
        """Consistency of the options alone (before reading the log)."""
        unknown = [a for a in self.angles if a not in self.states]
        if unknown:
            raise LogError(f"--angles {','.join(unknown)}: not among --states {self.states}")
        if self.estimate_velocities and (
            len(self.states) != 2
            or self.states[1] not in self.angles
            or self.states[0] in self.angles
        ):
            raise LogError(
                "--estimate-velocities needs --states POSITION,ANGLE (cart position [m], angle "
                f"[rad], the angle in --angles), got --states {','.join(self.states)}"
            )
        both = set(self.states) & set(self.inputs)
        if both:
            raise LogError(f"columns {sorted(both)} are both states and inputs")
        if self.angle_unit not in ANGLE_UNITS:
            raise LogError(f"--angle-unit {self.angle_unit}: expected one of {ANGLE_UNITS}")
        if (self.angle_unit == "counts") != (self.counts_per_rev is not None):
            raise LogError(
                "--angle-unit counts and --counts-per-rev go together (the angles are encoder "
                f"counts, converted with counts per revolution); got --angle-unit "
                f"{self.angle_unit} and --counts-per-rev {self.counts_per_rev}"
            )

    def column_units(self) -> dict[str, str]:
        """The unit of every column read, as logged (and what it is converted to)."""
        units = {self.time: "s"}
        if self.episode:
            units[self.episode] = "episode label"
        for name in self.states:
            if name in self.angles and self.angle_unit == "counts":
                units[name] = (
                    f"encoder counts, {self.counts_per_rev:g} per revolution, converted to rad"
                )
            elif name in self.angles:
                units[name] = {"rad": "rad", "deg": "deg, converted to rad"}[self.angle_unit]
            elif self.counts_per_meter is not None:
                units[name] = f"encoder counts, {self.counts_per_meter:g} per m, converted to m"
            else:
                units[name] = "m" if self.estimate_velocities else "as logged"
        for name in self.inputs:
            units[name] = "as logged (the command)"
        return units

    def state_names(self) -> list[str]:
        """Names of the model's states (velocities ``d<name>/dt`` added when estimated)."""
        if not self.estimate_velocities:
            return list(self.states)
        return [n for s in self.states for n in (s, f"d{s}/dt")]

    def angle_indices(self) -> list[int]:
        """Indices of the angles in the model's state vector."""
        names = self.state_names()
        return [names.index(a) for a in self.angles]


@dataclass
class FitData:
    """Rollouts ready for the sweep, and what the report says about them."""

    train: list[Rollout]
    validation: list[Rollout]
    test: list[Rollout]
    dt: float
    state_names: list[str]
    input_names: list[str]
    angle_indices: list[int]
    summary: dict[str, Any] = field(default_factory=dict)


def _episode_groups(values: np.ndarray) -> list[np.ndarray]:
    """Row indices of each episode value, episodes in order of first appearance."""
    _, first, inverse = np.unique(values, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    sorted_rows = np.argsort(rank[inverse], kind="stable")
    counts = np.bincount(rank[inverse], minlength=order.size)
    return np.split(sorted_rows, np.cumsum(counts)[:-1])


def _sampling_period(t: np.ndarray, groups: list[np.ndarray], rows: RowNames, layout: LogLayout):
    """Checked ``dt`` and the within-episode steps (time increasing, constant up to gaps)."""
    steps = []
    for g in groups:
        d = np.diff(t[g])
        bad = np.flatnonzero(d <= 0)
        if bad.size:
            k = int(bad[0])
            raise LogError(
                f"{rows(int(g[k + 1]))}: time {t[g[k + 1]]:g} s is not after the previous "
                f"sample's {t[g[k]]:g} s ({rows(int(g[k]))}) of the same episode"
            )
        steps.append(d)
    all_steps = np.concatenate(steps) if steps else np.empty(0)
    if all_steps.size == 0:
        raise LogError("too few samples: no episode has two samples")
    dt = float(layout.dt) if layout.dt is not None else float(np.median(all_steps))
    return dt, steps


def episodes_from_columns(
    columns: dict[str, np.ndarray], rows: RowNames, layout: LogLayout, cfg: FitConfig
) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, dict[str, Any]]:
    """Checked rollouts ``(states (T+1, n), inputs (T, r))``, ``dt`` [s] and a data summary.

    Raises
    ------
    LogError
        On a non-numeric or non-finite cell (naming the row and column), time not increasing
        within an episode, a time step off ``dt`` by more than the tolerance, too few samples.
    """
    t = parse_numbers(columns[layout.time], layout.time, rows)
    states = np.column_stack([parse_numbers(columns[c], c, rows) for c in layout.states])
    inputs = np.column_stack([parse_numbers(columns[c], c, rows) for c in layout.inputs])
    if layout.episode:
        groups = _episode_groups(np.asarray(columns[layout.episode]).astype(str))
    else:
        groups = [np.arange(t.size)]
    dt, steps = _sampling_period(t, groups, rows, layout)
    tol = cfg.dt_tolerance
    segments: list[np.ndarray] = []
    n_gaps = 0
    for g, d in zip(groups, steps, strict=True):
        gap = d > cfg.gap_factor * dt
        off = np.flatnonzero(~gap & (np.abs(d - dt) > tol * dt))
        if off.size:
            k = int(off[0])
            raise LogError(
                f"{rows(int(g[k + 1]))}: the time step from {rows(int(g[k]))} is {d[k]:.6g} s, "
                f"dt is {dt:.6g} s (tolerance {tol:.0%}); inconsistent sampling"
                + ("" if layout.dt is None else " (dt from --dt)")
            )
        cuts = np.flatnonzero(gap) + 1
        n_gaps += cuts.size
        segments.extend(np.split(g, cuts))
    short = [s for s in segments if s.size < cfg.min_episode_samples]
    if short:
        s = short[0]
        raise LogError(
            f"too few samples: the episode starting at {rows(int(s[0]))} has {s.size} samples "
            f"(at least {cfg.min_episode_samples} needed; {len(short)} such episodes)"
        )
    n_pairs = sum(s.size - 1 for s in segments)
    if n_pairs < cfg.min_total_samples:
        raise LogError(
            f"too few samples: {n_pairs} snapshot pairs in all, at least "
            f"{cfg.min_total_samples} needed"
        )
    states = _convert_units(states, layout)
    warnings = angle_plausibility(states, segments, rows, layout)
    rollouts = []
    for s in segments:
        x = states[s]
        if layout.estimate_velocities:
            from pendulum_env.estimation import kalman_velocity

            x = kalman_velocity(x, dt)
        rollouts.append((x, inputs[s][:-1]))
    summary = {
        "rows": int(t.size),
        "episodes": len(groups),
        "rollouts": len(rollouts),
        "time_gaps_split": int(n_gaps),
        "dt": dt,
        "dt_source": "--dt" if layout.dt is not None else "median time step",
        "duration_s": float(n_pairs * dt),
        "snapshot_pairs": int(n_pairs),
        "column_units": layout.column_units(),
        "warnings": warnings,
    }
    return rollouts, dt, summary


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


def angle_plausibility(
    states: np.ndarray, segments: list[np.ndarray], rows: RowNames, layout: LogLayout
) -> list[str]:
    """Refuse angle columns that cannot be radians; warnings for ones that may not be.

    ``states`` are converted to rad already. Within a rollout, a step above
    :data:`MAX_ANGLE_STEP` between two samples, or a swing of more than a full turn and back
    by more than a full turn (:func:`swing_back_and_forth`; a rod turns over the top and past
    hanging, then all the way back: degrees read as radians do this on every swing), is a
    LogError naming the rows and ``--angle-unit``. A span above :data:`MAX_ANGLE_SPAN`
    otherwise gives a warning (a rod may really turn over twice in one direction).
    """
    warnings = []
    unit = f"(--angle-unit {layout.angle_unit})"
    advice = "if it is logged in degrees, pass --angle-unit deg"
    for j, name in enumerate(layout.states):
        if name not in layout.angles:
            continue
        span_max, span_at = 0.0, 0
        for s in segments:
            theta = states[s, j]
            step = np.abs(np.diff(theta))
            k = int(np.argmax(step))
            if step[k] > MAX_ANGLE_STEP:
                raise LogError(
                    f"column {name!r} changes by {step[k]:.4g} rad {unit} from {rows(int(s[k]))} "
                    f"to {rows(int(s[k + 1]))}, more than half a turn per sample: not an "
                    f"angle in this unit; {advice}"
                )
            swing = swing_back_and_forth(theta)
            if swing > 2 * math.pi:
                raise LogError(
                    f"column {name!r} swings {swing:.4g} rad {unit} and back in the rollout "
                    f"starting at {rows(int(s[0]))}, more than a full turn each way: not an "
                    f"angle in this unit; {advice}"
                )
            span = float(theta.max() - theta.min())
            if span > span_max:
                span_max, span_at = span, int(s[0])
        if span_max > MAX_ANGLE_SPAN:
            warnings.append(
                f"column {name!r} spans {span_max / (2 * math.pi):.1f} turns {unit} in the "
                f"rollout starting at {rows(span_at)}: if it is not in that unit, pass "
                "--angle-unit deg, rad or counts"
            )
    return warnings


def _convert_units(states: np.ndarray, layout: LogLayout) -> np.ndarray:
    """Encoder counts to m (non-angles, ``/ counts_per_meter``); angles to rad (from counts,
    ``× 2π / counts_per_rev``, or degrees)."""
    states = states.copy()
    for j, name in enumerate(layout.states):
        if name in layout.angles:
            if layout.angle_unit == "counts":
                states[:, j] *= 2.0 * math.pi / layout.counts_per_rev
            elif layout.angle_unit == "deg":
                states[:, j] *= math.pi / 180.0
        elif layout.counts_per_meter is not None:
            states[:, j] /= layout.counts_per_meter
    return states


def _windows(rollouts: list[Rollout], width: int) -> list[Rollout]:
    """Consecutive windows of ``width`` steps (a shorter rollout is one window)."""
    out = []
    for states, inputs, dt in rollouts:
        if len(inputs) <= width:
            out.append((states, inputs, dt))
            continue
        for a in range(0, len(inputs) - width + 1, width):
            out.append((states[a : a + width + 1], inputs[a : a + width], dt))
    return out


def _cut(states: np.ndarray, inputs: np.ndarray, fractions: tuple[float, ...]):
    """One rollout cut in time into consecutive parts of the given fractions."""
    edges = np.round(np.cumsum((0.0, *fractions)) * len(inputs)).astype(int)
    return [(states[a : b + 1], inputs[a:b]) for a, b in itertools.pairwise(edges)]


def split_and_window(
    rollouts: list[tuple[np.ndarray, np.ndarray]], dt: float, window: int, cfg: FitConfig
) -> tuple[list[Rollout], list[Rollout], list[Rollout], str]:
    """Train / validation / test rollouts (validation and test as windows) and how it split.

    With 3 rollouts or more, whole rollouts go to each set (in order, ``cfg.fractions``); with
    fewer, each rollout is cut in time into the three parts.
    """
    if len(rollouts) >= 3:
        from pendulum_env.rollouts import split_rollouts

        parts = split_rollouts(list(rollouts), cfg.fractions)
        how = "by rollout"
    else:
        cut = [_cut(s, u, cfg.fractions) for s, u in rollouts]
        parts = tuple([c[i] for c in cut] for i in range(3))
        how = "each rollout cut in time"
    train, val, test = ([(s, u, dt) for s, u in part if len(u) >= 1] for part in parts)
    if not (train and val and test):
        raise LogError("too few samples to split into train / validation / test")
    return train, _windows(val, window), _windows(test, window), how
