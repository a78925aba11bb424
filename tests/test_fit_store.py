"""``koopman-pendulum fit`` on a long log: readings and rollouts in temporary files (a store), the
same checks, rollouts and selected model as the log held in memory, the files removed after."""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile

import numpy as np
import pytest

from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.fit import job
from koopman_pendulum.fit import log as fit_log
from koopman_pendulum.fit.config import DEFAULT
from koopman_pendulum.fit.episodes import SpilledSteps
from koopman_pendulum.fit.log import LogError
from koopman_pendulum.fit.stages import load_data, select_model
from tests import test_fit_log
from tests.test_fit_log import fit_argv, write_csv

#: The 5 encoder-read excitation rollouts of 150 samples of the fit job's tests.
table = test_fit_log.table
#: Every log in a store (``store_above_rows=0``).
STORED = dataclasses.replace(DEFAULT, store_above_rows=0)


@pytest.fixture
def scratch_dir(tmp_path, monkeypatch):
    """tempfile's folder for the test: what the job leaves there is seen."""
    folder = tmp_path / "scratch"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _pairs(data):
    out = []
    for part in (data.train, data.validation, data.test):
        arrays = part.load() if hasattr(part, "load") else part
        out.append(np.concatenate([np.column_stack([x[:-1], x[1:], u]) for x, u, _ in arrays]))
    return out


def _fit(argv, cfg):
    """The data's summary, whether they were stored, their pairs, the model, sweep and test."""
    args = build_parser().parse_args(argv)
    with contextlib.ExitStack() as scratch:
        data = load_data(args, cfg, scratch)
        stored, pairs = data.stored, _pairs(data)
        model, result, test = select_model(data, args, cfg)
        return data.summary, stored, pairs, model, result, test


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("extra", [[], ["--mirror"]], ids=["plain", "mirror"])
def test_the_store_selects_the_model_of_the_in_memory_blocked_fit(
    tmp_path, table, scratch_dir, extra
):
    log = write_csv(tmp_path / "log.csv", table)
    argv = fit_argv(log, tmp_path / "o", "--p", "2,3", "--fit-mode", "blocked", *extra)
    mem, mem_stored, mem_pairs, m_mem, r_mem, t_mem = _fit(argv, DEFAULT)
    sto, sto_stored, sto_pairs, m_sto, r_sto, t_sto = _fit(argv, STORED)
    assert not mem_stored and sto_stored
    assert sto["held"].startswith("temporary store")
    assert mem["fit"]["mode"] == sto["fit"]["mode"] == "blocked"
    for got, want in zip(sto_pairs, mem_pairs, strict=True):
        np.testing.assert_array_equal(got, want)
    assert r_sto.best_row["id"] == r_mem.best_row["id"]
    for a, b in zip(r_sto.table, r_mem.table, strict=True):
        assert (a["status"], a["val_mean_abs"]) == (b["status"], b["val_mean_abs"])
    for name in ("A_", "B_", "C_"):
        assert _rel(getattr(m_sto, name), getattr(m_mem, name)) <= 1e-10, name
    assert t_sto["mean_abs"] == pytest.approx(t_mem["mean_abs"], rel=1e-12)
    assert t_sto["max_abs"] == pytest.approx(t_mem["max_abs"], rel=1e-12)
    assert list(scratch_dir.iterdir()) == []  # the job's ExitStack removed the files


@pytest.mark.parametrize("chunk_rows", [1 << 16, 64, 7])
def test_spilled_episodes_give_the_rollouts_held_in_memory(
    tmp_path, table, monkeypatch, scratch_dir, chunk_rows
):
    # episodes interleaved in blocks of 50 rows; a spill after 200 rows: some pieces held
    # first, then moved to the files
    order = np.argsort(np.arange(750) % 150 // 50 * 1000 + np.arange(750) // 150, kind="stable")
    log = write_csv(tmp_path / "log.csv", table[order])
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", chunk_rows)
    args = build_parser().parse_args(fit_argv(log, tmp_path / "o"))
    held = load_data(args, DEFAULT)
    with contextlib.ExitStack() as scratch:
        spilled = load_data(args, dataclasses.replace(DEFAULT, store_above_rows=200), scratch)
        assert spilled.stored
        assert len(list(scratch_dir.iterdir())) == 1  # the readings' files are gone already
        for got, want in zip(_pairs(spilled), _pairs(held), strict=True):
            np.testing.assert_array_equal(got, want)
        assert spilled.summary["dt"] == held.summary["dt"]
        keys = ("rows", "episodes", "rollouts", "snapshot_pairs", "warnings", "split")
        assert {k: spilled.summary[k] for k in keys} == {k: held.summary[k] for k in keys}
    assert list(scratch_dir.iterdir()) == []


def test_a_log_without_episodes_is_cut_at_its_gaps_in_the_store(
    tmp_path, table, monkeypatch, scratch_dir
):
    rows = table.copy()
    rows[:, 0] += rows[:, 1] * 2.0  # the episodes one after the other, 0.5 s apart: gaps
    log = write_csv(tmp_path / "log.csv", rows)
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    argv = [a for a in fit_argv(log, tmp_path / "o") if a not in ("--episode", "ep")]
    args = build_parser().parse_args(argv)
    held = load_data(args, DEFAULT)
    with contextlib.ExitStack() as scratch:
        spilled = load_data(args, STORED, scratch)
        assert spilled.stored and spilled.summary["episodes"] == 1
        assert spilled.summary["time_gaps_split"] == held.summary["time_gaps_split"] == 4
        for got, want in zip(_pairs(spilled), _pairs(held), strict=True):
            np.testing.assert_array_equal(got, want)


def _late_problem(table, kind):
    rows = table.copy()
    if kind == "time":
        rows[700, 0] = rows[699, 0]  # data row 701 (line 702): time not after the previous
    elif kind == "angle":
        rows[640:, 3] = np.degrees(rows[640:, 3])  # the last episode in degrees
    elif kind == "gap":
        rows[710:750, 0] += 0.0031  # a step of 1.31 dt at line 712: off dt, not a gap
    return rows


@pytest.mark.parametrize(
    "kind, message",
    [
        ("time", r"line 702: time .* is not after the previous sample's .* \(line 701\)"),
        ("gap", r"line 712: the time step from line 711 is 0\.0131 s"),
        (
            "angle",
            r"column 'theta' changes by .* rad \(--angle-unit rad\) from line 641 to line 642",
        ),
    ],
)
def test_a_late_problem_names_its_line_with_the_store(
    tmp_path, table, monkeypatch, scratch_dir, kind, message
):
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    log = write_csv(tmp_path / "late.csv", _late_problem(table, kind))
    args = build_parser().parse_args(fit_argv(log, tmp_path / "o"))
    for cfg in (DEFAULT, STORED):  # the same message, held in memory or in files
        with pytest.raises(LogError, match=message), contextlib.ExitStack() as scratch:
            load_data(args, cfg, scratch)
    assert list(scratch_dir.iterdir()) == []


def test_the_command_leaves_no_files_after_success_error_or_interrupt(
    tmp_path, table, monkeypatch, capsys, scratch_dir
):
    import json

    from koopman_pendulum.fit import stages

    monkeypatch.setattr(job, "DEFAULT", STORED)
    monkeypatch.setattr(fit_log, "CHUNK_ROWS", 64)
    log = write_csv(tmp_path / "log.csv", table)
    for mode, held in [("blocked", "temporary store"), ("auto", "in memory (read from")]:
        # auto: the small log is fitted in memory, its sets read from the store first
        assert main(fit_argv(log, tmp_path / mode, "--fit-mode", mode)) == 0
        info = json.loads((tmp_path / mode / "fit.json").read_text())
        assert info["data"]["held"].startswith(held)
        assert list(scratch_dir.iterdir()) == []

    bad = table.copy()
    bad[700, 2] = np.nan  # data row 701, in the 11th chunk of 64
    assert main(fit_argv(write_csv(tmp_path / "bad.csv", bad), tmp_path / "bad")) == 2
    err = capsys.readouterr().err.strip()
    assert "line 702, column 'x'" in err and len(err.splitlines()) == 1, err
    assert list(scratch_dir.iterdir()) == []

    seen = []

    def interrupted(data, *a):
        seen.append((data.stored, sorted(p.name[:16] for p in scratch_dir.iterdir())))
        raise KeyboardInterrupt

    monkeypatch.setattr(stages, "select_model", interrupted)
    assert main(fit_argv(log, tmp_path / "stop")) != 0
    assert seen == [(True, ["koopman-fit-stor"])]  # the store existed while the job ran
    assert list(scratch_dir.iterdir()) == []


@pytest.mark.parametrize("n", [1, 2, 7, 1000, 5001])
def test_the_median_of_spilled_steps_is_numpys(tmp_path, monkeypatch, n):
    from koopman_pendulum.fit import episodes

    monkeypatch.setattr(episodes, "STEP_BLOCK", 64)  # several blocks per pass
    rng = np.random.default_rng(n)
    steps = np.round(0.01 + 1e-5 * rng.normal(size=n), 7)  # ties, as a logger's clock gives
    steps[: n // 3] = rng.uniform(1e-6, 1e3, size=n // 3)
    spilled = SpilledSteps(tmp_path / "steps.f64")
    for part in np.array_split(steps, 5):
        spilled.add(part)
    assert spilled.count == n
    assert spilled.median() == np.median(steps)


def test_freed_memory_is_handed_back_on_glibc():
    import platform

    from koopman_pendulum.memory import release_freed_memory

    done = release_freed_memory()
    assert isinstance(done, bool)
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert done
