"""The reproduction's sweeps on koopman_models' engine: held-out hook, honest rule, configs."""

from __future__ import annotations

import functools
import math
import pickle
import random
from pathlib import Path

import pytest
from _pendulum_data import make_rollouts

from koopman_models.model_factory import make_model
from koopman_models.selection.result import TABLE_COLUMNS
from koopman_models.selection.rule import select_best
from koopman_pendulum.reproduce.context import Context
from koopman_pendulum.reproduce.selection import heldout_scores, heldout_sweep, score_rollouts

# An explicit option dimension (stabilize) gives the plain grid, as the reproduction's sweeps do
# (no option given would be the default grid with its bilinear re-lifted variants).
GRID = {
    "families": ["legendre", "laguerre"],
    "p": [2, 3],
    "q": [0.7, 1.1],
    "trig": [2],
    "stabilize": [None],
}


def _reference_honest(rows):
    """The reproduction's rule before the engine (``honest_among``), restated as the reference."""
    stable = [r for r in rows if r.get("stable") and math.isfinite(r["val_mean_abs"])]
    if stable:
        return min(stable, key=lambda r: r["val_mean_abs"])
    finite = [r for r in rows if math.isfinite(r.get("val_mean_abs", math.inf))]
    return min(finite, key=lambda r: r["val_mean_abs"]) if finite else None


def test_select_best_with_fallback_is_todays_honest_rule() -> None:
    rng = random.Random(0)
    values = [0.1, 0.2, 0.2, 0.3, math.inf, math.nan]  # ties, diverged and undefined errors
    for _ in range(2000):
        rows = [
            {"stable": rng.random() < 0.3, "val_mean_abs": rng.choice(values)}
            for _ in range(rng.randint(0, 6))
        ]
        assert select_best(rows, fallback_unstable=True) is _reference_honest(rows)


@pytest.fixture(scope="module")
def data() -> dict:
    trajs = make_rollouts(6, seed=1, lengths=(100, 120))
    return {"train": trajs[:3], "val": trajs[3:5], "evalsets": {"test": trajs[5:]}}


def _ctx(tmp_path: Path) -> Context:
    return Context(out=tmp_path, seed=0, grids=None, n_jobs=1, progress=False)


def test_heldout_sweep_rows_configs_and_selection(data, tmp_path) -> None:
    ctx = _ctx(tmp_path)
    oc = heldout_sweep(ctx, "s", data["train"], data["val"], data["evalsets"], **GRID)
    assert [r["id"] for r in oc.rows] == list(range(len(oc.rows)))
    assert oc.n_grid_points == 8 and ctx.warnings == [] and oc.warning == ""
    assert oc.honest is _reference_honest(oc.rows) and oc.honest["stable"]
    assert [r["selected"] for r in oc.rows] == [r is oc.honest for r in oc.rows]
    for row in oc.rows:
        assert {"n_observables", "test_mean_abs", "test_max_abs_prediction"} <= set(row)
    # The row's configuration refits the same model: same held-out score as in the worker.
    refit = make_model(oc.honest["config"]).fit(data["train"])
    assert score_rollouts(refit, data["evalsets"]["test"])["mean_abs"] == oc.honest["test_mean_abs"]


def test_no_stable_candidate_falls_back_and_warns_once(data, tmp_path) -> None:
    ctx = _ctx(tmp_path)
    grid = {**GRID, "divergence_factor": 1e-9}  # every extended rollout "diverges"
    oc = heldout_sweep(ctx, "s", data["train"], data["val"], data["evalsets"], **grid)
    assert not any(r["stable"] or r["selected"] for r in oc.rows)
    assert oc.honest is _reference_honest(oc.rows) and oc.honest is not None
    assert len(ctx.warnings) == 1 and ctx.warnings[0].startswith("s: no stable candidate")


def test_heldout_hook_is_picklable_and_adds_no_table_column(data) -> None:
    hook = functools.partial(heldout_scores, evalsets=data["evalsets"])
    assert pickle.loads(pickle.dumps(hook)).keywords.keys() == {"evalsets"}
    model = make_model({"family": "legendre", "p": 2, "q": 1.0}).fit(data["train"])
    assert not set(hook(model, {})) & set(TABLE_COLUMNS)
