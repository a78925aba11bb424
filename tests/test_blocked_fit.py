"""Blocked least squares (koopman_models.fit.blocked): the in-memory fit's model from blocks of
lifted pairs, locally and on a Dask cluster."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from koopman_models import PQEDMD
from koopman_models.fit.blocked import TriangularReduction, pair_windows
from tests._pendulum_data import make_dataset


def _rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def bilinear_data(seed=0, n_traj=4, steps=300):
    """x1+ = 0.9 x1 + 0.1 u x1, x2+ = 0.8 x2 + 0.3 x1 + u, x3 = x1 (a duplicated state: the
    observables in x3 are exactly dependent on those in x1). The states' rows of a bilinear
    model are exact, so the rollouts of the states are."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_traj):
        u = rng.uniform(-0.5, 0.5, (steps, 1))
        x = [rng.uniform(-1, 1, 2)]
        for k in range(steps):
            x1, x2 = x[-1]
            x.append(np.array([0.9 * x1 + 0.1 * u[k, 0] * x1, 0.8 * x2 + 0.3 * x1 + u[k, 0]]))
        x = np.array(x)
        out.append((np.column_stack([x, x[:, 0]]), u, 0.1))
    return out


def test_reduction_gives_the_triangular_factor_of_the_whole_matrix():
    a = np.random.default_rng(1).normal(size=(1000, 7))
    red = TriangularReduction(7)
    for start in range(0, 1000, 130):
        red.add(a[start : start + 130])
    r_whole = scipy.linalg.qr(a, mode="r")[0][:7]
    signs = np.sign(np.diag(red.r) * np.diag(r_whole))
    np.testing.assert_allclose(red.r * signs[:, None], r_whole, atol=1e-12)
    assert red.rows == 1000


def test_pair_windows_keep_every_pair_once():
    states, inputs = np.arange(11.0)[:, None], np.arange(10.0)[:, None]
    windows = list(pair_windows(states, inputs, 4))
    pairs = [(s[k, 0], s[k + 1, 0], u[k, 0]) for s, u in windows for k in range(len(u))]
    assert pairs == [(k, k + 1, k) for k in range(10)]


@pytest.mark.parametrize("block_rows", [7, 64, 5000])
def test_blocked_bilinear_fit_equals_in_memory_and_recovers_the_system(block_rows):
    train = bilinear_data()
    kw = dict(family="hermite", p=3, q=1.0, inputs="bilinear")
    ref = PQEDMD(**kw).fit(train)
    blk = PQEDMD(**kw).fit(train, block_rows=block_rows)
    assert ref.dropped_["dependent"].shape[0] > 0  # x3 = x1 makes columns dependent
    np.testing.assert_array_equal(blk.indices_, ref.indices_)
    for name in ("A_", "B_", "N_", "C_"):
        assert _rel(getattr(blk, name), getattr(ref, name)) <= 1e-10, name
    assert blk.score(train)["mean_abs"] < 1e-9  # the system lies in the model class


def test_blocked_fit_keeps_ridge_and_symmetry():
    train = bilinear_data(2)
    kw = dict(family="legendre", p=3, q=1.0, alpha=1e-3, symmetry=((-1,) * 3, (-1,)))
    ref = PQEDMD(**kw).fit(train)
    blk = PQEDMD(**kw).fit(train, block_rows=50)
    assert blk.n_samples_ == ref.n_samples_ == 2 * 4 * 300
    for name in ("A_", "B_", "C_"):
        assert _rel(getattr(blk, name), getattr(ref, name)) <= 1e-10, name


def test_blocked_fit_on_the_pendulum_matches_in_memory():
    train = make_dataset(0)["train"]
    val = make_dataset(0)["validation"]
    kw = dict(family="legendre", p=4, q=0.7, trig=[2], stabilize="schur_clip")
    ref = PQEDMD(**kw).fit(train)
    blk = PQEDMD(**kw).fit(train, block_rows=100)
    assert ref.dropped_["dependent"].shape[0] > 0  # cos² + sin² = 1
    np.testing.assert_array_equal(blk.indices_, ref.indices_)
    # cond(R) ~ 1e6 after dropping: the in-memory fit itself moves when the same trajectories
    # come in another order (measured: A 6.5e-9, B 2.9e-11); the blocked reduction differs by
    # 4.6x and 11x that (3.0e-8, 3.2e-10): rounding of the same order, bounded here at 20x.
    rev = PQEDMD(**kw).fit(train[::-1])
    for name in ("A_", "B_"):
        own = _rel(getattr(rev, name), getattr(ref, name))
        assert _rel(getattr(blk, name), getattr(ref, name)) <= max(20 * own, 1e-10), name
    np.testing.assert_array_equal(blk.C_, ref.C_)
    e_ref, e_blk, e_rev = (m.score(val)["mean_abs"] for m in (ref, blk, rev))
    assert abs(e_blk - e_ref) <= max(20 * abs(e_rev - e_ref), 1e-9 * e_ref)


@pytest.mark.parametrize("stabilize", ["clip", "norm", "whiten", "soc"])
@pytest.mark.parametrize("inputs", ["linear", "bilinear"])
def test_blocked_stable_fit_on_reduced_pairs_equals_in_memory(stabilize, inputs):
    """The whitened stable fits (centring, truncated SVD, Schur clip / norm bound / SOC) need
    only inner products of the data's columns: the rows of R give the in-memory model. States
    (x1, x2, x1²): the observable x1² duplicates the order-one x3 (a dependent column), and
    ``max_radius`` 0.85 below the x1 mode's 0.9 makes a mode to clip or bound."""
    train = [(np.column_stack([s[:, :2], s[:, 0] ** 2]), u, dt) for s, u, dt in bilinear_data(4)]
    kw = dict(family="legendre", p=3, q=1.0, inputs=inputs, stabilize=stabilize, alpha=1e-8)
    kw["stabilize_kw"] = {"max_radius": 0.85}
    ref = PQEDMD(**kw).fit(train)
    assert ref.dropped_["dependent"].shape[0] > 0
    assert stabilize == "whiten" or ref.fit_info_["stability"]["radius_lstsq"] > 0.85
    tol = 1e-6 if stabilize == "soc" else 1e-10  # SOC: an iterative solver's stopping rule
    for block_rows in (13, 5000):
        blk = PQEDMD(**kw).fit(train, block_rows=block_rows)
        np.testing.assert_array_equal(blk.indices_, ref.indices_)
        assert blk.fit_info_["stability"]["rank"] == ref.fit_info_["stability"]["rank"]
        for name in ("A_", "B_", "N_", "C_"):
            assert _rel(getattr(blk, name), getattr(ref, name)) <= tol, (name, block_rows)


@pytest.mark.parametrize("inputs", ["linear", "bilinear"])
def test_blocked_stable_fit_on_the_pendulum_within_the_in_memory_sensitivity(inputs):
    """Trig bases: cond(R) ~ 1e6 and the whitening keeps directions down to 1e-8 of the
    largest, so the in-memory fit itself moves by 1e-9 - 3e-8 when the states change by one
    rounding unit (measured; trajectory order alone moves it by 6e-10 - 5e-9). The blocked
    fit is held to 20x that sensitivity (measured 1-10x)."""
    data = make_dataset(0)
    train = data["train"]
    kw = dict(family="legendre", p=4, q=0.7, trig=[2], stabilize="clip", inputs=inputs)
    ref = PQEDMD(**kw).fit(train)
    rng = np.random.default_rng(0)
    ulp = [(s * (1 + 2.2e-16 * rng.standard_normal(s.shape)), u, dt) for s, u, dt in train]
    moved = [PQEDMD(**kw).fit(ulp), PQEDMD(**kw).fit(train[::-1])]
    blk = PQEDMD(**kw).fit(train, block_rows=97)
    assert blk.fit_info_["stability"]["rank"] == ref.fit_info_["stability"]["rank"]
    for name in ("A_", "B_", "N_"):
        own = max(_rel(getattr(m, name), getattr(ref, name)) for m in moved)
        assert _rel(getattr(blk, name), getattr(ref, name)) <= max(20 * own, 1e-10), name
    e_ref, e_blk, *e_moved = (m.score(data["validation"])["mean_abs"] for m in (ref, blk, *moved))
    assert abs(e_blk - e_ref) <= max(20 * max(abs(e - e_ref) for e in e_moved), 1e-9 * e_ref)


def test_blocked_fit_refuses_what_it_cannot_do():
    train = bilinear_data()
    for kw in (dict(prune="robust"), dict(multistep=5), dict(scaling="standard")):
        with pytest.raises(ValueError, match="a blocked fit"):
            PQEDMD(p=2, **kw).fit(train, block_rows=100)
    with pytest.raises(ValueError, match="block_rows must be a positive integer"):
        PQEDMD(p=2).fit(train, block_rows=0)


@pytest.mark.slow
def test_dask_fit_on_a_local_cluster_equals_the_local_fit():
    da = pytest.importorskip("dask.array")
    distributed = pytest.importorskip("distributed")
    train = bilinear_data(3, n_traj=3, steps=400)
    kw = dict(family="hermite", p=3, q=1.0, inputs="bilinear")
    local = PQEDMD(**kw).fit(train)
    dask_train = [(da.from_array(s, chunks=(97, 3)), da.from_array(u, chunks=(97, 1)), dt)
                  for s, u, dt in train]  # fmt: skip
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = PQEDMD(**kw).fit(dask_train, client=client)
    assert remote.fit_info_["blocked"]["dask"] is True
    for name in ("A_", "B_", "N_", "C_"):
        assert _rel(getattr(remote, name), getattr(local, name)) <= 1e-10, name
    assert remote.n_samples_ == local.n_samples_


def test_blocked_sweep_selects_the_in_memory_model_and_lifts_each_basis_once(monkeypatch):
    from koopman_models.fit import blocked
    from koopman_models.selection.sweep import sweep

    data = make_dataset(0)
    grid = dict(families=["legendre"], p=[2, 3], q=[1.0], trig=[2], stabilize=[None, "clip"])
    ref = sweep(data["train"], data["validation"], progress=False, **grid)
    calls = []
    reduce_pairs = blocked.reduce_pairs
    monkeypatch.setattr(blocked, "reduce_pairs", lambda *a: calls.append(1) or reduce_pairs(*a))
    blk = sweep(
        data["train"], data["validation"], progress=False, fit_kw={"block_rows": 300}, **grid
    )
    # 2 bases x 2 stabilisations; each basis reduced once (the winner's refit reuses it too)
    assert len(calls) == 2
    assert blk.best_row["id"] == ref.best_row["id"]
    for a, b in zip(blk.table, ref.table, strict=True):
        assert a["status"] == b["status"]
        # open-loop rollouts amplify the 1e-8 differences of A (measured 2.5e-6 relative)
        assert abs(a["val_mean_abs"] - b["val_mean_abs"]) <= 1e-4 * b["val_mean_abs"]
    with pytest.raises(ValueError, match="fit_kw: unknown"):
        sweep(data["train"], data["validation"], fit_kw={"prune": "robust"}, **grid)


def test_fit_job_fits_blocked_above_its_memory_limit(tmp_path):
    import dataclasses

    from koopman_pendulum.cli import build_parser
    from koopman_pendulum.fit.config import DEFAULT
    from koopman_pendulum.fit.stages import load_data, select_model
    from tests.test_fit_log import fit_argv, table, write_csv

    log = write_csv(tmp_path / "log.csv", table.__wrapped__())
    args = build_parser().parse_args(fit_argv(log, tmp_path / "out"))
    outcomes = {}
    for limit in (DEFAULT.in_memory_lifted_bytes, 0):
        cfg = dataclasses.replace(DEFAULT, in_memory_lifted_bytes=limit)
        data = load_data(args, cfg)
        model, _, test = select_model(data, args, cfg)
        outcomes[data.summary["fit"]["mode"]] = (model, test["mean_abs"])
    (m_mem, e_mem), (m_blk, e_blk) = outcomes["in memory"], outcomes["blocked"]
    assert m_blk.fit_info_["blocked"]["block_rows"] >= 2048
    assert _rel(m_blk.B_, m_mem.B_) <= 1e-6
    assert abs(e_blk - e_mem) <= 1e-6 * e_mem
