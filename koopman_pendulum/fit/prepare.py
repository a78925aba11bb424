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
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from koopman_models.io.store import TrajectoryStore
from koopman_pendulum.fit.angles import (
    MAX_ANGLE_SPAN,
    MAX_ANGLE_STEP,
    AngleCheck,
    angle_plausibility,
    swing_back_and_forth,
)
from koopman_pendulum.fit.config import FitConfig
from koopman_pendulum.fit.episodes import Episode, HeldEpisodes, Spill, SpilledEpisodes
from koopman_pendulum.fit.log import Chunk, LogError, RowNames, parse_numbers

__all__ = [
    "ANGLE_UNITS",
    "MAX_ANGLE_SPAN",
    "MAX_ANGLE_STEP",
    "FitData",
    "LogLayout",
    "angle_plausibility",
    "episodes_from_chunks",
    "episodes_from_columns",
    "split_and_window",
    "split_ranges",
    "split_store",
    "swing_back_and_forth",
]

#: Units an angle column may be logged in (``--angle-unit``).
ANGLE_UNITS = ("rad", "deg", "counts")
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
    """Rollouts ready for the sweep, and what the report says about them.

    ``train``, ``validation``, ``test``: lists of ``(states, inputs, dt)``, or views of one
    :class:`koopman_models.io.store.TrajectoryStore` (a long log's rollouts in files, read a
    window at a time; :meth:`load` holds them in memory instead).
    """

    train: list[Rollout] | TrajectoryStore
    validation: list[Rollout] | TrajectoryStore
    test: list[Rollout] | TrajectoryStore
    dt: float
    state_names: list[str]
    input_names: list[str]
    angle_indices: list[int]
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def stored(self) -> bool:
        """Whether the sets are views of a store (files), not arrays in memory."""
        return isinstance(self.train, TrajectoryStore)

    def load(self) -> None:
        """Read stored sets into memory (``(states, inputs, dt)`` lists, as a log held in
        memory gives them); sets in memory stay as they are."""
        if self.stored:
            self.train, self.validation, self.test = (
                s.load() for s in (self.train, self.validation, self.test)
            )


def _episode_groups(values: np.ndarray) -> list[np.ndarray]:
    """Row indices of each episode value, episodes in order of first appearance."""
    _, first, inverse = np.unique(values, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    sorted_rows = np.argsort(rank[inverse], kind="stable")
    counts = np.bincount(rank[inverse], minlength=order.size)
    return np.split(sorted_rows, np.cumsum(counts)[:-1])


def _chunk_readings(columns: dict[str, np.ndarray], rows: RowNames, layout: LogLayout):
    """A chunk's time, states (converted to the model's units) and inputs, checked."""
    t = parse_numbers(columns[layout.time], layout.time, rows)
    states = np.column_stack([parse_numbers(columns[c], c, rows) for c in layout.states])
    inputs = np.column_stack([parse_numbers(columns[c], c, rows) for c in layout.inputs])
    _convert_units(states, layout)
    return t, states, inputs


def _gather_episodes(
    chunks: Iterable[Chunk], layout: LogLayout, spill: Spill | None = None
) -> tuple[HeldEpisodes | SpilledEpisodes, int]:
    """The chunks' samples grouped by episode (in order of first appearance; one episode when
    the log has no episode column) and the number of rows. Each chunk is checked, converted
    to the model's units and split at once; only its float data are kept (the labels are not).

    Held in memory, an episode's parts are joined one episode at a time at the end; once more
    rows than ``spill`` allows are read, the parts held so far and every later one go to the
    files of :class:`koopman_pendulum.fit.episodes.SpilledEpisodes` instead.
    """
    parts: dict[str, list[tuple[np.ndarray, ...]]] = {}
    spilled: SpilledEpisodes | None = None
    rows0: RowNames | None = None
    n_rows = 0
    for columns, rows in chunks:
        t, states, inputs = _chunk_readings(columns, rows, layout)
        rows0, n_rows = rows, n_rows + t.size
        if layout.episode is None:
            parts.setdefault("", []).append((t, states, inputs, rows.numbers))
        else:
            labels = np.asarray(columns[layout.episode]).astype(str)
            for g in _episode_groups(labels):
                piece = (t[g], states[g], inputs[g], rows.numbers[g])
                parts.setdefault(str(labels[g[0]]), []).append(piece)
            del labels
        del columns
        if spill is not None and spilled is None and spill.wanted(n_rows):
            spilled = spill.readings(states.shape[1], inputs.shape[1], rows)
        if spilled is not None:  # the parts held so far go to the files, in episode order
            for label in list(parts):
                for piece in parts.pop(label):
                    spilled.add(label, *piece)
    assert rows0 is not None  # the reader refuses a log without rows
    if spilled is not None:
        spilled.finish()
        return spilled, n_rows
    episodes = []
    for key in list(parts):
        t, states, inputs, numbers = (np.concatenate(p) for p in zip(*parts.pop(key), strict=True))
        episodes.append(Episode(t, states, inputs, rows0.subset(numbers)))
    return HeldEpisodes(episodes), n_rows


Episodes = HeldEpisodes | SpilledEpisodes


def _sampling_period(episodes: Episodes, layout: LogLayout) -> float:
    """Checked ``dt`` [s] (time increasing within each episode; ``--dt``, else the median of
    the within-episode steps)."""
    steps = episodes.steps()
    for i in range(len(episodes)):
        t = episodes.times(i)
        d = np.diff(t)
        bad = np.flatnonzero(d <= 0)
        if bad.size:
            k, rows = int(bad[0]), episodes.rows(i)
            raise LogError(
                f"{rows(k + 1)}: time {t[k + 1]:g} s is not after the previous "
                f"sample's {t[k]:g} s ({rows(k)}) of the same episode"
            )
        steps.add(d)
    if steps.count == 0:
        raise LogError("too few samples: no episode has two samples")
    return float(layout.dt) if layout.dt is not None else steps.median()


Segment = tuple[int, int, int]


def _segments(
    episodes: Episodes, dt: float, layout: LogLayout, cfg: FitConfig
) -> tuple[list[Segment], int]:
    """``(episode, first, stop)`` sample ranges of the rollouts (episodes cut at time gaps),
    and the number of gaps; a step off ``dt`` by more than the tolerance is a LogError."""
    tol = cfg.dt_tolerance
    segments = []
    n_gaps = 0
    for i in range(len(episodes)):
        t = episodes.times(i)
        d = np.diff(t)
        gap = d > cfg.gap_factor * dt
        off = np.flatnonzero(~gap & (np.abs(d - dt) > tol * dt))
        if off.size:
            k, rows = int(off[0]), episodes.rows(i)
            raise LogError(
                f"{rows(k + 1)}: the time step from {rows(k)} is {d[k]:.6g} s, "
                f"dt is {dt:.6g} s (tolerance {tol:.0%}); inconsistent sampling"
                + ("" if layout.dt is None else " (dt from --dt)")
            )
        edges = [0, *(np.flatnonzero(gap) + 1).tolist(), t.size]
        n_gaps += len(edges) - 2
        segments.extend((i, a, b) for a, b in itertools.pairwise(edges))
    return segments, n_gaps


def _count_pairs(episodes: Episodes, segments: list[Segment], cfg: FitConfig) -> int:
    """The snapshot pairs of all rollouts; a LogError for a short rollout or too few pairs."""
    short = [(i, a, b) for i, a, b in segments if b - a < cfg.min_episode_samples]
    if short:
        i, a, b = short[0]
        raise LogError(
            f"too few samples: the episode starting at {episodes.rows(i)(a)} has {b - a} "
            f"samples (at least {cfg.min_episode_samples} needed; {len(short)} such episodes)"
        )
    n_pairs = sum(b - a - 1 for _, a, b in segments)
    if n_pairs < cfg.min_total_samples:
        raise LogError(
            f"too few samples: {n_pairs} snapshot pairs in all, at least "
            f"{cfg.min_total_samples} needed"
        )
    return n_pairs


def _rollouts(
    episodes: Episodes, segments: list[Segment], dt: float, layout: LogLayout, sink: Any
) -> list[str]:
    """Append every rollout ``(states, inputs)`` to ``sink`` (``append(x, u)``): the readings,
    or their Kalman estimate ``[x, v, θ, ω]`` with ``--estimate-velocities``; one rollout read
    at a time, an episode released when its rollouts are made. The angle checks' warnings; a
    LogError for an angle column that cannot be radians (:mod:`.angles`)."""
    check = AngleCheck(layout)
    for k, (i, a, b) in enumerate(segments):
        x, inputs, rows = episodes.segment(i, a, b)
        check.add(x, rows)
        if layout.estimate_velocities:
            from pendulum_env.estimation import kalman_velocity

            x = kalman_velocity(x, dt)  # the causal filter, started at rest per rollout
        sink.append(x, inputs[:-1])
        if k + 1 == len(segments) or segments[k + 1][0] != i:  # the episode's last rollout
            episodes.release(i, layout.estimate_velocities)
    return check.result()


class _RolloutList:
    """Rollouts ``(states, inputs)`` held in a list (the sink of :func:`_rollouts`)."""

    def __init__(self) -> None:
        self.rollouts: list[tuple[np.ndarray, np.ndarray]] = []

    def append(self, states: np.ndarray, inputs: np.ndarray) -> None:
        self.rollouts.append((states, inputs))


def episodes_from_chunks(
    chunks: Iterable[Chunk], layout: LogLayout, cfg: FitConfig, spill: Spill | None = None
) -> tuple[list[tuple[np.ndarray, np.ndarray]] | TrajectoryStore, float, dict[str, Any]]:
    """Checked rollouts ``(states (T+1, n), inputs (T, r))``, ``dt`` [s] and a data summary,
    from the chunks of :func:`koopman_pendulum.fit.log.iter_chunks`.

    Held in memory (no ``spill``, or a log of no more rows than it allows): at the peak the
    float columns read (time, states, inputs: 8 bytes each per row) and the row numbers (8
    bytes per row) once, plus one episode's join; each rollout's Kalman estimate replaces its
    readings as it is made, and the time column and row numbers are released with the last
    check. The rollouts come as a list.

    Spilled (a longer log, :class:`koopman_pendulum.fit.episodes.Spill`): the readings go to
    temporary files as they are read and are read back for the checks (each episode's time
    column twice) and the estimate (a rollout at a time); the rollouts go to a temporary
    :class:`koopman_models.io.store.TrajectoryStore`, which is returned. Memory: one chunk,
    one episode's time column, one rollout and an index of a few numbers per episode and
    chunk. The same checks in the same order, the same numbers.

    Raises
    ------
    LogError
        On a non-numeric or non-finite cell (naming the row and column), time not increasing
        within an episode, a time step off ``dt`` by more than the tolerance, too few samples.
    """
    episodes, n_rows = _gather_episodes(chunks, layout, spill)
    try:
        dt = _sampling_period(episodes, layout)
        segments, n_gaps = _segments(episodes, dt, layout, cfg)
        n_pairs = _count_pairs(episodes, segments, cfg)
        if isinstance(episodes, SpilledEpisodes):
            assert spill is not None
            n, r = len(layout.state_names()), len(layout.inputs)
            with spill.writer(n, r, dt) as writer:  # removed on an error
                warnings = _rollouts(episodes, segments, dt, layout, writer)
            rollouts: Any = writer.store()
        else:
            held = _RolloutList()
            warnings = _rollouts(episodes, segments, dt, layout, held)
            rollouts = held.rollouts
    finally:
        episodes.close()
    summary = {
        "rows": int(n_rows),
        "episodes": len(episodes),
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


def episodes_from_columns(
    columns: dict[str, np.ndarray], rows: RowNames, layout: LogLayout, cfg: FitConfig
) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, dict[str, Any]]:
    """:func:`episodes_from_chunks` of a log held whole (one chunk)."""
    rollouts, dt, summary = episodes_from_chunks([(columns, rows)], layout, cfg)
    return list(rollouts), dt, summary


def _convert_units(states: np.ndarray, layout: LogLayout) -> None:
    """In place: encoder counts to m (non-angles, ``/ counts_per_meter``); angles to rad (from
    counts, ``× 2π / counts_per_rev``, or degrees)."""
    for j, name in enumerate(layout.states):
        if name in layout.angles:
            if layout.angle_unit == "counts":
                states[:, j] *= 2.0 * math.pi / layout.counts_per_rev
            elif layout.angle_unit == "deg":
                states[:, j] *= math.pi / 180.0
        elif layout.counts_per_meter is not None:
            states[:, j] /= layout.counts_per_meter


def _window_ranges(ranges: list[Segment], width: int) -> list[Segment]:
    """Consecutive windows of ``width`` steps of each ``(rollout, a, b)`` range of pairs (a
    range of ``width`` pairs or fewer is one window)."""
    out = []
    for e, a, b in ranges:
        if b - a <= width:
            out.append((e, a, b))
            continue
        out.extend((e, a + k, a + k + width) for k in range(0, b - a - width + 1, width))
    return out


def split_ranges(
    lengths: list[int], window: int, cfg: FitConfig
) -> tuple[list[Segment], list[Segment], list[Segment], str]:
    """Train / validation / test as ``(rollout, a, b)`` ranges of pairs (states ``a .. b``,
    inputs ``a .. b - 1``) of rollouts of ``lengths`` pairs, validation and test as windows
    of ``window`` pairs, and how it split.

    With 3 rollouts or more, whole rollouts go to each set (in order, ``cfg.fractions``); with
    fewer, each rollout is cut in time into the three parts.
    """
    if len(lengths) >= 3:
        from pendulum_env.rollouts import split_rollouts

        groups = split_rollouts(list(range(len(lengths))), cfg.fractions)
        parts = [[(e, 0, lengths[e]) for e in g] for g in groups]
        how = "by rollout"
    else:
        parts = [[], [], []]
        for e, n_pairs in enumerate(lengths):
            edges = np.round(np.cumsum((0.0, *cfg.fractions)) * n_pairs).astype(int)
            for part, (a, b) in zip(parts, itertools.pairwise(edges.tolist()), strict=True):
                part.append((e, a, b))
        how = "each rollout cut in time"
    train, val, test = ([(e, a, b) for e, a, b in part if b - a >= 1] for part in parts)
    if not (train and val and test):
        raise LogError("too few samples to split into train / validation / test")
    return train, _window_ranges(val, window), _window_ranges(test, window), how


def split_and_window(
    rollouts: list[tuple[np.ndarray, np.ndarray]], dt: float, window: int, cfg: FitConfig
) -> tuple[list[Rollout], list[Rollout], list[Rollout], str]:
    """Train / validation / test rollouts (validation and test as windows) and how it split
    (:func:`split_ranges`), as views of the rollouts' arrays."""
    sets = split_ranges([len(u) for _, u in rollouts], window, cfg)

    def views(ranges: list[Segment]) -> list[Rollout]:
        return [(rollouts[e][0][a : b + 1], rollouts[e][1][a:b], dt) for e, a, b in ranges]

    return views(sets[0]), views(sets[1]), views(sets[2]), sets[3]


def split_store(
    store: TrajectoryStore, window: int, cfg: FitConfig
) -> tuple[TrajectoryStore, TrajectoryStore, TrajectoryStore, str]:
    """:func:`split_and_window` of the rollouts of a store: the sets as views of it
    (:meth:`koopman_models.io.store.TrajectoryStore.windows`; nothing is read)."""
    sets = split_ranges(store.n_steps.tolist(), window, cfg)
    return store.windows(sets[0]), store.windows(sets[1]), store.windows(sets[2]), sets[3]
