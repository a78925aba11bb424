"""Where a log's episodes are kept while the fit job checks them: in memory, or in files.

The job reads a log chunk by chunk (:mod:`.log`) and groups its samples by episode
(:mod:`.prepare`). A small log's episodes are held in memory (:class:`HeldEpisodes`). Above a
number of rows (:class:`Spill`), every piece of an episode (the rows of one episode in one
chunk) goes to the files of a temporary folder instead (:class:`SpilledEpisodes`: time,
states, inputs and row numbers, 40 bytes per row for two states and one input), and the checks
and the velocity estimate read them back (the time column an episode at a time, the rest a
rollout at a time); the rollouts then go to a
:class:`koopman_models.io.store.TrajectoryStore` (:meth:`Spill.writer`). What stays in memory
is the index of the pieces (a few numbers per episode and chunk), one episode's time column and
one rollout: a log of many episodes costs memory per episode, not per row.

The time steps' median (the sampling period) is found in a file as well
(:class:`SpilledSteps`: an exact selection on the bits of the values, four passes over the
file, the same number as ``numpy.median`` of them all).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.io.store import StoreWriter
from koopman_pendulum.fit.log import RowNames
from koopman_pendulum.memory import release_freed_memory

__all__ = [
    "CACHE_ROWS",
    "Episode",
    "HeldEpisodes",
    "HeldSteps",
    "Spill",
    "SpilledEpisodes",
    "SpilledSteps",
]

#: Rows of a spilled file read at once and kept for the reads that follow (episodes are
#: mostly read in the order they were written): 65,536 rows, 0.5 MiB per column.
CACHE_ROWS = 65_536
#: Values of the steps file read at once by the median's passes (8 MiB).
STEP_BLOCK = 1 << 20


@dataclass
class Episode:
    """One episode's samples: time [s], states (converted units), inputs and row numbers."""

    t: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    rows: RowNames


class HeldSteps:
    """The time steps of every episode [s], held in memory; ``numpy.median`` of them all."""

    def __init__(self) -> None:
        self.parts: list[np.ndarray] = []
        self.count = 0

    def add(self, steps: np.ndarray) -> None:
        self.parts.append(steps)
        self.count += steps.size

    def median(self) -> float:
        return float(np.median(np.concatenate(self.parts)))


class HeldEpisodes:
    """A log's episodes in memory, in order of first appearance."""

    def __init__(self, episodes: list[Episode]) -> None:
        self.episodes = episodes

    def __len__(self) -> int:
        return len(self.episodes)

    def times(self, i: int) -> np.ndarray:
        return self.episodes[i].t

    def rows(self, i: int) -> RowNames:
        return self.episodes[i].rows

    def segment(self, i: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray, RowNames]:
        """Samples ``a .. b - 1`` of episode ``i``: states, inputs and their rows."""
        ep = self.episodes[i]
        return ep.states[a:b], ep.inputs[a:b], ep.rows.subset(ep.rows.numbers[a:b])

    def release(self, i: int, estimated: bool) -> None:
        """Drop episode ``i``'s time column, and its readings when ``estimated`` (its rollouts
        are made)."""
        ep = self.episodes[i]
        ep.t = np.empty(0)
        if estimated:  # the readings are replaced by the estimate
            ep.states = np.empty((0, ep.states.shape[1]))

    def steps(self) -> HeldSteps:
        return HeldSteps()

    def close(self) -> None:
        """Nothing to remove."""


class _ColumnFile:
    """A file of rows of ``n_columns`` values of ``dtype``, appended to, then read back with
    a cache of :data:`CACHE_ROWS` rows."""

    def __init__(self, path: Path, dtype: Any, n_columns: int) -> None:
        self.path, self.dtype, self.n_columns = path, np.dtype(dtype), int(n_columns)
        self.file: Any = path.open("xb")
        self.rows = 0
        self.cache_first, self.cache = 0, np.empty((0, self.n_columns), self.dtype)

    def append(self, values: np.ndarray) -> None:
        a = np.ascontiguousarray(values, dtype=self.dtype).reshape(-1, self.n_columns)
        self.file.write(a.data)
        self.rows += a.shape[0]

    def finish(self) -> None:
        self.file.close()

    def fetch(self, first: int, count: int) -> np.ndarray:
        n_values = count * self.n_columns
        offset = first * self.n_columns * self.dtype.itemsize
        values = np.fromfile(self.path, dtype=self.dtype, count=n_values, offset=offset)
        if values.size != n_values:
            raise OSError(
                f"{self.path}: {values.size} values at byte {offset}, {n_values} expected"
            )
        return values.reshape(count, self.n_columns)

    def read(self, first: int, count: int) -> np.ndarray:
        """Rows ``first .. first + count - 1`` (a new array)."""
        if not 0 <= first <= first + count <= self.rows:
            raise IndexError(f"{self.path}: rows [{first}, {first + count}) of {self.rows}")
        if count > CACHE_ROWS:
            return self.fetch(first, count)
        end = self.cache_first + self.cache.shape[0]
        if not (self.cache_first <= first and first + count <= end):
            self.cache_first = first
            self.cache = self.fetch(first, min(CACHE_ROWS, self.rows - first))
        a = first - self.cache_first
        return self.cache[a : a + count].copy()


class SpilledSteps:
    """The time steps of every episode [s] in a file; their exact median (``numpy.median``).

    The steps are positive floats (checked before they are added), ordered as their bit
    patterns: the ``k``-th smallest is found 16 bits at a time, from the top, each pass a
    histogram of the next 16 bits of the values that share the bits found so far (memory:
    65,536 counts and a block of :data:`STEP_BLOCK` values).
    """

    def __init__(self, path: Path) -> None:
        self.values = _ColumnFile(path, np.float64, 1)
        self.count = 0

    def add(self, steps: np.ndarray) -> None:
        self.values.append(steps)
        self.count += steps.size

    def _blocks(self) -> Iterator[np.ndarray]:
        for first in range(0, self.count, STEP_BLOCK):
            n = min(STEP_BLOCK, self.count - first)
            yield self.values.fetch(first, n).reshape(-1).view(np.uint64)

    def kth_smallest(self, k: int) -> float:
        """The ``k``-th smallest step (from 0)."""
        prefix = 0
        for level in range(4):
            shift = np.uint64(48 - 16 * level)
            counts = np.zeros(1 << 16, dtype=np.int64)
            for bits in self._blocks():
                if level:
                    bits = bits[(bits >> (shift + np.uint64(16))) == np.uint64(prefix)]
                digits = ((bits >> shift) & np.uint64(0xFFFF)).astype(np.int64)
                counts += np.bincount(digits, minlength=1 << 16)
            below = np.cumsum(counts)
            digit = int(np.searchsorted(below, k, side="right"))
            k -= int(below[digit - 1]) if digit else 0
            prefix = (prefix << 16) | digit
        return float(np.array([prefix], dtype=np.uint64).view(np.float64)[0])

    def median(self) -> float:
        self.values.finish()
        lo, hi = (self.count - 1) // 2, self.count // 2
        middle = [self.kth_smallest(lo)] + ([self.kth_smallest(hi)] if hi != lo else [])
        return float(np.mean(np.array(middle)))


class SpilledEpisodes:
    """A log's episodes in files of ``folder`` (module doc), in order of first appearance.

    :meth:`add` appends a piece of an episode; after :meth:`finish`, :meth:`episode` reads an
    episode's pieces back and joins them (:meth:`times` and :meth:`rows` read one column).
    """

    def __init__(
        self, folder: Path, n_states: int, n_inputs: int, rows: RowNames, cleanup: Any = None
    ) -> None:
        self.folder = Path(folder)
        self.word, self.files = rows.word, rows.files
        self.columns = {
            "t": _ColumnFile(self.folder / "t.f64", np.float64, 1),
            "states": _ColumnFile(self.folder / "states.f64", np.float64, n_states),
            "inputs": _ColumnFile(self.folder / "inputs.f64", np.float64, n_inputs),
            "numbers": _ColumnFile(self.folder / "rows.i64", np.int64, 1),
        }
        self.pieces: dict[str, list[list[int]]] = {}  # label: [first row, rows] of its pieces
        self.labels: list[str] = []
        self._cleanup = cleanup  # removes the folder

    def add(
        self, label: str, t: np.ndarray, states: np.ndarray, inputs: np.ndarray, numbers: Any
    ) -> None:
        """Append the rows of one piece of episode ``label``."""
        first = self.columns["t"].rows
        for name, values in (
            ("t", t),
            ("states", states),
            ("inputs", inputs),
            ("numbers", numbers),
        ):
            self.columns[name].append(values)
        pieces = self.pieces.setdefault(label, [])
        if pieces and pieces[-1][0] + pieces[-1][1] == first:  # the rows just before: one piece
            pieces[-1][1] += t.size
        else:
            pieces.append([first, int(t.size)])

    def finish(self) -> None:
        """Close the files; the episodes can be read from now on."""
        for f in self.columns.values():
            f.finish()
        self.labels = list(self.pieces)

    def __len__(self) -> int:
        return len(self.labels)

    def _read(self, i: int, name: str, a: int = 0, b: int | None = None) -> np.ndarray:
        """Samples ``a .. b - 1`` of episode ``i``'s column ``name`` (all by default)."""
        col = self.columns[name]
        parts, start = [], 0
        for first, n in self.pieces[self.labels[i]]:
            end = start + n if b is None else min(b, start + n)
            lo, hi = max(a, start), end
            if lo < hi:
                parts.append(col.read(first + lo - start, hi - lo))
            start += n
        out = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return out[:, 0] if name in ("t", "numbers") else out

    def times(self, i: int) -> np.ndarray:
        return self._read(i, "t")

    def rows(self, i: int) -> RowNames:
        return RowNames(self._read(i, "numbers"), self.word, self.files)

    def segment(self, i: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray, RowNames]:
        """Samples ``a .. b - 1`` of episode ``i``: states, inputs and their rows (only these
        rows are read)."""
        rows = RowNames(self._read(i, "numbers", a, b), self.word, self.files)
        return self._read(i, "states", a, b), self._read(i, "inputs", a, b), rows

    def release(self, i: int, estimated: bool) -> None:
        """Nothing held: an episode is read again when asked for."""

    def steps(self) -> SpilledSteps:
        return SpilledSteps(self.folder / "steps.f64")

    def close(self) -> None:
        """Remove the files (when made by :meth:`Spill.readings`)."""
        if self._cleanup is not None:
            self._cleanup()


class Spill:
    """When and where the fit job keeps a log's episodes and rollouts in files.

    ``rows``: a log of more rows than this is spilled (None: never); ``scratch``: the
    ``contextlib.ExitStack`` of the job, which removes every temporary folder made here when
    the job ends (a success, an error or Ctrl-C).
    """

    def __init__(self, rows: int | None, scratch: contextlib.ExitStack) -> None:
        self.rows, self.scratch = rows, scratch

    def wanted(self, n_rows: int) -> bool:
        """Whether ``n_rows`` rows read are to be spilled."""
        return self.rows is not None and n_rows > self.rows

    def readings(self, n_states: int, n_inputs: int, rows: RowNames) -> SpilledEpisodes:
        """An empty :class:`SpilledEpisodes` in a new temporary folder; from now on the
        process hands freed memory back at once (:mod:`koopman_pendulum.memory`: a job that
        reads its data a window at a time would otherwise grow with the log)."""
        release_freed_memory()
        folder = tempfile.TemporaryDirectory(prefix="koopman-fit-log-")
        self.scratch.callback(folder.cleanup)
        return SpilledEpisodes(Path(folder.name), n_states, n_inputs, rows, folder.cleanup)

    def writer(self, n_states: int, n_inputs: int, dt: float) -> StoreWriter:
        """A :class:`StoreWriter` of a temporary store (removed with the job's scratch)."""
        writer = StoreWriter.temporary(n_states, n_inputs, dt, prefix="koopman-fit-store-")
        self.scratch.callback(writer.remove)
        return writer
