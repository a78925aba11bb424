"""Selection rules for the default grid on development seeds (not the benchmark's 7-11).

Usage::

    python scripts/bench_cv_selection.py                   # seeds 1-3 x 4 protocols
    python scripts/bench_cv_selection.py --seeds 1 --protocols paper --quick

For each protocol and seed of :mod:`koopman_pendulum.bench.protocols` (the same data as
``scripts/bench_vs_pykoop.py``, other seeds): our default grid selected

* ``split``: on the validation rollouts (fitted on the training ones), the default ``sweep``;
* ``split_refit``: that selection refitted on training + validation (it must pass the rule);
* ``split_mirror``: ``split`` with every model given the mirror symmetry
  (``model_kw={"symmetry": MIRROR_SYMMETRY}``: each training rollout fitted with its mirror
  image), added to cells cached without it;
* ``cv_<aggregate>``: by 4-fold cross-validation over training + validation and refitted on
  all of it, the fold errors combined by each of
  :data:`koopman_models.selection.cv.AGGREGATES` (one set of fold sweeps,
  :func:`koopman_models.selection.cv.reselect` for the others).

Printed: test ε per method and cell, whether the 10× rollout stays in the box, and per method
the geometric mean over the cells of its test ε relative to ``cv_mean``, with a 95 % paired
bootstrap interval over the cells, and the cells where it is better / worse. These seeds are
where a selection rule is chosen; the benchmark's seeds only measure it. Resumable: one
``<out>/<protocol>_seed<seed>.json`` per cell (atomic writes).
"""

from __future__ import annotations

from koopman_pendulum.threads import limit_blas_threads

limit_blas_threads(only_before_numpy=False)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from koopman_models.selection.cv import AGGREGATES, cross_validated_sweep, reselect  # noqa: E402
from koopman_pendulum.bench.methods import OURS_KEYS, Fitted, fit_ours  # noqa: E402
from koopman_pendulum.bench.protocols import PROTOCOLS, protocol_data  # noqa: E402
from koopman_pendulum.bench.pykoop_compare import data_box, method_record  # noqa: E402
from koopman_pendulum.reporting import write_json, write_summary  # noqa: E402
from pendulum_env.constants import MIRROR_SYMMETRY  # noqa: E402

METHODS = ("split", "split_refit", "split_mirror", *(f"cv_{a}" for a in AGGREGATES))
FORMAT = 1


def split_mirror(data: dict, *, quick: bool) -> dict:
    """The record of ``split_mirror`` on one cell's ``data`` (:func:`protocol_data`)."""
    train, val = list(data["train"]), list(data["validation"])
    ours, _, _, _ = fit_ours(train, val, quick=quick, n_jobs=1, symmetry=MIRROR_SYMMETRY)
    return method_record(ours, data, data_box(train + val))


def run_cell(proto: str, seed: int, *, folds: int, quick: bool) -> dict:
    """Every method's record on one cell (``method_record``: test ε, bounded 10×, time)."""
    data = protocol_data(proto, seed, quick=quick)
    train, val = list(data["train"]), list(data["validation"])
    box = data_box(train + val)
    ours, refit, _, _ = fit_ours(train, val, quick=quick, n_jobs=1)
    out = {"split": method_record(ours, data, box), "split_refit": method_record(refit, data, box)}
    out["split_mirror"] = split_mirror(data, quick=quick)
    kw = {"p": [2, 3], "q": [1.0]} if quick else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        res = cross_validated_sweep(train + val, folds, trig=[2], n_jobs=1, **kw)
        sweep_time = time.perf_counter() - t0
        for agg in AGGREGATES:
            sel = res if agg == res.aggregate else reselect(res, train + val, aggregate=agg)
            row, model = sel.best_row, sel.best
            fitted = Fitted(
                f"cv_{agg}",
                lambda x0, u, m=model: m.predict(x0, u),
                {**{k: row.get(k) for k in OURS_KEYS if k in row}, "rank": row["rank"]},
                float(row["cv_mean_abs"]),
                sweep_time + (sel.elapsed if sel is not res else 0.0),
            )
            out[f"cv_{agg}"] = method_record(fitted, data, box)
    return out


def _eps(rec: dict, method: str) -> float:
    v = rec[method]["test_mean_abs"]
    return float("inf") if v is None else float(v)  # JSON keeps a non-finite ε as null


def summary(cells: dict[tuple[str, int], dict]) -> str:
    """Markdown: test ε per cell and method, then each method against ``cv_mean``."""
    lines = [
        "| cell | " + " | ".join(METHODS) + " |",
        "| --- |" + " --- |" * len(METHODS),
    ]
    for (proto, seed), rec in cells.items():
        vals = [f"{_eps(rec, m):.3g}" + ("" if rec[m]["bounded_10x"] else " (unb.)")
                for m in METHODS]  # fmt: skip
        lines.append(f"| {proto} {seed} | " + " | ".join(vals) + " |")
    logs = np.log([[_eps(rec, m) for m in METHODS] for rec in cells.values()])
    ref = logs[:, METHODS.index("cv_mean")]
    lines += [
        "",
        "| method | test ε / cv_mean's (geometric mean [95 % CI]) | better | worse | bounded |",
        "| --- | --- | --- | --- | --- |",
    ]
    rng = np.random.default_rng(0)  # paired bootstrap over the cells
    picks = rng.integers(0, len(cells), (20_000, len(cells)))
    for j, m in enumerate(METHODS):
        d = logs[:, j] - ref
        with np.errstate(invalid="ignore"):
            lo, hi = np.exp(np.quantile(d[picks].mean(axis=1), [0.025, 0.975]))
        n_bounded = sum(rec[m]["bounded_10x"] for rec in cells.values())
        lines.append(
            f"| {m} | {np.exp(d.mean()):.3f} [{lo:.3f}, {hi:.3f}] | {int(np.sum(d < -1e-9))} | "
            f"{int(np.sum(d > 1e-9))} | {n_bounded}/{len(cells)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--protocols", nargs="+", choices=PROTOCOLS, default=list(PROTOCOLS))
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("results/bench_cv_selection"))
    ap.add_argument("--quick", action="store_true", help="tiny data and grid (tests)")
    ap.add_argument("--force", action="store_true", help="recompute cached cells")
    args = ap.parse_args(argv)
    if args.folds < 2:
        ap.error(f"--folds must be at least 2, got {args.folds}")
    cells = {}
    for seed in args.seeds:
        for proto in args.protocols:
            path = args.out / f"{proto}_seed{seed}.json"
            rec = json.loads(path.read_text()) if path.exists() and not args.force else None
            if rec is not None and (rec.get("quick"), rec.get("format"), rec.get("folds")) != (
                args.quick, FORMAT, args.folds,
            ):  # fmt: skip
                rec = None
            if rec is None:
                methods = run_cell(proto, seed, folds=args.folds, quick=args.quick)
                rec = {"quick": args.quick, "format": FORMAT, "folds": args.folds, **methods}
                write_json(path, rec)
            elif "split_mirror" not in rec:  # a cell cached without this method: add it
                data = protocol_data(proto, seed, quick=args.quick)
                rec["split_mirror"] = split_mirror(data, quick=args.quick)
                write_json(path, rec)
                rec = json.loads(path.read_text())
            cells[proto, seed] = rec
            print(proto, seed, *(f"{m} {_eps(rec, m):.3g}" for m in METHODS), flush=True)
    table = summary(cells)
    write_summary(args.out, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
