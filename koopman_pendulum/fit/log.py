"""Reading a rig's log: CSV or Parquet columns as float arrays, with errors that name the row.

A log has one row per sample and a header of column names. :func:`read_columns` returns the
requested columns as float64 arrays (the episode column as text) and a :class:`RowNames` that
turns a sample index back into the row as the user sees it in the file: ``line 7`` of a CSV
(the header is line 1), ``row 6`` of a Parquet table (data rows counted from 1). Every problem is
a :class:`LogError` (a ``ValueError``) with a one-line message.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["LogError", "RowNames", "parse_numbers", "read_columns"]

#: File suffixes read as Parquet (anything else is read as CSV).
PARQUET_SUFFIXES = (".parquet", ".pq")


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


def _missing(wanted: list[str], found: list[str], path: Path) -> None:
    missing = [c for c in wanted if c not in found]
    if missing:
        raise LogError(
            f"{path}: no column {', '.join(map(repr, missing))}; the columns are "
            f"{', '.join(map(repr, found))}"
        )


def _read_csv(path: Path, wanted: list[str]) -> tuple[dict[str, np.ndarray], RowNames]:
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise LogError(f"{path}: the file is empty")
            header = [h.strip() for h in header]
            _missing(wanted, header, path)
            rows, lines = [], []
            for row in reader:
                if not row or all(not c.strip() for c in row):
                    continue  # blank line
                if len(row) != len(header):
                    raise LogError(
                        f"{path}: line {reader.line_num} has {len(row)} cells, the header "
                        f"has {len(header)}"
                    )
                rows.append(row)
                lines.append(reader.line_num)
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not a UTF-8 text (CSV) file ({exc.reason})") from None
    except csv.Error as exc:
        raise LogError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise LogError(f"{path}: the log has a header but no rows")
    table = np.array(rows, dtype=str)
    columns = {name: table[:, header.index(name)] for name in wanted}
    return columns, RowNames(np.asarray(lines), "line")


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


def read_columns(path: Path, wanted: list[str]) -> tuple[dict[str, np.ndarray], RowNames]:
    """The ``wanted`` columns of the log at ``path`` (raw cells) and the rows' names.

    Raises
    ------
    LogError
        If the file does not exist or cannot be read, or a column is missing (the message lists
        the columns found).
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if path.suffix.lower() in PARQUET_SUFFIXES:
        return _read_parquet(path, wanted)
    return _read_csv(path, wanted)
