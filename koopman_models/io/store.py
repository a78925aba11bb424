"""Trajectories kept in files and read back a window at a time: fits of data larger than memory.

A :class:`TrajectoryStore` holds rollouts in two files of float64 rows: ``states`` (the
``T_i + 1`` rows of every rollout, one rollout after the other) and ``inputs`` (the ``T_i``
rows). In memory it keeps only an index, three integers per rollout (24 bytes). Its items are
:class:`StoredTrajectory` objects whose ``states`` and ``inputs`` are :class:`StoredArray`
views: the shape is known at once, and an index reads only the rows it needs from the file
(``numpy.fromfile`` at an offset). There is no memory map, so rows once read and dropped do
not stay in the process's resident memory.

A blocked fit (``PQEDMD.fit(store, block_rows=...)``, :mod:`koopman_models.fit.blocked`) reads
each window once per pass over the data: its memory grows with the block and the number of
rollouts (the index), not with the number of samples. Anything that takes a store's arrays
whole (``numpy.asarray`` of a whole ``StoredArray`` is one rollout; :meth:`TrajectoryStore.load`
is all of them) holds them in memory as usual.

Views share the files and copy nothing: a slice or :meth:`~TrajectoryStore.select` of a store,
its :meth:`~TrajectoryStore.windows` (ranges of samples of its rollouts) and its
:meth:`~TrajectoryStore.with_images` (each rollout followed by an affine image of it, the
mirror images of :func:`koopman_models.fit.symmetry.with_mirror_images`). A store pickles as
its folder's path and its index (a Dask or joblib worker on the same file system reads the
files itself). :class:`StoreWriter` checks what it writes (shapes, finite values) as
:class:`koopman_models.data.Trajectory` does, so that reads need no checks.

A temporary store (:meth:`StoreWriter.temporary`) lives in a folder of its own, removed when
the writer's ``with`` block raises, and otherwise when the store is closed
(:meth:`TrajectoryStore.close`, or the end of its ``with`` block, an exception included).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.data import TrajectoryShape, as_trajectories

__all__ = [
    "ITEM_BYTES",
    "StoreWriter",
    "StoredArray",
    "StoredTrajectory",
    "TrajectoryStore",
    "states_range",
    "trajectory_set",
]

#: Bytes of one stored value (float64, little-endian on disk).
ITEM_BYTES = 8
FILE_DTYPE = np.dtype("<f8")
#: Names of the two files of a store, in its folder.
STATES_FILE, INPUTS_FILE = "states.f64", "inputs.f64"


def read_rows(path: Path, first: int, count: int, n_columns: int) -> np.ndarray:
    """Rows ``first .. first + count - 1`` of a file of float64 rows of ``n_columns`` values,
    as a new (count, n_columns) array.

    Raises
    ------
    OSError
        When the file cannot be read here (a worker on another machine without the folder)
        or is shorter than the rows asked for.
    """
    n_values = count * n_columns
    offset = first * n_columns * ITEM_BYTES
    if n_values == 0:
        return np.empty((0, n_columns))
    try:
        values = np.fromfile(path, dtype=FILE_DTYPE, count=n_values, offset=offset)
    except FileNotFoundError:
        raise FileNotFoundError(
            f"{path}: a store's file is not on this machine (a worker elsewhere needs the "
            "store's folder on a shared file system) or the store was closed"
        ) from None
    if values.size != n_values:
        raise OSError(f"{path}: {values.size} values at byte {offset}, {n_values} expected")
    return values.astype(np.float64, copy=False).reshape(count, n_columns)


class StoredArray:
    """Rows ``[first, first + length)`` of a file of float64 rows of ``n_columns`` values, as a
    read-only 2-D array that reads what an index needs (any numpy index; the result is a new
    numpy array, as numpy's own indexing of the same array would give).

    ``scale`` (per column) multiplies the rows read and ``shift`` (values added to the columns
    ``shift_columns``, after the scaling) moves them: an affine image of the stored rows, as
    :meth:`TrajectoryStore.with_images` makes.
    """

    __slots__ = ("first", "length", "n_columns", "path", "scale", "shift", "shift_columns")
    ndim = 2
    dtype = np.dtype(np.float64)

    def __init__(
        self,
        path: Path,
        first: int,
        length: int,
        n_columns: int,
        scale: np.ndarray | None = None,
        shift_columns: tuple[int, ...] = (),
        shift: np.ndarray | None = None,
    ) -> None:
        self.path, self.first, self.length = path, int(first), int(length)
        self.n_columns = int(n_columns)
        self.scale, self.shift_columns, self.shift = scale, tuple(shift_columns), shift

    @property
    def shape(self) -> tuple[int, int]:
        return (self.length, self.n_columns)

    @property
    def size(self) -> int:
        return self.length * self.n_columns

    def __len__(self) -> int:
        return self.length

    def __repr__(self) -> str:
        return f"StoredArray(shape={self.shape}, file={self.path.name}, first row {self.first})"

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` (``0 <= start <= stop <= len``) as a new float64 array."""
        if not 0 <= start <= stop <= self.length:
            raise IndexError(f"rows [{start}, {stop}) outside a stored array of {self.length}")
        out = read_rows(self.path, self.first + start, stop - start, self.n_columns)
        if self.scale is not None:
            out = out * self.scale
        for j, col in enumerate(self.shift_columns):
            out[:, col] += self.shift[j]
        return out

    def _row(self, key: Any) -> int:
        i = int(key) + self.length if int(key) < 0 else int(key)
        if not 0 <= i < self.length:
            raise IndexError(f"row {int(key)} outside a stored array of {self.length} rows")
        return i

    def __getitem__(self, key: Any) -> np.ndarray:
        first, rest = (key[0], key[1:]) if isinstance(key, tuple) and key else (key, ())
        if isinstance(first, (int, np.integer)) and not isinstance(first, bool):
            i = self._row(first)
            out = self.rows(i, i + 1)[0]
            return out[rest] if rest else out
        if isinstance(first, slice):
            start, stop, step = first.indices(self.length)
            picked = range(start, stop, step)
            if not picked:
                out = np.empty((0, self.n_columns))
            elif step == 1:
                out = self.rows(start, stop)
            else:  # the rows spanned read once, then every step-th one taken
                lo, hi = min(picked[0], picked[-1]), max(picked[0], picked[-1]) + 1
                out = self.rows(lo, hi)[np.asarray(picked) - lo]
            return out[(slice(None), *rest)] if rest else out
        index = np.asarray(first) if isinstance(first, (list, np.ndarray)) else None
        if index is not None and index.dtype.kind in "iu" and index.size:
            rows = np.where(index < 0, index + self.length, index)
            if rows.min() < 0 or rows.max() >= self.length:
                raise IndexError(f"index {first!r} outside a stored array of {self.length} rows")
            lo, hi = int(rows.min()), int(rows.max()) + 1
            return self.rows(lo, hi)[(rows - lo, *rest)]
        return self.rows(0, self.length)[key]  # a mask, Ellipsis, None: numpy on every row

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self.rows(0, self.length)
        return out if dtype is None else out.astype(dtype, copy=False)

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.rows(0, self.length))


class StoredTrajectory(TrajectoryShape):
    """One rollout of a :class:`TrajectoryStore`: ``states`` (T+1, n) and ``inputs`` (T, r) as
    :class:`StoredArray` views and ``dt`` [s]. Unpacks as ``states, inputs, dt``."""

    __slots__ = ("dt", "inputs", "states")

    def __init__(self, states: StoredArray, inputs: StoredArray, dt: float) -> None:
        self.states, self.inputs, self.dt = states, inputs, float(dt)

    def __len__(self) -> int:
        return self.n_steps + 1

    def __iter__(self) -> Iterator[Any]:
        return iter((self.states, self.inputs, self.dt))

    def __repr__(self) -> str:
        return (
            f"StoredTrajectory(n_steps={self.n_steps}, n_states={self.n_states}, "
            f"n_inputs={self.n_inputs}, dt={self.dt})"
        )


Index = tuple[np.ndarray, np.ndarray, np.ndarray]


class TrajectoryStore(Sequence):
    """Rollouts in two files of float64 rows (module doc); a read-only sequence of
    :class:`StoredTrajectory`. Made by :class:`StoreWriter`.

    Attributes
    ----------
    folder : Path
        Where the files are (``states_path``, ``inputs_path``).
    n_states, n_inputs : int
        ``n`` and ``r`` of every rollout.
    dt : float
        Sampling period [s].
    first_state, first_input, n_steps : ndarray of int, shape (E,)
        Each rollout's first row in the states and inputs files, and its number of steps.
    image : ndarray of bool, shape (E,)
        The rollouts that are affine images (:meth:`with_images`).
    """

    def __init__(
        self,
        folder: Path,
        n_states: int,
        n_inputs: int,
        dt: float,
        index: Index,
        images: dict[str, Any] | None = None,
        owner: Any = None,
    ) -> None:
        self.folder = Path(folder)
        self.states_path, self.inputs_path = self.folder / STATES_FILE, self.folder / INPUTS_FILE
        self.n_states, self.n_inputs, self.dt = int(n_states), int(n_inputs), float(dt)
        first_state, first_input, n_steps = (np.asarray(a, dtype=np.int64) for a in index)
        self.first_state, self.first_input, self.n_steps = first_state, first_input, n_steps
        self._images = images  # image flags, scales, shift columns and shifts (with_images)
        self.image = np.zeros(n_steps.size, bool) if images is None else images["image"]
        self._owner = owner  # the temporary folder (a TemporaryDirectory) of a temporary store

    @property
    def total_steps(self) -> int:
        """Snapshot pairs of all rollouts."""
        return int(self.n_steps.sum())

    def __len__(self) -> int:
        return int(self.n_steps.size)

    def __repr__(self) -> str:
        return (
            f"TrajectoryStore({len(self)} rollouts, {self.total_steps} steps, n={self.n_states}, "
            f"r={self.n_inputs}, dt={self.dt}, folder {self.folder})"
        )

    def __getitem__(self, key: Any) -> Any:
        if isinstance(key, slice):
            return self.select(np.arange(len(self))[key])
        if not isinstance(key, (int, np.integer)):
            raise TypeError(f"a store is indexed by an int or a slice, got {type(key).__name__}")
        i = int(key) + len(self) if int(key) < 0 else int(key)
        if not 0 <= i < len(self):
            raise IndexError(f"rollout {int(key)} of a store of {len(self)}")
        n = int(self.n_steps[i])
        scale_x = scale_u = shift = None
        columns: tuple[int, ...] = ()
        if self.image[i]:
            im = self._images
            scale_x, scale_u, columns, shift = (
                im["scale_x"],
                im["scale_u"],
                im["columns"],
                im["shift"][i],
            )
        states = StoredArray(
            self.states_path, self.first_state[i], n + 1, self.n_states, scale_x, columns, shift
        )
        inputs = StoredArray(self.inputs_path, self.first_input[i], n, self.n_inputs, scale_u)
        return StoredTrajectory(states, inputs, self.dt)

    def __iter__(self) -> Iterator[StoredTrajectory]:
        return (self[i] for i in range(len(self)))

    def _view(self, index: Index, images: dict[str, Any] | None) -> TrajectoryStore:
        return TrajectoryStore(
            self.folder, self.n_states, self.n_inputs, self.dt, index, images, self._owner
        )

    def select(self, rollouts: Sequence[int] | np.ndarray) -> TrajectoryStore:
        """The store of the rollouts ``rollouts`` (positions, in that order; negative ones
        count from the end)."""
        idx = np.asarray(rollouts, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise IndexError(f"rollouts {idx.tolist()[:5]}... outside a store of {len(self)}")
        images = None
        if self._images is not None:
            images = {**self._images, "image": self.image[idx], "shift": self._images["shift"][idx]}
        index = (self.first_state[idx], self.first_input[idx], self.n_steps[idx])
        return self._view(index, images)

    def windows(self, ranges: Any) -> TrajectoryStore:
        """The store of sample ranges of its rollouts: rows ``(rollout, a, b)`` give the pairs
        ``a .. b - 1`` of that rollout (states ``a .. b``, inputs ``a .. b - 1``), ``b > a``.

        Raises
        ------
        ValueError
            For a range outside its rollout or without a pair; for a store with images.
        """
        if self._images is not None:
            raise ValueError("windows of a store with images: take the windows first")
        r = np.asarray(ranges, dtype=np.int64).reshape(-1, 3)
        e, a, b = r[:, 0], r[:, 1], r[:, 2]
        bad = (e < 0) | (e >= len(self)) | (a < 0) | (b <= a)
        bad[~bad] = b[~bad] > self.n_steps[e[~bad]]
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"window {r[k].tolist()} is not a range of pairs of its rollout")
        index = (self.first_state[e] + a, self.first_input[e] + a, b - a)
        return self._view(index, None)

    def with_images(
        self,
        state_scale: Any,
        input_scale: Any,
        shift_columns: Sequence[int] = (),
        shifts: Any = None,
    ) -> TrajectoryStore:
        """The rollouts followed by their images ``x * state_scale`` (then ``shifts[i]`` added to
        the columns ``shift_columns`` of rollout ``i``'s image), inputs ``u * input_scale``.

        Raises
        ------
        ValueError
            On scales or shifts of the wrong shape, or a store that has images already.
        """
        if self._images is not None:
            raise ValueError("this store has images already")
        sx = np.asarray(state_scale, dtype=float).reshape(-1)
        su = np.asarray(input_scale, dtype=float).reshape(-1)
        cols = tuple(int(c) for c in shift_columns)
        sh = np.zeros((len(self), len(cols))) if shifts is None else np.asarray(shifts, float)
        if (
            sx.size != self.n_states
            or su.size != self.n_inputs
            or sh.shape != (len(self), len(cols))
            or any(not 0 <= c < self.n_states for c in cols)
        ):
            raise ValueError(
                f"images of a store of {len(self)} rollouts, n={self.n_states}, r={self.n_inputs} "
                f"need scales ({self.n_states},), ({self.n_inputs},), state columns and shifts "
                f"({len(self)}, {len(cols)}); got {sx.shape}, {su.shape}, {cols}, {sh.shape}"
            )
        twice = (np.concatenate([a, a]) for a in (self.first_state, self.first_input, self.n_steps))
        images = {
            "image": np.repeat([False, True], len(self)),
            "scale_x": sx,
            "scale_u": su,
            "columns": cols,
            "shift": np.concatenate([np.zeros_like(sh), sh]),
        }
        return self._view(tuple(twice), images)

    def load(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Every rollout as ``(states, inputs, dt)`` numpy arrays (all held in memory)."""
        return [(np.asarray(t.states), np.asarray(t.inputs), t.dt) for t in self]

    def close(self) -> None:
        """Remove the folder of a temporary store (every view of it then fails to read); a
        store in a folder of the caller's is left as it is."""
        if self._owner is not None:
            self._owner.cleanup()

    def __enter__(self) -> TrajectoryStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_owner"] = None  # a copy elsewhere reads the files; it never removes them
        return state


class StoreWriter:
    """Appends checked rollouts to the files of a new :class:`TrajectoryStore` in ``folder``
    (which must not hold a store yet).

    Use as a context manager, or call :meth:`close`; :meth:`store` gives the store of what was
    written so far. The rows are written as they come: the writer holds the index only.
    """

    def __init__(
        self, folder: Path | str, n_states: int, n_inputs: int, dt: float, owner: Any = None
    ) -> None:
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        if int(n_states) < 1 or int(n_inputs) < 1:
            raise ValueError(f"need n_states and n_inputs >= 1, got {n_states}, {n_inputs}")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.n_states, self.n_inputs, self.dt, self._owner = int(n_states), int(n_inputs), dt, owner
        self._files = [(self.folder / name).open("xb") for name in (STATES_FILE, INPUTS_FILE)]
        self._index: list[tuple[int, int, int]] = []
        self._rows = [0, 0]

    @classmethod
    def temporary(
        cls, n_states: int, n_inputs: int, dt: float, prefix: str = "koopman-store-"
    ) -> StoreWriter:
        """A writer in a new temporary folder (``tempfile``'s, so ``TMPDIR`` chooses where),
        removed when the writer's ``with`` block raises or when its store is closed."""
        folder = tempfile.TemporaryDirectory(prefix=prefix)
        try:
            return cls(folder.name, n_states, n_inputs, dt, owner=folder)
        except BaseException:
            folder.cleanup()
            raise

    def __len__(self) -> int:
        return len(self._index)

    def append(self, states: Any, inputs: Any) -> None:
        """Write one rollout: ``states`` (T+1, n) and ``inputs`` (T, r), finite, ``T >= 1``.

        Raises
        ------
        ValueError
            On a wrong shape or a non-finite value, naming the rollout (its position) and the
            row.
        """
        where = f"rollout {len(self._index)}"
        x = np.asarray(states, dtype=np.float64)
        u = np.asarray(inputs, dtype=np.float64)
        x = x[:, None] if x.ndim == 1 else x
        u = u[:, None] if u.ndim == 1 else u
        if x.ndim != 2 or x.shape[1] != self.n_states or x.shape[0] < 2:
            raise ValueError(
                f"{where}: states must have shape (T+1 >= 2, {self.n_states}), got {x.shape}"
            )
        if u.shape != (x.shape[0] - 1, self.n_inputs):
            raise ValueError(
                f"{where}: inputs must have shape ({x.shape[0] - 1}, {self.n_inputs}) for "
                f"{x.shape[0]} states, got {u.shape}"
            )
        for name, a in (("states", x), ("inputs", u)):
            bad = ~np.isfinite(a)
            if bad.any():
                k, j = (int(v) for v in np.argwhere(bad)[0])
                raise ValueError(
                    f"{where}: non-finite {name} {float(a[k, j])} at row {k}, column {j}"
                )
        self._index.append((self._rows[0], self._rows[1], u.shape[0]))
        for i, a in enumerate((x, u)):
            self._files[i].write(np.ascontiguousarray(a, dtype=FILE_DTYPE).data)
            self._rows[i] += a.shape[0]

    def store(self) -> TrajectoryStore:
        """The store of the rollouts written so far (buffered writes flushed)."""
        for f in self._files:
            if not f.closed:
                f.flush()
        index = np.array(self._index, dtype=np.int64).reshape(-1, 3)
        return TrajectoryStore(
            self.folder, self.n_states, self.n_inputs, self.dt, tuple(index.T), None, self._owner
        )

    def close(self) -> None:
        """Close the files (the store stays readable)."""
        for f in self._files:
            f.close()

    def remove(self) -> None:
        """Close the files and, for a temporary writer, remove its folder (the store of what
        was written is gone); a folder of the caller's is left as it is."""
        self.close()
        if self._owner is not None:
            self._owner.cleanup()

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is not None:
            self.remove()
        else:
            self.close()


def trajectory_set(data: Any) -> TrajectoryStore | list[Any]:
    """``data`` as a fit reads it: a :class:`TrajectoryStore` as it is (its rollouts were checked
    when written), anything else through :func:`koopman_models.data.as_trajectories`."""
    if isinstance(data, TrajectoryStore):
        if len(data) == 0:
            raise ValueError("no trajectories given (an empty store)")
        return data
    return as_trajectories(data)


def states_range(trajectories: Iterable[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Per-state min and max over every state of ``trajectories`` (numpy-backed or stored: one
    rollout read at a time), shape (n,) each; the same numbers as over their concatenation."""
    lo = hi = None
    for t in trajectories:
        x = np.asarray(t.states)
        t_lo, t_hi = x.min(axis=0), x.max(axis=0)
        lo = t_lo if lo is None else np.minimum(lo, t_lo)
        hi = t_hi if hi is None else np.maximum(hi, t_hi)
    if lo is None or hi is None:
        raise ValueError("no trajectories to take the state range of")
    return lo, hi
