"""Reading a log for ``koopman-pendulum fit``: units of the angles, ambiguous headers, oversized
lines refused while streaming, the delimiter named, and chunked reading with exact line numbers."""

from __future__ import annotations

import math
import time
import tracemalloc

import numpy as np
import pytest

from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.fit import log as fit_log
from koopman_pendulum.fit.config import DEFAULT
from koopman_pendulum.fit.log import LogError, read_columns
from koopman_pendulum.fit.stages import load_data
from tests import test_fit_log
from tests.test_fit_log import HEADER, fit_argv, write_csv

#: The 5 encoder-read excitation rollouts of the fit job's tests (a module-scoped fixture).
table = test_fit_log.table


def _load(argv):
    return load_data(build_parser().parse_args(argv), DEFAULT)


def _fails_with(argv, capsys, *parts):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, err
    return err


def test_angle_in_degrees_is_refused_as_radians_and_converted_with_angle_unit(
    tmp_path, table, capsys
):
    deg = table.copy()
    deg[:, 3] = np.degrees(table[:, 3])
    log = write_csv(tmp_path / "deg.csv", deg)
    _fails_with(fit_argv(log, tmp_path / "o"), capsys, "column 'theta'", "--angle-unit deg")
    assert not (tmp_path / "o").exists()
    rad = _load(fit_argv(write_csv(tmp_path / "rad.csv", table), "o"))
    conv = _load(fit_argv(log, "o", "--angle-unit", "deg"))
    for (xa, ua, _), (xb, ub, _) in zip(rad.train + rad.test, conv.train + conv.test, strict=True):
        np.testing.assert_allclose(xb, xa, atol=1e-6)  # %.10g text of degrees
        np.testing.assert_array_equal(ub, ua)
    units = conv.summary["column_units"]
    assert units["theta"] == "deg, converted to rad" and units["t"] == "s"
    assert set(units) == {"t", "ep", "x", "theta", "u"}


def test_angle_unit_and_counts_per_rev_must_agree(tmp_path, table, capsys):
    log = write_csv(tmp_path / "log.csv", table)
    argv = fit_argv(log, tmp_path / "o", "--angle-unit", "deg", "--counts-per-rev", "4096")
    _fails_with(argv, capsys, "--angle-unit counts and --counts-per-rev go together")
    _fails_with(fit_argv(log, tmp_path / "o", "--angle-unit", "counts"), capsys, "go together")


def test_an_angle_turning_more_than_twice_gives_a_warning(tmp_path, table):
    spun = table.copy()
    spun[:, 3] += 0.1 * np.tile(np.arange(150), 5)  # 15 rad per episode, 0.1 rad per sample
    data = _load(fit_argv(write_csv(tmp_path / "spun.csv", spun), "o"))
    (warning,) = data.summary["warnings"]
    assert "column 'theta' spans" in warning and "--angle-unit" in warning
    assert _load(fit_argv(write_csv(tmp_path / "rad.csv", table), "o")).summary["warnings"] == []


def test_a_column_named_twice_in_the_header_is_refused(tmp_path, table, capsys):
    rows = np.column_stack([table, table[:, 3]])
    log = write_csv(tmp_path / "log.csv", rows, header=HEADER + ",theta")
    _fails_with(
        fit_argv(log, tmp_path / "o"), capsys, "column 'theta' appears 2 times", "positions 4 and 6"
    )


def test_parquet_column_named_twice_is_refused(tmp_path, table):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    arrays = [pa.array(table[:, i]) for i in (0, 1, 2, 3, 4, 3)]
    pq.write_table(
        pa.Table.from_arrays(arrays, names=[*HEADER.split(","), "theta"]), tmp_path / "l.pq"
    )
    with pytest.raises(LogError, match="positions 4 and 6"):
        read_columns(tmp_path / "l.pq", ["t", "theta"])


def test_a_semicolon_header_names_its_delimiter(tmp_path, table, capsys):
    log = tmp_path / "log.csv"
    np.savetxt(log, table, delimiter=";", header=HEADER.replace(",", ";"), comments="")
    _fails_with(
        fit_argv(log, tmp_path / "o"),
        capsys,
        "no column 't'",
        "appears to use ';' as its delimiter",
    )


def test_an_oversized_line_is_refused_at_once_in_bounded_memory(tmp_path):
    log = tmp_path / "long.csv"
    with log.open("w") as fh:
        fh.write(HEADER + "\n0,0,0,0,0\n")
        fh.write("1" * 30_000_000)  # one 30 MB line without a newline
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(LogError, match="line 3 is longer than"):
        read_columns(log, HEADER.split(","), text=["ep"])
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 1_000_000, peak  # the line's first kilobytes only, not 30 MB
    assert elapsed < 1.0


def test_an_oversized_cell_names_its_line_and_column(tmp_path):
    log = tmp_path / "cell.csv"
    cells = ["0", "0", "0", "0", "0"]
    wide = ["0", "0", "0", "0", "0"]
    wide[3] = "7" * (fit_log.MAX_CELL_CHARS + 1)
    log.write_text("\n".join([HEADER, ",".join(cells), "\n".join([",".join(wide)])]) + "\n")
    with pytest.raises(LogError, match="line 3, column 'theta': a cell of 257 characters"):
        read_columns(log, HEADER.split(","), text=["ep"])


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 64 rows, so that the 750-row log has boundaries inside and at episode ends."""
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)


def test_chunked_reading_gives_the_same_columns_and_line_numbers(tmp_path, table, monkeypatch):
    log = tmp_path / "log.csv"
    lines = [HEADER] + [",".join(f"{v:.10g}" for v in row) for row in table]
    lines.insert(200, "")  # a blank line: the line numbers after it shift by one
    log.write_text("\n".join(lines) + "\n")
    whole, rows = read_columns(log, HEADER.split(","), text=["ep"])
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 150)  # boundaries at the episode ends
    at_ends, rows_ends = read_columns(log, HEADER.split(","), text=["ep"])
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)  # boundaries inside episodes
    inside, rows_inside = read_columns(log, HEADER.split(","), text=["ep"])
    for name in HEADER.split(","):
        np.testing.assert_array_equal(at_ends[name], whole[name])
        np.testing.assert_array_equal(inside[name], whole[name])
    np.testing.assert_array_equal(rows_inside.numbers, rows.numbers)
    np.testing.assert_array_equal(rows_ends.numbers, rows.numbers)
    assert rows(198) == "line 200" and rows(199) == "line 202"
    a = _load(fit_argv(log, "o"))
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 1 << 16)
    b = _load(fit_argv(log, "o"))
    for (xa, ua, _), (xb, ub, _) in zip(a.train + a.test, b.train + b.test, strict=True):
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(ua, ub)


def test_a_bad_row_in_a_late_chunk_has_its_true_line_number(tmp_path, table, small_chunks, capsys):
    lines = [HEADER] + [",".join(f"{v:.10g}" for v in row) for row in table]
    cells = lines[700].split(",")
    cells[2] = "oops"
    lines[700] = ",".join(cells)
    log = tmp_path / "log.csv"
    log.write_text("\n".join(lines) + "\n")
    _fails_with(fit_argv(log, tmp_path / "o"), capsys, "line 701, column 'x': 'oops'")
    assert math.isclose(700 / fit_log.CHUNK_ROWS, 10.9375)  # the 11th chunk
