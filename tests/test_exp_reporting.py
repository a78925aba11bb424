"""The experiments' reporting layer: one JSON rule for non-finite numbers, CSV, markdown, atomic."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from koopman_pendulum.reporting import (
    atomic_path,
    markdown_table,
    to_jsonable,
    write_csv,
    write_json,
    write_summary,
    write_text,
)


def test_non_finite_numbers_become_null_everywhere():
    data = {
        "inf": math.inf,
        "ninf": -np.inf,
        "nan": np.float32("nan"),
        "nested": [(1.5, np.inf)],
        "array": np.array([1.0, np.nan]),
    }
    assert to_jsonable(data) == {
        "inf": None,
        "ninf": None,
        "nan": None,
        "nested": [[1.5, None]],
        "array": [1.0, None],
    }


def test_numpy_scalars_keys_and_complex_become_plain_json():
    out = to_jsonable({1: np.int64(3), "b": np.bool_(True), "c": 1 + 2j, "s": "x", "n": None})
    assert out == {"1": 3, "b": True, "c": [1.0, 2.0], "s": "x", "n": None}
    assert type(out["1"]) is int and type(out["b"]) is bool
    json.dumps(out, allow_nan=False)  # standard JSON


def test_write_json_is_standard_json(tmp_path):
    path = write_json(tmp_path / "r.json", {"e": math.inf, "ok": 0.25}, indent=2)
    text = path.read_text(encoding="utf-8")
    assert json.loads(text) == {"e": None, "ok": 0.25}
    assert "Infinity" not in text and '"inf"' not in text


def test_write_csv_matches_the_csv_module_byte_for_byte(tmp_path):
    columns = ("a", "b", "c")
    rows = [{"a": "1", "b": "x,y", "c": "inf"}, {"a": "2"}]
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=list(columns))
    writer.writeheader()
    writer.writerows(rows)
    path = write_csv(tmp_path / "t.csv", columns, rows)
    assert path.read_bytes() == buf.getvalue().encode("utf-8")
    assert path.read_bytes().count(b"\r\n") == 3  # csv's line terminator kept
    write_csv(tmp_path / "s.csv", columns, [["1", "x,y", "inf"], ["2", "", ""]])
    assert (tmp_path / "s.csv").read_bytes() == path.read_bytes()


def test_write_csv_refuses_unknown_keys(tmp_path):
    with pytest.raises(ValueError, match="not columns"):
        write_csv(tmp_path / "t.csv", ("a",), [{"a": 1, "zz": 2}])
    assert not (tmp_path / "t.csv").exists()


def test_write_summary_writes_summary_md_and_prints_it(tmp_path, capsys):
    table = "| a | b |\n|---|---|\n| 1 | 2 |"
    path = write_summary(tmp_path / "run", table)
    assert path == tmp_path / "run" / "summary.md"
    assert path.read_text(encoding="utf-8") == table
    assert capsys.readouterr().out == "\n" + table + "\n"


def test_markdown_table_escapes_pipes():
    table = markdown_table(["a|b", "c"], [[1, "x|y"]])
    assert table.splitlines() == ["| a\\|b | c |", "| --- | --- |", "| 1 | x\\|y |"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = write_text(tmp_path / "out.md", "old\n")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("half", encoding="utf-8")
            raise RuntimeError("interrupted")
    assert path.read_text(encoding="utf-8") == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.md"]


def test_atomic_path_keeps_the_suffix_and_creates_the_folder(tmp_path):
    target = tmp_path / "sub" / "model.npz"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".npz" and tmp != target
        np.savez(tmp, a=np.arange(3))
    assert np.load(target)["a"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in target.parent.iterdir()) == ["model.npz"]


@pytest.mark.parametrize(
    ("value", "library", "reproduction"),
    [
        (None, "", ""),
        (1 / 3, "0.333333", "0.3333"),
        (np.float64(2.0e-7), "2e-07", "2e-07"),
        ([0.5, 1 / 3], "0.5;0.333333", "0.5;0.3333"),
        ((2, "clip"), "2;clip", "2;clip"),
        (np.True_, "True", "True"),
        ({"b": 3.0, "a": 5.0}, "a=5.0;b=3.0", "{'b': 3.0, 'a': 5.0}"),
    ],
)
def test_table_cells_of_the_library_and_of_the_reproduction(value, library, reproduction):
    from koopman_models.selection.result import format_cell
    from koopman_pendulum.reproduce.formatting import csv_cell

    assert format_cell(value) == library
    assert csv_cell(value) == reproduction
