"""Reading a rig's log: CSV or Parquet columns as float arrays, with errors that name the row.

A log has one row per sample and a header of column names. :func:`read_columns` returns the
requested columns as float64 arrays (the episode column as text) and a :class:`RowNames` that
turns a sample index back into the row as the user sees it in the file: ``line 7`` of a CSV
(the header is line 1), ``row 6`` of a Parquet table (data rows counted from 1). Every problem is
a :class:`LogError` (a ``ValueError``) with a one-line message.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

__all__ = ["LogError", "RowNames", "parse_numbers", "read_columns"]

#: File suffixes read as Parquet (anything else is read as CSV).
PARQUET_SUFFIXES = (".parquet", ".pq")
#: Longest cell of a CSV: a float64 needs at most 24 characters, the rest is room for padding
#: and an episode label; a longer cell (or a line of such cells) is refused while streaming.
MAX_CELL_CHARS = 256
#: Longest header line (a header of some thousand column names).
MAX_HEADER_CHARS = 1 << 20
#: Data rows held as text at a time before their columns are converted to float64: about
#: 100 bytes of text per cell, so some tens of MB for a few columns.
CHUNK_ROWS = 65_536
#: Delimiters a header is tried with when a column is missing, to name the one it seems to use.
CSV_OTHER_DELIMITERS = (";", "\t", "|", " ")


class LogError(ValueError):
    """A log that cannot be fitted; the message is one line for the user."""


@dataclass(frozen=True)
class RowNames:
    """Names of samples as rows of the file: ``line N`` (CSV) or ``row N`` (Parquet)."""

    #: file line (CSV) or 1-based data row (Parquet) of each sample
    numbers: np.ndarray
    word: str

    def __call__(self, index: int) -> str:
        return f"{self.word} {int(self.numbers[index])}"


def parse_numbers(cells: np.ndarray, column: str, rows: RowNames, *, finite: bool = True):
    """``cells`` (text or numbers) as float64; a non-numeric, empty or NaN cell is a LogError."""
    try:
        values = np.asarray(cells).astype(np.float64)
    except (TypeError, ValueError):
        for i, cell in enumerate(cells):  # only on the error path: find the first bad cell
            try:
                float(cell)
            except (TypeError, ValueError):
                shown = "an empty cell" if str(cell).strip() == "" else f"{str(cell)[:40]!r}"
                raise LogError(f"{rows(i)}, column {column!r}: {shown} is not a number") from None
        raise LogError(f"column {column!r} is not numeric") from None
    if finite:
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise LogError(
                f"{rows(i)}, column {column!r}: {values[i]} is not a finite number "
                f"({bad.size} such cells in that column)"
            )
    return values


def _positions(header: list[str], wanted: list[str], path: Path) -> dict[str, int]:
    """Position of every wanted column in ``header``; a column named twice is refused (which
    of the two is meant cannot be guessed), naming both positions (counted from 1)."""
    for name in dict.fromkeys(wanted):
        where = [i + 1 for i, h in enumerate(header) if h == name]
        if len(where) > 1:
            raise LogError(
                f"{path}: column {name!r} appears {len(where)} times in the header, at "
                f"positions {' and '.join(map(str, where))} (counted from 1); rename one"
            )
    return {name: header.index(name) for name in wanted if name in header}


def _delimiter_hint(raw_header: str, wanted: list[str]) -> str:
    """``'; the header appears to use ';' as its delimiter ...'`` when another delimiter splits
    the header into more of the wanted names than the comma does (else ``''``)."""
    found = {h.strip() for h in raw_header.split(",")}
    best, best_hits = None, sum(name in found for name in wanted)
    for delimiter in CSV_OTHER_DELIMITERS:
        hits = sum(name in {h.strip() for h in raw_header.split(delimiter)} for name in wanted)
        if hits > best_hits:
            best, best_hits = delimiter, hits
    if best is None:
        return ""
    shown = {"\t": "a tab"}.get(best, repr(best))
    return f"; the header appears to use {shown} as its delimiter, this reader expects ','"


def _missing(wanted: list[str], found: list[str], path: Path, raw_header: str = "") -> None:
    missing = [c for c in wanted if c not in found]
    if missing:
        raise LogError(
            f"{path}: no column {', '.join(map(repr, missing))}; the columns are "
            f"{', '.join(map(repr, found))}" + _delimiter_hint(raw_header, wanted)
        )


def _bounded_lines(fh: TextIO, limit: int, path: Path, first_line: int) -> Iterator[str]:
    """The lines of ``fh``, each read with at most ``limit + 1`` characters in memory: a longer
    line is refused when its first ``limit + 1`` characters have been read."""
    number = first_line
    while True:
        line = fh.readline(limit + 1)
        if not line:
            return
        if len(line) > limit and line[-1] not in "\r\n":
            raise LogError(
                f"{path}: line {number} is longer than {limit} characters (at most "
                f"{MAX_CELL_CHARS} per cell); not a log of numbers"
            )
        number += 1
        yield line


class _ChunkedColumns:
    """The wanted columns of a CSV's data rows, converted to float64 every ``CHUNK_ROWS`` rows
    (so the text of at most one chunk is held); ``text`` columns stay strings."""

    def __init__(self, names: list[str], text: set[str]) -> None:
        self.names, self.text = names, text
        self.cells: dict[str, list[str]] = {n: [] for n in names}
        self.lines: list[int] = []
        self.parts: dict[str, list[np.ndarray]] = {n: [] for n in names}
        self.line_parts: list[np.ndarray] = []

    def add(self, cells: list[str], line: int) -> None:
        for name, cell in zip(self.names, cells, strict=True):
            self.cells[name].append(cell)
        self.lines.append(line)
        if len(self.lines) >= CHUNK_ROWS:
            self.flush()

    def flush(self) -> None:
        if not self.lines:
            return
        rows = RowNames(np.asarray(self.lines), "line")
        for name in self.names:
            cells = np.array(self.cells[name], dtype=str)
            if name not in self.text:
                cells = parse_numbers(cells, name, rows)
            self.parts[name].append(cells)
            self.cells[name] = []
        self.line_parts.append(rows.numbers)
        self.lines = []

    def result(self) -> tuple[dict[str, np.ndarray], RowNames]:
        self.flush()
        columns = {n: np.concatenate(self.parts[n]) for n in self.names}
        return columns, RowNames(np.concatenate(self.line_parts), "line")


def _read_header(fh: TextIO, path: Path, wanted: list[str]) -> tuple[list[str], dict[str, int]]:
    raw = next(_bounded_lines(fh, MAX_HEADER_CHARS, path, 1), None)
    if raw is None:
        raise LogError(f"{path}: the file is empty")
    header = [h.strip() for h in next(csv.reader([raw]), [])]
    positions = _positions(header, wanted, path)
    _missing(wanted, header, path, raw)
    return header, positions


def _read_csv(
    path: Path, wanted: list[str], text: set[str]
) -> tuple[dict[str, np.ndarray], RowNames]:
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            header, positions = _read_header(fh, path, wanted)
            limit = len(header) * (MAX_CELL_CHARS + 3) + 2  # cells, quotes, delimiters, newline
            reader = csv.reader(_bounded_lines(fh, limit, path, 2))
            chunks = _ChunkedColumns(list(positions), text)
            index = list(positions.values())
            for row in reader:
                line = reader.line_num + 1  # the header is line 1
                if not row or all(not c.strip() for c in row):
                    continue  # blank line
                if len(row) != len(header):
                    raise LogError(
                        f"{path}: line {line} has {len(row)} cells, the header has {len(header)}"
                    )
                long = [j for j in index if len(row[j]) > MAX_CELL_CHARS]
                if long:
                    raise LogError(
                        f"{path}: line {line}, column {header[long[0]]!r}: a cell of "
                        f"{len(row[long[0]])} characters (at most {MAX_CELL_CHARS})"
                    )
                chunks.add([row[j] for j in index], line)
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not a UTF-8 text (CSV) file ({exc.reason})") from None
    except csv.Error as exc:
        raise LogError(f"{path}: not a readable CSV file ({exc})") from None
    if not chunks.lines and not chunks.line_parts:
        raise LogError(f"{path}: the log has a header but no rows")
    return chunks.result()


def _read_parquet(path: Path, wanted: list[str]) -> tuple[dict[str, np.ndarray], RowNames]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise LogError(
            f"{path}: reading Parquet needs pyarrow, which is not installed; install the data "
            "extra: pip install 'koopman-pendulum[data]' (or pip install pyarrow)"
        ) from None
    try:
        schema = pq.read_schema(path)
        _positions(list(schema.names), wanted, path)
        _missing(wanted, list(schema.names), path)
        table = pq.read_table(path, columns=wanted)
    except LogError:
        raise
    except Exception as exc:  # pyarrow raises its own error types on a damaged file
        raise LogError(f"{path}: not a readable Parquet file ({exc})") from None
    rows = RowNames(np.arange(1, table.num_rows + 1), "row")
    if table.num_rows == 0:
        raise LogError(f"{path}: the log has no rows")
    columns = {}
    for name in wanted:
        col = table.column(name)
        if col.null_count:
            first = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise LogError(f"{rows(first)}, column {name!r}: an empty (null) cell")
        columns[name] = col.to_numpy(zero_copy_only=False)
    return columns, rows


def read_columns(
    path: Path, wanted: list[str], text: Iterable[str] = ()
) -> tuple[dict[str, np.ndarray], RowNames]:
    """The ``wanted`` columns of the log at ``path`` and the rows' names.

    A CSV is streamed: lines and cells longer than :data:`MAX_CELL_CHARS` allow are refused
    as soon as they are read, and every :data:`CHUNK_ROWS` rows the numeric columns are
    converted to float64 (a bad cell named by its line); the ``text`` columns (an episode
    label) stay strings. A Parquet file's columns are returned as stored (cells checked later
    by :func:`parse_numbers`).

    Raises
    ------
    LogError
        If the file does not exist or cannot be read, a column is missing (the message lists
        the columns found, and the delimiter the header seems to use) or named twice in the
        header, a line or cell is too long, or a numeric cell of a CSV is not a finite number.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if path.suffix.lower() in PARQUET_SUFFIXES:
        return _read_parquet(path, wanted)
    return _read_csv(path, wanted, set(text))
