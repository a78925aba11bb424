"""Every job end to end on tiny sizes, in the fast loop.

The jobs' own ``--quick`` runs are in the full suite (``tests/test_reproduce.py`` with its golden
CSV, ``tests/test_design_lqr.py``, ``tests/test_swingup_job.py``); these run the same code paths
on grids and data small enough for the fast loop, so that every module of the jobs is exercised
there. Only sizes are changed, never the code path.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from koopman_pendulum.cli import main


def test_reproduce_on_tiny_grids_writes_its_report(tmp_path, monkeypatch):
    import koopman_pendulum.reproduce.job as job
    from koopman_pendulum.reproduce.config import Grids, TrigGrid

    tiny = TrigGrid(families=("laguerre",), p=(2,), q=(1.3,))
    grids = Grids(
        pq_p=(2,), pq_q=(1.3,), trig=tiny, encoder=tiny, resonant=tiny, relift_margins=(0.25,),
        quick=True,
    )  # fmt: skip
    monkeypatch.setattr(job, "QUICK", grids)
    out = tmp_path / "r"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    text = (out / "results.md").read_text()
    assert "Paper protocol" in text and "Resonant protocol" in text
    assert json.loads((out / "results.json").read_text())
    assert any(out.glob("*.png"))


def test_lqr_on_a_tiny_grid_writes_its_summary(tmp_path, monkeypatch):
    import koopman_pendulum.lqr.config as config
    import koopman_pendulum.lqr.figures as figures
    import koopman_pendulum.lqr.stages as stages

    tiny = dataclasses.replace(
        config.QUICK, n_rollouts=24, families=("legendre",), p=(2,), q=(1.0,), n_theta=5, n_x=3,
        n_omega=3,
    )  # fmt: skip
    monkeypatch.setattr(config, "QUICK", tiny)
    monkeypatch.setattr(stages, "MISMATCH", ())  # the nominal and noisy rig only, no mismatch
    maps: list[str] = []  # the 16 region-of-attraction maps are drawn by their own tests
    monkeypatch.setattr(figures, "plot_success_map", lambda ev, path, title: maps.append(path))
    out = tmp_path / "l"
    assert main(["lqr", "--quick", "--out", str(out), "--n-jobs", "1"]) == 0
    assert maps and all(str(p).endswith(".png") for p in maps)
    results = json.loads((out / "results.json").read_text())
    assert results["default_design"]
    assert (out / "summary.md").read_text().strip()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_swingup_on_a_tiny_budget_writes_its_report(tmp_path, monkeypatch):
    import koopman_pendulum.swingup.config as config

    tiny = dataclasses.replace(
        config.QUICK, max_real_steps=600, excitation_steps=400, recovery_thetas=(0.27,),
        recovery_time=6.0,
    )  # fmt: skip
    monkeypatch.setattr(config, "QUICK", tiny)
    out = tmp_path / "s"
    assert main(["swingup", "--quick", "--out", str(out)]) == 0
    assert (out / "summary.md").read_text().strip()
