"""``koopman-pendulum fit`` streams its log: CSV and Parquet read chunk by chunk (pyarrow's batch
reader), every chunk checked with the true row numbers, the same rollouts whatever the chunks."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.fit import log as fit_log
from koopman_pendulum.fit.config import DEFAULT
from koopman_pendulum.fit.log import LogError, iter_chunks
from koopman_pendulum.fit.stages import load_data
from tests import test_fit_log
from tests.test_fit_log import HEADER, fit_argv, write_csv

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

#: The 5 encoder-read excitation rollouts of 150 samples of the fit job's tests.
table = test_fit_log.table
#: Chunk sizes: the whole 750-row log, boundaries at the episode ends (150), inside episodes (64,
#: 7) and inside with a chunk shorter than an episode's tail (149).
CHUNKS = (1 << 16, 150, 149, 64, 7)


def _load(argv):
    return load_data(build_parser().parse_args(argv), DEFAULT)


def write_parquet(path, rows: np.ndarray, row_group_size: int = 100, mask=None):
    arrays = [pa.array(rows[:, i], mask=None if mask is None else mask[:, i]) for i in range(5)]
    pq.write_table(
        pa.Table.from_arrays(arrays, names=HEADER.split(",")), path, row_group_size=row_group_size
    )
    return path


def _pairs(data):
    """Every snapshot pair of every set, as arrays (train, validation, test in order)."""
    out = []
    for part in (data.train, data.validation, data.test):
        out.append(np.concatenate([np.column_stack([x[:-1], x[1:], u]) for x, u, _ in part]))
    return out


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_chunk_boundaries_give_the_same_snapshot_pairs(tmp_path, table, monkeypatch, suffix):
    # episodes interleaved in blocks of 50 rows, so that a chunk holds parts of several
    order = np.argsort(np.arange(750) % 150 // 50 * 1000 + np.arange(750) // 150, kind="stable")
    shuffled = table[order]
    if suffix == "csv":
        log, ordered_log = (
            write_csv(tmp_path / "log.csv", shuffled),
            write_csv(tmp_path / "o.csv", table),
        )
    else:
        log = write_parquet(tmp_path / "log.parquet", shuffled, row_group_size=97)
        ordered_log = write_parquet(tmp_path / "o.parquet", table)
    argv = fit_argv(log, tmp_path / "o", "--estimate-velocities")
    results = []
    for rows in CHUNKS:
        monkeypatch.setattr(fit_log, "CHUNK_ROWS", rows)
        n_chunks = sum(1 for _ in iter_chunks(log, HEADER.split(","), text=["ep"]))
        assert n_chunks == -(-750 // rows)
        results.append(_load(argv))
    reference = _pairs(results[0])
    assert reference[0].shape[1] == 4 + 4 + 1 and sum(p.shape[0] for p in reference) > 600
    for data in results[1:]:
        for got, want in zip(_pairs(data), reference, strict=True):
            np.testing.assert_array_equal(got, want)
        assert data.summary["snapshot_pairs"] == results[0].summary["snapshot_pairs"]
    # and the same pairs as the episode-ordered log: interleaving does not change an episode
    ordered = _load(fit_argv(ordered_log, "o", "--estimate-velocities"))
    for got, want in zip(_pairs(ordered), reference, strict=True):
        np.testing.assert_array_equal(got, want)


def test_csv_and_parquet_give_the_same_rollouts(tmp_path, table, monkeypatch):
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    csv_log = write_csv(tmp_path / "l.csv", table)
    as_text = np.loadtxt(csv_log, delimiter=",", skiprows=1)  # the CSV's %.10g values
    a = _load(fit_argv(csv_log, "o"))
    b = _load(fit_argv(write_parquet(tmp_path / "l.parquet", as_text), "o"))
    for got, want in zip(_pairs(b), _pairs(a), strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("problem", ["nan", "null"])
def test_a_bad_row_in_a_late_parquet_chunk_has_its_true_row_number(
    tmp_path, table, monkeypatch, capsys, problem
):
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    rows, mask = table.copy(), np.zeros(table.shape, dtype=bool)
    if problem == "nan":
        rows[700, 2] = np.nan  # data row 701: in the 11th chunk of 64, the 8th row group of 97
    else:
        mask[700, 2] = True
    log = write_parquet(tmp_path / "late.parquet", rows, row_group_size=97, mask=mask)
    assert main(fit_argv(log, tmp_path / "o")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "row 701, column 'x'" in err, err
    assert not (tmp_path / "o").exists()


def test_a_folder_of_parquet_files_is_one_log_with_rows_named_by_file(tmp_path, table, monkeypatch):
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):  # 250 rows per file, boundaries inside episodes
        write_parquet(folder / f"part-{k}.parquet", table[250 * k : 250 * (k + 1)])
    whole = _load(fit_argv(write_parquet(tmp_path / "l.parquet", table), "o"))
    split = _load(fit_argv(folder, "o"))
    for got, want in zip(_pairs(split), _pairs(whole), strict=True):
        np.testing.assert_array_equal(got, want)
    bad = table[250:500].copy()
    bad[10, 3] = np.inf
    write_parquet(folder / "part-1.parquet", bad)
    with pytest.raises(LogError, match=r"part-1\.parquet row 11, column 'theta'"):
        _load(fit_argv(folder, "o"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LogError, match="a folder without Parquet files"):
        _load(fit_argv(empty, "o"))
