"""Re-lifted predictor: equals a naive loop, bounded by construction, used by score and sweep."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _pendulum_data import make_dataset

from koopman_models import PQEDMD
from koopman_models.data import as_trajectories
from koopman_models.selection.candidate import STRESS_SOURCES
from koopman_models.selection.sweep import sweep


@pytest.fixture(scope="module")
def data():
    return {k: as_trajectories(v) for k, v in make_dataset(0).items()}


def fit(data, **kw) -> PQEDMD:
    base = {"family": "legendre", "p": 4, "q": 1.0, "trig": [2], "inputs": "bilinear"}
    return PQEDMD(**{**base, **kw}).fit(data["train"])


def naive_relifted(model: PQEDMD, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Reference: one sample, one step at a time, through the public pipeline."""
    box = model.relift_box()
    xs = [np.asarray(x0, dtype=float)]
    for uk in u:
        x = xs[-1]
        t = model.scaling_.transform(model.embedding_.transform(x))
        if box is not None:
            t = np.clip(t, box[0], box[1])
        z = model.basis_(t)
        z_next = model.A @ z + model.B @ uk + sum(uk[i] * model.N[i] @ z for i in range(uk.size))
        y = model.C @ z_next
        if model.replaces_angles_:
            x_new = model.embedding_.inverse(y, unwrap=False)
            for i in model.embedding_.angle_indices:  # continuous: unwrap against x
                x_new[i] = x[i] + (x_new[i] - x[i] + np.pi) % (2 * np.pi) - np.pi
            xs.append(x_new)
        else:
            xs.append(y)
    return np.array(xs)


def long_inputs(trajs, factor: int = 10):
    n_long = factor * min(t.n_steps for t in trajs)
    x0 = np.stack([t.states[0] for t in trajs])
    u = np.stack([np.tile(t.inputs, (factor, 1))[:n_long] for t in trajs])
    return x0, u


@pytest.mark.parametrize("mode", ["append", "replace"])
@pytest.mark.parametrize("margin", [0.25, 0.0, None])
def test_relifted_equals_a_naive_per_step_loop(data, mode, margin) -> None:
    model = fit(data, p=3, trig_mode=mode, relift_margin=margin)
    trajs = data["validation"]
    x0 = np.stack([t.states[40] for t in trajs])
    # 80 steps: the append-mode fit (ρ ≈ 1.28, large coefficients) amplifies the rounding of a
    # different operation order (1e-13 after one step) to 1e-8 after 150 steps.
    u = np.stack([t.inputs[40:120] for t in trajs])
    batched = model.predict(x0, u, predictor="relifted")
    for b in range(len(trajs)):
        ref = naive_relifted(model, x0[b], u[b])
        assert np.allclose(batched[b], ref, rtol=1e-9, atol=1e-9), (mode, margin, b)
        single = model.predict(x0[b], u[b], predictor="relifted")
        assert np.allclose(single, batched[b], rtol=1e-10, atol=1e-10)


def test_relifted_rollouts_are_bounded_where_the_lifted_one_diverges(data) -> None:
    model = fit(data, trig_mode="append", predictor="relifted")
    x0, u = long_inputs(data["validation"])
    lifted = model.predict(x0, u, predictor="lifted")
    assert model.spectral_radius() > 1.001
    assert not np.all(np.isfinite(lifted)) or np.abs(lifted).max() > 1e6
    x_hat = model.predict(x0, u)  # the model's predictor: relifted
    assert np.all(np.isfinite(x_hat))
    # The bound by construction: |x̂| <= |C A|·max|Ψ| + |C N|·max|Ψ|·|u| + |C B|·|u| on the box.
    lo, hi = model.relift_box()
    grid = np.linspace(lo, hi, 4001)  # (G, m): every variable over its clipping interval
    table = model.family_.table(grid, int(model.indices_.max()))  # (K+1, G, m)
    per_var = np.abs(table).max(axis=1)  # (K+1, m)
    m = model.n_embedded_
    psi_max = np.prod(per_var[model.indices_, np.arange(m)], axis=1) * (1 + 1e-6)
    u_max = np.abs(u).max()
    c = model.C
    bound = np.abs(c @ model.A) @ psi_max + u_max * (
        np.abs(c @ model.N[0]) @ psi_max + np.abs(c @ model.B)[:, 0]
    )
    assert np.all(np.abs(x_hat[:, 1:]) <= bound + 1e-9)


def test_replace_mode_angles_are_continuous_from_x0(data) -> None:
    model = fit(data, trig_mode="replace", predictor="relifted")
    t = data["test"][0]
    x0 = t.states[0].copy()
    x0[2] += 4 * np.pi  # another branch of the same state
    x_hat = model.predict(x0, t.inputs)
    assert x_hat[0, 2] == x0[2]
    assert np.abs(np.diff(x_hat[:, 2])).max() < np.pi
    shifted = model.predict(t.states[0], t.inputs)
    assert np.allclose(x_hat[:, 2] - 4 * np.pi, shifted[:, 2], atol=1e-9)


def test_score_uses_the_models_predictor(data) -> None:
    model = fit(data, trig_mode="replace", predictor="relifted")
    t = data["test"][0]
    err = np.abs(model.predict(t.states[0], t.inputs, predictor="relifted") - t.states)
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.isclose(model.score([t])["mean_abs"], np.abs(err).mean())
    lifted = model.set_params(predictor="lifted").score([t])["mean_abs"]
    assert not np.isclose(lifted, np.abs(err).mean())


def test_relift_box_and_margin(data) -> None:
    model = fit(data, p=3, relift_margin=0.5)
    lo, hi = model.relift_box()
    assert np.allclose(lo, -2.0) and np.allclose(hi, 2.0)  # [-1, 1] widened by 0.5 × 2
    assert model.relift_box(None) is None and np.allclose(model.relift_box(0.0)[1], 1.0)
    with pytest.raises(ValueError, match="relift_margin"):
        model.relift_box(-1.0)


def test_sweep_judges_relifted_candidates_by_the_rollout(data) -> None:
    res = sweep(
        data["train"], data["validation"], families=["legendre"], p=[3, 4], q=[1.0],
        trig=[2], inputs="bilinear", predictor=["lifted", "relifted"], relift_margin=[0.25],
        check_all=True, progress=False,
    )  # fmt: skip
    rows = {(r["p"], r["predictor"]): r for r in res.table}
    for p in (3, 4):
        lifted, relifted = rows[p, "lifted"], rows[p, "relifted"]
        assert relifted["relift_margin"] == 0.25 and lifted["relift_margin"] is None
        assert relifted["spectral_radius"] == lifted["spectral_radius"]  # same fit, reported
        assert np.isfinite(relifted["long_max_dev"])  # the rollout test always runs
        assert relifted["status"] == ("ok" if relifted["long_max_dev"] <= 10 else "diverged")
    assert res.best_row["selected_as"] == "stable" and res.best_row["predictor"] == "relifted"


@pytest.mark.slow
def test_sweep_always_selects_the_least_diverging_model(data) -> None:
    with pytest.warns(UserWarning, match="no stable candidate .* least diverging"):
        res = sweep(
            data["train"], data["validation"], families=["legendre"], p=[2, 3], q=[1.0],
            trig=[2], divergence_factor=1e-3, progress=False,
        )  # fmt: skip
    assert not any(r["stable"] for r in res.table)
    # no candidate passes, so every candidate was checked (none left "unchecked")
    assert "unchecked" not in {r["status"] for r in res.table}
    assert res.settings["stress"] == STRESS_SOURCES and res.settings["check_all"] is False
    best = res.best_row
    assert res.best is not None and best["selected"] and best["selected_as"] == "least_diverging"
    assert best["status"] in ("diverged", "unstable")
    devs = [r["long_max_dev"] for r in res.table if np.isfinite(r["long_max_dev"])]
    assert best["long_max_dev"] == min(devs)
    assert sum(r["selected"] for r in res.table) == 1


def test_default_sweep_variants_and_bad_sweep_input(data) -> None:
    tr, va = data["train"], data["validation"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sweep(tr, va, families=["legendre"], p=[3], q=[1.0], trig=[2], progress=False)
    combos = {(r["trig_mode"], r["inputs"], r["predictor"]) for r in res.table}
    assert combos == {
        ("append", "bilinear", "relifted"),
        ("replace", "bilinear", "relifted"),
    }
    for key in ("inputs", "predictor", "relift_margin"):
        assert all(key in cfg for cfg in res.configs)
    # Any option dimension given: exactly that grid, the others plain.
    plain = sweep(tr, va, families=["legendre"], p=[3], q=[1.0], trig=[2], stabilize=[None],
                  progress=False)  # fmt: skip
    assert {(r["trig_mode"], r["inputs"], r["predictor"]) for r in plain.table} == {
        ("append", "linear", "lifted")
    }
    with pytest.raises(ValueError, match="inputs must be one of"):
        sweep(tr, va, families=["legendre"], p=[2], inputs="cubic", progress=False)
    with pytest.raises(ValueError, match="predictor must be one of"):
        sweep(tr, va, families=["legendre"], p=[2], predictor="local", progress=False)
    with pytest.raises(ValueError, match="relift_margin"):
        sweep(tr, va, families=["legendre"], p=[2], relift_margin=[0.25, -1], progress=False)
    with pytest.raises(ValueError, match="trig_mode"):
        sweep(tr, va, families=["legendre"], p=[2], trig_mode="swap", progress=False)
