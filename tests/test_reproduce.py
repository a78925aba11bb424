"""The paper reproduction, ``koopman-pendulum reproduce --quick``, end to end in a tmp dir."""

from __future__ import annotations

import csv
import json
import struct

import numpy as np
import pytest

from koopman_pendulum.cli import main
from koopman_pendulum.reproduce.config import CSV_COLUMNS, HONEST, PAPER_STYLE

pytestmark = pytest.mark.slow

EXPECTED_FIGURES = (
    "fig2_excitation_rollouts.png",
    "fig3_4_5_test_predictions.png",
    "fig7_kalman.png",
    "fig8_encoder_test_predictions.png",
    "fig9_long_term.png",
    "fig9_long_term_encoder.png",
    "stability_10x.png",
    "eigenvalues.png",
    "resonant_fig2_excitation_rollouts.png",
    "resonant_fig3_4_5_test_predictions.png",
    "resonant_fig9_long_term.png",
    "resonant_stability_10x.png",
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    code = main(
        ["reproduce", "--quick", "--out", str(out), "--seed", "3", "--n-jobs", "1", "--no-progress"]
    )
    assert code == 0
    return out


def test_markdown_has_every_section_and_labels(run_dir):
    md = (run_dir / "results.md").read_text(encoding="utf-8")
    for heading in (
        "## 1. Traditional EDMD",
        "## 2. p-q-EDMD",
        "## 3. Trig p-q-EDMD on θ: Table 3 analogue",
        "## 4. Long-term rollouts",
        "## 5. Simulated rig",
        "## 6. Resonant protocol",
        "## 8. Bilinear re-lifted variants: honest trig vs p-q vs EDMD",
        "## Where our numbers differ from the paper's, and why",
    ):
        assert heading in md
    assert HONEST in md and PAPER_STYLE in md
    assert "0.1712" in md and "1.31" in md  # the paper's numbers stand beside ours
    assert "2.4686" in md and "1.3100" not in md  # as published, without invented zeros


def test_markdown_numbers_have_at_most_six_significant_digits(run_dir):
    from tests._report_checks import overprecise_numbers

    md = (run_dir / "results.md").read_text(encoding="utf-8")
    assert overprecise_numbers(md) == []


def test_csv_parses_with_expected_columns(run_dir):
    with (run_dir / "results.csv").open(encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    tables = {(r["protocol"], r["table"]) for r in rows}
    for key in (
        ("paper", "edmd"),
        ("paper", "pq_edmd"),
        ("paper", "trig_table3"),
        ("paper", "long_term"),
        ("paper_encoder", "encoder"),
        ("paper_encoder", "long_term"),
        ("resonant", "trig_table3"),
        ("paper", "variants"),
        ("resonant", "variants"),
    ):
        assert key in tables, key
    assert {r["selection"] for r in rows} >= {HONEST, PAPER_STYLE}
    for r in rows:
        float(r["mean_abs"]), float(r["max_abs"])  # numbers (possibly inf), never empty
        assert int(r["basis"]) >= 1
    edmd = [r for r in rows if r["table"] == "edmd" and r["protocol"] == "paper"]
    p1 = next(r for r in edmd if r["p"] == "1" and r["eval"] == "test")
    assert p1["basis_with_input"] == "17" and float(p1["paper_mean_abs"]) == 1.31
    encoder_evals = {r["eval"] for r in rows if r["table"] == "encoder"}
    assert {"test", "test_true"} <= encoder_evals


def test_json_has_machine_readable_figures(run_dir):
    d = json.loads((run_dir / "results.json").read_text(encoding="utf-8"))
    for key in (
        "seed",
        "quick",
        "timings_s",
        "paper",
        "paper_encoder",
        "resonant",
        "models",
        "figures",
        "reference",
    ):
        assert key in d
    assert d["seed"] == 3 and d["quick"] is True
    assert d["timings_s"]["total"] > 0
    paper = d["paper"]
    assert paper["data"]["train"]["samples"] == 1110
    assert paper["data"]["test"]["samples"] == 490
    assert paper["data"]["long"]["samples"] == 3 * 245
    assert paper["pq_edmd"]["n_distinct_bases"] >= 2
    assert isinstance(paper["trig"]["honest"]["test_mean_abs"], float)
    assert d["paper_encoder"]["same_true_states_as_simulation"] is True
    for proto in ("paper", "resonant"):
        v = d[proto]["variants"]
        assert v["trig_all"]["inputs"] in ("linear", "bilinear")
        assert v["trig_bilinear"]["predictor"] == "relifted"
        assert set(v["ordering"]) == {"trig", "pq", "edmd", "trig_le_pq", "pq_le_edmd"}


def _png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", head[16:24])


def test_figures_are_pngs_of_sensible_size(run_dir):
    for name in EXPECTED_FIGURES:
        path = run_dir / name
        assert path.exists(), name
        w, h = _png_size(path)
        assert 400 <= w <= 3000 and 300 <= h <= 3000, (name, w, h)
        assert path.stat().st_size > 20_000, name


def test_models_load_and_predict(run_dir):
    from koopman_models import PQEDMD

    d = json.loads((run_dir / "results.json").read_text(encoding="utf-8"))
    assert {
        "paper_trig_pq_edmd",
        "paper_pq_edmd",
        "paper_edmd_p1",
        "paper_encoder_trig_pq_edmd",
    } <= set(d["models"])
    x0 = np.array([0.0, 0.0, np.pi, 0.0])
    u = 0.5 * np.sin(np.arange(50) * 0.05)[:, None]
    for rel in d["models"].values():
        model = PQEDMD.load(run_dir / rel)
        x_hat = model.predict(x0, u)
        assert x_hat.shape == (51, 4)
        assert np.all(np.isfinite(x_hat))
        np.testing.assert_allclose(x_hat[0], x0, atol=1e-8)


def test_sweep_tables_written(run_dir):
    files = sorted(p.name for p in (run_dir / "sweeps").glob("*.csv"))
    assert "paper_trig.csv" in files and "paper_pq_jacobi.csv" in files
    with (run_dir / "sweeps" / "paper_trig.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and {"family", "p", "q", "val_mean_abs", "test_mean_abs", "status"} <= set(rows[0])
    assert sum(r["selected"] == "True" for r in rows) <= 1


#: (relative tolerance of numbers, absolute tolerance of spectral radii) of the fixture test:
#: rows of models fitted on Kalman estimates, every other row (see the test's docstring).
FIXTURE_TOLERANCES = {"kalman": (1e-2, 1e-3), "default": (1e-6, 1e-5)}


def test_results_csv_equals_the_committed_fixture(run_dir):
    """Refactors keep the numbers: the quick run (seed 3) equals the fixture written before them.

    The last 24 rows (table ``variants``) were appended to the fixture when section 8
    was added; the rows before them are unchanged.

    Text cells (bases, selections, statuses) must match exactly. Numbers are compared with the
    tolerances of :data:`FIXTURE_TOLERANCES`: the same code gives last-bit differences between
    machines (BLAS kernels), which the least squares and the 10x rollouts amplify. Measured
    between two machines: up to 4e-7 relative in errors and 3e-6 in a spectral radius; 1e-3 in
    the rows of the models fitted on Kalman estimates (an ill-conditioned fit of filtered data,
    whose round-off differs by 3e-12 between machines). A refactor that changes a result moves
    these numbers by far more, or changes a text cell.
    """
    from pathlib import Path

    fixture = Path(__file__).parent / "fixtures" / "reproduce_quick_seed3_results.csv"
    with fixture.open(encoding="utf-8") as fh:
        expected = list(csv.DictReader(fh))
    with (run_dir / "results.csv").open(encoding="utf-8") as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == len(expected)
    for i, (g, e) in enumerate(zip(got, expected, strict=True)):
        assert g.keys() == e.keys(), i
        for key, want in e.items():
            try:
                w, v = float(want), float(g[key])
            except ValueError:
                assert g[key] == want, (i, key)
                continue
            if np.isnan(w):
                assert np.isnan(v), (i, key)
                continue
            rel, radius_abs = FIXTURE_TOLERANCES["kalman" if "Kalman" in e["model"] else "default"]
            if key == "spectral_radius":
                assert v == pytest.approx(w, rel=0.0, abs=radius_abs), (i, key, g[key], want)
            else:
                assert v == pytest.approx(w, rel=rel, abs=0.0), (i, key, g[key], want)
