"""Reports people read: every figure of the rl, lqr and reproduce jobs has a title, labelled axes
and a legend; the markdown reports write numbers with their precision, not as float reprs."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from koopman_pendulum.numbers import fmt
from koopman_pendulum.reproduce.formatting import md_num
from tests._report_checks import check_figure, overprecise_numbers

UNITS = Path(__file__).resolve().parents[1] / "docs" / "rl_full" / "units"


def test_overprecise_numbers_finds_float_reprs():
    text = "ε 0.7791210164315772, x 2.3000000000000003, 10561.4193 | 0.2820 | 1.00631 | 7.90e+05"
    assert overprecise_numbers(text) == ["0.7791210164315772", "2.3000000000000003", "10561.4193"]
    assert overprecise_numbers("steps 200192, ε 0.00725, ρ 1.00631, t 12.5") == []


def test_fmt_and_md_num_write_significant_digits():
    assert fmt(0.7791210164315772) == "0.779"
    assert fmt(2.3000000000000003) == "2.3"
    assert fmt(12345.6) == "12346"
    assert fmt(2.81e55) == "2.81e+55"  # a diverged error: not 56 digits
    assert fmt(790_000.0) == "790000"
    assert md_num(1.31) == "1.31" and md_num(2.4686) == "2.4686"  # the paper's, as published
    assert md_num(10561.4193) == "10561" and md_num(0.28200001) == "0.282"
    assert md_num(float("nan")) == "–"
    assert md_num(None) == "–" and md_num(float("inf")) == "inf" and md_num(17) == "17"


# ----------------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def captured(monkeypatch):
    """The figures the modules save (``save_figure`` recorded, then run as usual)."""
    import koopman_pendulum.reporting as reporting

    figures = []
    real = reporting.save_figure

    def record(fig, path, *, dpi):
        fig.canvas.draw()  # lay the figure out as saved, then check it
        figures.append(fig)
        check_figure(fig)
        return real(fig, path, dpi=dpi)

    for module in (
        "koopman_pendulum.rl.figures",
        "koopman_pendulum.rl.profiles",
        "koopman_pendulum.lqr.figures",
        "koopman_pendulum.reproduce.paper_figures",
    ):
        monkeypatch.setattr(f"{module}.save_figure", record)
    return figures


def load_units():
    return [json.loads(p.read_text(encoding="utf-8")) for p in sorted(UNITS.glob("*.json"))]


@pytest.fixture(scope="module")
def rl_units_rows():
    from koopman_pendulum.rl.report import summarize
    from koopman_pendulum.rl.statistics import add_statistics

    units = load_units()
    return units, add_statistics(summarize(units), units)


@pytest.mark.slow
def test_rl_figures_have_titles_labels_and_legends(captured, rl_units_rows, tmp_path):
    from koopman_pendulum.rl import figures, profiles

    units, rows = rl_units_rows
    for task in ("balance", "swingup"):
        figures.plot(task, units, rows, tmp_path / f"{task}.png")
        figures.plot_profiles(task, units, tmp_path / f"{task}_profiles.png")
        assert figures.plot_failures(task, units, tmp_path / f"{task}_failures.png") is not None
        profiles.plot_profiles(units, task, tmp_path / f"{task}_p.png", reps=200)
        profiles.plot_iqm(rows, task, tmp_path / f"{task}_iqm.png")
    assert len(captured) == 10
    profile_legend = [t.get_text() for t in captured[1].axes[0].get_legend().get_texts()]
    assert figures.BAND_LABEL in profile_legend  # the shaded intervals are explained
    assert "[steps]" in captured[0].axes[0].get_xlabel()


def test_lqr_figures_have_titles_labels_and_legends(captured, tmp_path):
    from agents.evaluation import RegionOfAttraction
    from koopman_pendulum.lqr.figures import plot_success_map, plot_trajectories

    theta, omega = np.linspace(-1, 1, 5), np.linspace(-2, 2, 3)
    ok = np.abs(theta)[None, :] + 0 * omega[:, None] < 0.6
    roa = RegionOfAttraction(theta, omega, "omega", ok, 1.5, float(ok.mean()), 1.0, 0.0 * ok)
    plot_success_map(roa, tmp_path / "roa.png", "LQR, nominal")
    t = 11
    rec = SimpleNamespace(states=np.zeros((t, 2, 4)), inputs=np.zeros((t - 1, 2)), dt=0.01)
    plot_trajectories({"LQR": rec, "Koopman LQR": rec}, tmp_path / "traj.png")
    roa_fig, traj_fig = captured
    title = roa_fig.axes[0].get_title()
    assert "region of attraction" in title and "rad²/s" in title
    assert "[rad/s]" in roa_fig.axes[0].get_ylabel()
    assert "normalised command u" in traj_fig.axes[-1].get_ylabel().replace("\n", " ")


def test_reproduce_figures_have_titles_labels_and_legends(captured, tmp_path):
    from koopman_pendulum.reproduce import paper_figures as pf

    rng = np.random.default_rng(0)
    states = [rng.normal(size=(21, 4)) for _ in range(2)]
    inputs = [rng.uniform(-1, 1, size=(20, 1)) for _ in range(2)]
    pf.plot_rollouts(
        list(zip(states, inputs, [0.01, 0.01], strict=True)),
        tmp_path / "r.png",
        labels=["train 0", "test 0"],
    )
    pf.plot_predictions(states, {"EDMD": states, "p-q-EDMD": states}, 0.01, tmp_path / "p.png")
    pf.plot_kalman(states[0], states[0][:, [0, 2]], states[0], 0.01, tmp_path / "k.png")
    pf.plot_eigenvalues({"EDMD": [0.9, 0.5 + 0.5j], "trig": [1.01]}, tmp_path / "e.png")
    assert len(captured) == 4
    assert "normalised command u" in captured[0].axes[-1].get_ylabel().replace("\n", " ")
    names = [t.get_text() for t in captured[1].axes[0].get_legend().get_texts()]
    assert names[:3] == ["true", "EDMD", "p-q-EDMD"] and "rollout 1" in names


# ----------------------------------------------------------------------------------------------
# markdown
# ----------------------------------------------------------------------------------------------


def test_rl_markdown_has_no_float_reprs_and_unit_headers(rl_units_rows):
    from koopman_pendulum.rl.config import FULL
    from koopman_pendulum.rl.report import markdown
    from koopman_pendulum.rl.statistics import route_ratios

    units, rows = rl_units_rows
    md = markdown(rows, FULL, route_ratios(units, ("balance", "swingup")))
    assert "## balance" in md and "## swingup" in md
    assert overprecise_numbers(md) == []
    assert "success [%]" in md and "wall time [s]" in md
