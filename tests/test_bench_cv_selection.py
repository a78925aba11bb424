"""scripts/bench_cv_selection.py on a tiny problem: every rule scored, cached cells read back."""

from __future__ import annotations

import json

import pytest
from _scripts import load_script

pytestmark = pytest.mark.slow


def _script():
    return load_script("bench_cv_selection")


def test_every_selection_rule_is_scored_and_the_cell_is_cached(tmp_path, capsys):
    mod = _script()
    argv = ["--quick", "--seeds", "0", "--protocols", "upright", "--out", str(tmp_path)]
    assert mod.main(argv) == 0
    cell = json.loads((tmp_path / "upright_seed0.json").read_text())
    assert set(mod.METHODS) <= set(cell) and cell["folds"] == 4
    for m in mod.METHODS:
        assert cell[m]["test_mean_abs"] > 0 and isinstance(cell[m]["bounded_10x"], bool), m
    assert cell["cv_mean_rank"]["config"]["rank"] >= 0
    summary = (tmp_path / "summary.md").read_text()
    assert "| cv_mean | 1.000 [1.000, 1.000] | 0 | 0 | 1/1 |" in summary  # against itself
    capsys.readouterr()
    cell["cv_mean"]["test_mean_abs"] = 123.0  # a cached cell is read, not recomputed
    (tmp_path / "upright_seed0.json").write_text(json.dumps(cell))
    assert mod.main(argv) == 0
    assert "cv_mean 123" in capsys.readouterr().out
    del cell["split_mirror"]  # a cell cached before the method: only the method is added
    (tmp_path / "upright_seed0.json").write_text(json.dumps(cell))
    assert mod.main(argv) == 0
    again = json.loads((tmp_path / "upright_seed0.json").read_text())
    assert again["cv_mean"]["test_mean_abs"] == 123.0 and again["split_mirror"]["test_mean_abs"] > 0
    with pytest.raises(SystemExit) as exc:
        mod.main([*argv, "--folds", "1"])
    assert exc.value.code == 2
