"""Benchmark of the Koopman models: fit/predict time vs basis size, the paper's trig sweep.

Usage::

    python scripts/bench_koopman.py              # timing table + full trig sweep (n_jobs=2)
    python scripts/bench_koopman.py --stability  # also: plain vs stabilised fits, 10× rollouts
    python scripts/bench_koopman.py --pruning    # also: validation error of pruning variants

Data: excited cart-pendulum rollouts from ``pendulum_env.dynamics.rk4_step`` (start hanging at
rest, ``u = A sin(ωt + φ)``, ``A ∈ (0.1, 1)``, ``ω ∈ (π, 3π)``, ``φ ∈ (0, 2π)``, dt = 0.01):
5 training rollouts of 222 samples (1110 pairs, as in the paper), 2 validation and 2 test
rollouts of 245, and 2 rollouts 10× longer for the long-horizon checks.
"""

from __future__ import annotations

from koopman_pendulum.threads import limit_blas_threads

# One BLAS thread per process (set before numpy loads): the fits are small, threads only add
# contention, and the sweep's joblib workers inherit the same count (identical tables).
limit_blas_threads(only_before_numpy=False)

import argparse  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from koopman_models import PQEDMD, count_pq_indices, stability  # noqa: E402
from koopman_models.data import as_trajectories, snapshot_pairs  # noqa: E402
from koopman_models.predict.rollout import linear_rollout  # noqa: E402
from koopman_models.selection.sweep import (  # noqa: E402
    DEFAULT_P,
    DEFAULT_Q,
    FAMILIES,
    fit_key,
    sweep,
)
from pendulum_env.constants import DT, PAPER_AMPLITUDE, PAPER_OMEGA, PAPER_PHASE  # noqa: E402
from pendulum_env.dynamics import rk4_step  # noqa: E402


def rollouts(n: int, n_steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """``n`` excited rollouts of ``n_steps`` inputs, integrated together (batched RK4)."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(*PAPER_AMPLITUDE, n)
    omega = rng.uniform(*PAPER_OMEGA, n)
    phase = rng.uniform(*PAPER_PHASE, n)
    t = np.arange(n_steps) * DT
    u = amp[:, None] * np.sin(omega[:, None] * t + phase[:, None])
    s = np.zeros((n, n_steps + 1, 4))
    s[:, 0, 2] = np.pi
    for k in range(n_steps):
        s[:, k + 1] = rk4_step(s[:, k], u[:, k], DT, substeps=2)
    return [(s[i], u[i, :, None], DT) for i in range(n)]


def timing_table(train: list, test: list) -> None:
    """Fit + predict time for bases of 17 … ~900 observables (1110 training pairs)."""
    configs = [
        ("full tensor p=1, n=4", dict(p=1, full_tensor=True)),
        ("p-q (3, 1.3), n=4", dict(p=3, q=1.3)),
        ("trig p-q (4, 0.7)", dict(p=4, q=0.7, trig=[2])),
        ("full tensor p=2, n=4", dict(p=2, full_tensor=True)),
        ("trig p-q (4, 1.1)", dict(p=4, q=1.1, trig=[2])),
        ("full tensor p=3, n=4", dict(p=3, full_tensor=True)),
        ("trig p-q (5, 1.1)", dict(p=5, q=1.1, trig=[2])),
        ("full tensor p=4, n=4", dict(p=4, full_tensor=True)),
        ("trig p-q (5, 1.3)", dict(p=5, q=1.3, trig=[2])),
    ]
    print("\n## Fit + predict time vs basis size (1110 training pairs, legendre)\n")
    print("| basis | d (+1 input) | independent | fit [s] | predict 245 steps [ms] | ρ |")
    print("| --- | --- | --- | --- | --- | --- |")
    s0, u0, _ = test[0]
    for name, kw in configs:
        t0 = time.perf_counter()
        model = PQEDMD("legendre", **kw).fit(train)
        t_fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        reps = 5
        for _ in range(reps):
            model.predict(s0[0], u0)
        t_pred = (time.perf_counter() - t0) / reps
        size = model.basis_size_
        print(
            f"| {name} | {size['initial']} (+1) | {size['independent']} | {t_fit:.3f} | "
            f"{1e3 * t_pred:.1f} | {model.spectral_radius():.4f} |"
        )


def full_sweep(train: list, val: list, test: list, n_jobs: int) -> None:
    """The paper's trig sweep: 7 families × p ∈ {2..5} × q ∈ {0.3..1.3}, n = 6 embedded; plain
    fits (``stabilize=[None]``), clipped ones, and the default grid (bilinear re-lifted).

    Times: wall, and with ``n_jobs=1`` the CPU time of this process (the whole sweep runs in
    it), which is the time on an idle core whatever else the machine runs."""
    sizes = sorted({count_pq_indices(6, p, q) for p in DEFAULT_P for q in DEFAULT_Q})
    print(f"\n## Full trig sweep (n_jobs={n_jobs}, cores available: {os.cpu_count()})\n")
    print(f"distinct index-set sizes per family: {sizes}")
    # [None], not None: None means "not given", which is the default grid
    grids = {"plain": {"stabilize": [None]}, "clip": {"stabilize": ["clip"]}, "default grid": {}}
    for label, grid_kw in grids.items():
        t0, c0 = time.perf_counter(), time.process_time()
        res = sweep(
            train,
            val,
            families=FAMILIES,
            p=DEFAULT_P,
            q=DEFAULT_Q,
            trig=[2],
            family_params={"jacobi": {"a": 5, "b": 3}},
            n_jobs=n_jobs,
            progress=False,
            **grid_kw,
        )
        wall = time.perf_counter() - t0
        cpu = f", CPU {time.process_time() - c0:.2f} s" if n_jobs == 1 else ""
        status = {
            s: sum(r["status"] == s for r in res.table)
            for s in ("ok", "unstable", "diverged", "unchecked", "error")
        }
        n_fit = len({fit_key(i, c) for i, c in enumerate(res.configs)})
        print(
            f"\n{label}: {len(res.rows)} grid points, {res.n_fits} candidates "
            f"({n_fit} fits: the clipping margins share one), wall {wall:.2f} s{cpu}; "
            f"status {status} "
            "(unchecked: the stress rollouts run in the order of the validation error until one "
            "passes)"
        )
        if res.best is None:
            print("no stable model")
            continue
        b = res.best_row
        sc = res.best.score(test)
        print(
            f"selected on validation: {b['family']} p={b['p']} q={b['q']} d={b['n_final']} "
            f"ρ={b['spectral_radius']:.4f}; validation ε={b['val_mean_abs']:.4f} "
            f"ε_M={b['val_max_abs']:.4f}; held-out test ε={sc['mean_abs']:.4f} "
            f"ε_M={sc['max_abs']:.4f}"
        )
        per_family = {}  # best validation ε per family among the rows not rejected
        for r in res.table:
            if r["status"] in ("ok", "unchecked") and (
                r["family"] not in per_family
                or r["val_mean_abs"] < per_family[r["family"]]["val_mean_abs"]
            ):
                per_family[r["family"]] = r
        print("\n| family | p | q | d | validation ε | ε_M | ρ | status |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for fam, r in per_family.items():
            print(
                f"| {fam} | {r['p']} | {r['q']} | {r['n_final']} | {r['val_mean_abs']:.4f} | "
                f"{r['val_max_abs']:.4f} | {r['spectral_radius']:.4f} | {r['status']} |"
            )


def _rollout(model: PQEDMD, A: np.ndarray, B: np.ndarray, x0: np.ndarray, u: np.ndarray):
    """Open-loop ``C z_k`` of the lifted pair ``(A, B)`` from ``x0``, shape (T+1, n)."""
    return linear_rollout(model.lift(x0)[None], np.asarray(u)[None], A, B, model.C_)[0]


def _errors(model, A, B, trajs) -> tuple[float, float]:
    errs = []
    for s, u, _ in trajs:
        xh = _rollout(model, A, B, s[0], u)
        if not np.all(np.isfinite(xh)):
            return np.inf, np.inf
        errs.append(np.abs(xh - s))
    e = np.concatenate(errs)
    return float(e.mean()), float(e.max())


def stability_table(train: list, val: list, long: list) -> None:
    """Plain least squares vs :func:`stability.stable_fit` on trig Legendre bases."""
    X, Y, U = snapshot_pairs(as_trajectories(train))
    mean_state = np.concatenate([s for s, _, _ in train]).mean(axis=0)
    triv = np.concatenate([np.abs(s - mean_state) for s, _, _ in long])
    print("\n## Stabilisation (trig legendre; 10× rollouts of 2 unseen excitations)\n")
    print(f"reference, the training mean state: 10× ε={triv.mean():.3f} max={triv.max():.3f}")
    print("\n| (p, q) | d | fit | ρ | validation ε | 10× ε | 10× max |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for p, q in [(2, 1.1), (3, 0.9), (3, 1.3), (4, 0.7), (4, 0.9), (5, 0.7)]:
        model = PQEDMD("legendre", p, q, trig=[2]).fit(train)
        c = model.constant_index_
        px, py = model.lift(X), model.lift(Y)
        fits = {"lstsq": (model.A_, model.B_)}
        for method in ("clip", "norm"):
            fits[method] = stability.stable_fit(px, py, U, method=method, constant_index=c)
        for name, (A, B) in fits.items():
            ve, _ = _errors(model, A, B, val)
            le, lm = _errors(model, A, B, long)
            print(
                f"| ({p}, {q}) | {model.n_observables_} | {name} | "
                f"{stability.spectral_radius(A, c):.4f} | {ve:.4g} | {le:.4g} | {lm:.4g} |"
            )


def pruning_table(train: list, val: list) -> None:
    """Validation ε of pruned models: no pruning, eq. (11) as written, the robust variant."""
    print("\n## Pruning variants (validation ε, final basis size)\n")
    print("| family | (p, q) | none | paper | robust | ε̄ paper | ε̄ robust |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for fam in ("hermite", "legendre", "laguerre", "chebyshev_t", "jacobi"):
        kw = {"family_params": {"a": 5, "b": 3}} if fam == "jacobi" else {}
        for p, q in [(2, 1.1), (3, 0.9), (3, 1.3), (4, 0.7), (5, 0.7)]:
            cells, thr = [], []
            for prune in (None, "paper", "robust"):
                m = PQEDMD(fam, p, q, trig=[2], prune=prune, **kw).fit(train)
                cells.append(f"{m.score(val)['mean_abs']:.4g} ({m.n_observables_})")
                if prune:
                    thr.append(f"{m.fit_info_['pruning_threshold']:.3g}")
            print(f"| {fam} | ({p}, {q}) | " + " | ".join(cells + thr) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--stability", action="store_true")
    parser.add_argument("--pruning", action="store_true")
    parser.add_argument("--no-timing", action="store_true", help="skip the fit/predict table")
    parser.add_argument("--no-sweep", action="store_true", help="skip the full trig sweep")
    args = parser.parse_args()
    train = rollouts(5, 222, seed=0)
    val = rollouts(2, 245, seed=1)
    test = rollouts(2, 245, seed=2)
    if not args.no_timing:
        timing_table(train, test)
    if not args.no_sweep:
        full_sweep(train, val, test, args.n_jobs)
    if args.stability:
        stability_table(train, val, rollouts(2, 2450, seed=3))
    if args.pruning:
        pruning_table(train, val)


if __name__ == "__main__":
    main()
