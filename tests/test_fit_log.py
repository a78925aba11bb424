"""``koopman-pendulum fit``: a rig-like log to a model, and bad logs refused in one line."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from koopman_models import load_model
from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.fit.config import DEFAULT
from koopman_pendulum.fit.stages import load_data
from pendulum_env.datasets import collect_excitation_rollouts

HEADER = "t,ep,x,theta,u"
#: A small, fast sweep for the tests.
GRID = ["--p", "2", "--q", "1.0", "--window", "50"]


@pytest.fixture(scope="module")
def table() -> np.ndarray:
    """Rows ``t, ep, x, theta, u`` of 5 encoder-read excitation rollouts of 150 samples."""
    rollouts = collect_excitation_rollouts(5, 149, seed=1, measurement="encoder")
    blocks = []
    for ep, r in enumerate(rollouts):
        n = len(r.measurements)
        u = np.append(r.inputs[:, 0], 0.0)
        blocks.append(np.column_stack([np.arange(n) * r.dt, np.full(n, ep), r.measurements, u]))
    return np.concatenate(blocks)


def write_csv(path, rows: np.ndarray, header: str = HEADER):
    np.savetxt(path, rows, delimiter=",", header=header, comments="", fmt="%.10g")
    return path


def fit_argv(log, out, *extra):
    return [
        "fit",
        str(log),
        "--time",
        "t",
        "--episode",
        "ep",
        "--states",
        "x,theta",
        "--inputs",
        "u",
        "--angles",
        "theta",
        "--estimate-velocities",
        "--out",
        str(out),
        *GRID,
        *extra,
    ]


def test_fit_writes_model_report_and_figure(tmp_path, table, capsys):
    log = write_csv(tmp_path / "log.csv", table)
    out = tmp_path / "fit"
    assert main(fit_argv(log, out)) == 0
    model = load_model(out / "model.npz")
    assert (model.n_states_, model.n_inputs_) == (4, 1)
    assert math.isclose(model.dt_, 0.01, rel_tol=1e-9)
    report = (out / "report.md").read_text(encoding="utf-8")
    for section in ("## Data", "## Selected model", "## Test", "10× check", "x, dx/dt, theta"):
        assert section in report
    assert "offline Kalman filter" in report
    assert (out / "test_predictions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "test ε" in capsys.readouterr().out


@pytest.mark.slow
def test_mirror_fits_every_rollout_with_its_mirror_image(tmp_path, table):
    log = write_csv(tmp_path / "log.csv", table)
    assert main(fit_argv(log, tmp_path / "plain")) == 0
    assert main(fit_argv(log, tmp_path / "mirror", "--mirror")) == 0
    plain, mirror = (load_model(tmp_path / d / "model.npz") for d in ("plain", "mirror"))
    assert plain.symmetry is None
    assert mirror.symmetry == [[-1.0] * 4, [-1.0]]
    assert mirror.n_samples_ == 2 * plain.n_samples_
    assert "mirror image" in (tmp_path / "mirror" / "report.md").read_text(encoding="utf-8")
    assert "mirror image" not in (tmp_path / "plain" / "report.md").read_text(encoding="utf-8")


def test_parquet_log_gives_the_same_data_as_csv(tmp_path, table):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    names = HEADER.split(",")
    csv_log = write_csv(tmp_path / "log.csv", table)
    rows = np.loadtxt(csv_log, delimiter=",", skiprows=1)  # the same (rounded) numbers
    pq.write_table(pa.table({n: rows[:, i] for i, n in enumerate(names)}), tmp_path / "log.pq")
    parser = build_parser()
    a = load_data(parser.parse_args(fit_argv(csv_log, tmp_path / "o")), DEFAULT)
    b = load_data(parser.parse_args(fit_argv(tmp_path / "log.pq", tmp_path / "o")), DEFAULT)
    assert len(a.train) == len(b.train) == 3
    for (xa, ua, _), (xb, ub, _) in zip(a.train + a.test, b.train + b.test, strict=True):
        np.testing.assert_allclose(xa, xb, rtol=1e-9)
        np.testing.assert_allclose(ua, ub, rtol=1e-9)


def test_parquet_without_pyarrow_names_the_extra(tmp_path, monkeypatch, capsys):
    (tmp_path / "log.parquet").write_bytes(b"PAR1")
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    assert main(fit_argv(tmp_path / "log.parquet", tmp_path / "o")) == 2
    err = capsys.readouterr().err
    assert "pip install 'koopman-pendulum[data]'" in err and "pyarrow" in err
    assert not (tmp_path / "o").exists()


def test_encoder_counts_are_converted(tmp_path, table):
    counts = table.copy()
    counts[:, 2] = np.round(table[:, 2] * 40_000.0, 3)  # counts per meter
    counts[:, 3] = np.round(table[:, 3] * 4096 / (2 * np.pi), 6)  # counts per revolution
    parser = build_parser()
    si = load_data(parser.parse_args(fit_argv(write_csv(tmp_path / "a.csv", table), "o")), DEFAULT)
    args = fit_argv(write_csv(tmp_path / "b.csv", counts), "o", "--counts-per-meter", "40000")
    conv = load_data(parser.parse_args([*args, "--counts-per-rev", "4096"]), DEFAULT)
    np.testing.assert_allclose(conv.train[0][0], si.train[0][0], atol=1e-6)


def test_time_gaps_split_rollouts_without_an_episode_column(tmp_path, table):
    t = table[:, 0] + np.repeat(np.arange(5) * 10.0, 150)  # episodes 10 s apart, no ep column
    rows = np.column_stack([t, table[:, 2:]])
    log = write_csv(tmp_path / "log.csv", rows, header="t,x,theta,u")
    argv = fit_argv(log, tmp_path / "o")
    argv.remove("--episode")
    argv.remove("ep")
    data = load_data(build_parser().parse_args(argv), DEFAULT)
    assert data.summary["rollouts"] == 5 and data.summary["time_gaps_split"] == 4


#: One spoiled cell per kind: (line index, column, new value from the old text), expected message.
CELL_EDITS = {
    "nan": (40, 3, lambda _: "nan", "line 41, column 'theta'"),
    "text": (7, 4, lambda _: "high", "line 8, column 'u': 'high' is not a number"),
    "empty": (9, 2, lambda _: "", "line 10, column 'x': an empty cell"),
    "time": (30, 0, lambda _: "0.001", "line 31: time 0.001 s is not after"),
    "dt": (60, 0, lambda old: f"{float(old) + 0.003:.10g}", "inconsistent sampling"),
}


def _bad(table, kind):
    """A CSV text of ``table`` spoiled in one way, and the expected message part."""
    lines = [HEADER] + [",".join(f"{v:.10g}" for v in row) for row in table]
    if kind in CELL_EDITS:
        line, column, spoil, expected = CELL_EDITS[kind]
        cells = lines[line].split(",")
        cells[column] = spoil(cells[column])
        lines[line] = ",".join(cells)
        return lines, expected
    if kind == "missing":
        return [line.rsplit(",", 1)[0] for line in lines], "no column 'u'; the columns are 't'"
    if kind == "few":
        return lines[:60], "too few samples"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", [*CELL_EDITS, "missing", "few"])
def test_bad_logs_exit_2_with_one_line_and_write_nothing(tmp_path, table, capsys, kind):
    lines, expected = _bad(table, kind)
    log = tmp_path / "log.csv"
    log.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(fit_argv(log, out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("koopman-pendulum fit: error:") and expected in err, err
    assert "Traceback" not in err
    assert not out.exists()


def test_bad_options_exit_2(tmp_path, table, capsys):
    log = write_csv(tmp_path / "log.csv", table)
    argv = fit_argv(log, tmp_path / "o")
    argv[argv.index("x,theta")] = "theta,x"  # the angle first: not [position, angle]
    assert main(argv) == 2
    assert "--estimate-velocities needs --states POSITION,ANGLE" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_linear_states_and_trig_mode_reach_the_model(tmp_path, table):
    log = write_csv(tmp_path / "log.csv", table)
    argv = fit_argv(log, tmp_path / "lin", "--linear", "x", "--trig-mode", "replace")
    assert main(argv) == 0
    model = load_model(tmp_path / "lin" / "model.npz")
    assert list(model.linear_states) == [0] and model.trig_mode == "replace"
    x_col = model.embedding_.state_output_indices[0]
    alpha = model.indices_initial_
    assert np.all((alpha[:, x_col] == 0) | (alpha.sum(axis=1) == 1))
    fit = json.loads((tmp_path / "lin" / "fit.json").read_text(encoding="utf-8"))
    assert fit["sweep"]["linear"] == ["x"] and fit["sweep"]["trig_mode"] == "replace"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--linear", "y"), "--linear y: the states are"),
        (("--linear", "theta", "--trig-mode", "replace"), "--linear theta: an angle replaced"),
    ],
)
def test_bad_linear_states_are_one_line_and_exit_code_2(tmp_path, table, capsys, extra, message):
    log = write_csv(tmp_path / "log.csv", table)
    assert main(fit_argv(log, tmp_path / "o", *extra)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()
