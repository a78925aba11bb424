"""Benchmark: our default sweep against pykoop's best and a linear DMD, same data, ≥ 5 seeds.

Usage::

    python scripts/bench_vs_pykoop.py                        # 5 seeds × 4 protocols
    python scripts/bench_vs_pykoop.py --seeds 7 8 --protocols paper resonant
    python scripts/bench_vs_pykoop.py --quick --seeds 0      # tiny problem (the tests)
    python scripts/bench_vs_pykoop.py --cv 4                 # also 4-fold cross-validated
    python scripts/bench_vs_pykoop.py --symmetry mirror --out results/bench_mirror

Protocols: :mod:`koopman_pendulum.bench.protocols`; methods and their selection (validation
rollouts only): :mod:`koopman_pendulum.bench.methods`; scores and the 10× rollout rule:
:mod:`koopman_pendulum.bench.pykoop_compare`. Needs pykoop (``pip install pykoop``).

Resumable: each seed × protocol is written to ``<out>/<protocol>_seed<seed>.json`` (atomic
writes) and skipped when it exists (``--force`` recomputes). Prints one line per case and the
summary tables (markdown: per protocol as selected, per protocol refitted on training +
validation, and one row per case), also written to ``<out>/summary.md``.

``--cv K`` adds every method selected by K-fold cross-validation over the training + validation
rollouts and refitted on all of them (:mod:`koopman_pendulum.bench.cross_validation`), cached
in ``<out>/<protocol>_seed<seed>_cv<K>.json``, with its own table and ratios
(``--cv-refit-only``: the cross-validated sweep judges only its refit, ``..._cv<K>r.json``;
``--cv-aggregate A``: every method's fold errors combined by ``A`` instead of their mean,
``..._cv<K>_<A>.json``). The baselines' fold errors, which depend on neither, are cached once
per case in ``..._cv<K>_folds.json``.

``--symmetry mirror`` gives every method (ours, pykoop, DMD; every fit, the refits and each
cross-validation fold's training part) the training rollouts together with their mirror images
(x, v, θ, ω, u) -> -(x, v, θ, ω, u) (:mod:`koopman_models.fit.symmetry`); validation and test
rollouts stay as they are. Its cases record ``"symmetry": "mirror"`` (keep them in another
``--out``).
"""

from __future__ import annotations

from koopman_pendulum.threads import limit_blas_threads

# One BLAS thread per process (set before numpy loads): small fits, the sweep's workers
# inherit it and its table does not depend on the thread count.
limit_blas_threads(only_before_numpy=False)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from koopman_models.selection.cv import AGGREGATES  # noqa: E402
from koopman_pendulum.bench.cross_validation import (  # noqa: E402
    CV_SUFFIX,
    baseline_fold_errors,
    run_cv_case,
)
from koopman_pendulum.bench.protocols import PROTOCOLS, protocol_data  # noqa: E402
from koopman_pendulum.bench.pykoop_compare import (  # noqa: E402
    CASE_FORMAT,
    METHODS,
    cell_markdown,
    run_cell,
    subgrid_markdown,
    summary_markdown,
)
from koopman_pendulum.bench.variants import OURS_VARIANTS, run_variants  # noqa: E402
from koopman_pendulum.reporting import write_json, write_summary  # noqa: E402
from koopman_pendulum.rl.distributed import SchedulerUnavailable, run_units  # noqa: E402
from pendulum_env.constants import MIRROR_SYMMETRY  # noqa: E402

DEFAULT_SEEDS = (7, 8, 9, 10, 11)
#: ``--symmetry``: the prior every method's fit is given (the same mirrored data for all).
SYMMETRIES = {"none": None, "mirror": MIRROR_SYMMETRY}


def case_line(case: dict, suffixes: tuple[str, ...] = ("", "_refit")) -> str:
    """Printed lines: test ε / ε_M, bounded and time of ours, of every pykoop method and of
    DMD; then the ratios to the best pykoop method and DMD (as selected, and refitted on
    training + validation; ``suffixes``: which of them, e.g. ``("_cv",)``), and for the
    selection the CPU seconds and whether ours leads on pykoop's own score."""
    lines = []
    for suffix in suffixes:
        parts = [f"{case['protocol']:>8} seed {case['seed']:>3}{suffix:>6}"]
        for method in METHODS:
            r = case["methods"].get(method + suffix)
            if r is None:
                continue
            parts.append(
                f"{method} ε {r['test_mean_abs']:.3g} "
                f"{'bounded' if r['bounded_10x'] else 'OUT'} {r['fit_time']:.1f}s"
            )
        ratio = case["ratio" + suffix]
        parts.append(f"ours/best pykoop {ratio:.2f}" if ratio is not None else "ours/pykoop —")
        parts.append(f"ours/dmd {case['ratio_dmd' + suffix]:.2f}")
        if suffix == "" and "cpu" in case:
            cpu = case["cpu"]
            ours = "—" if cpu["ours"] is None else f"{cpu['ours']:.1f}"
            parts.append(f"CPU ours {ours}s pykoop grid {cpu['pykoop_grid']:.1f}s")
            parts.append(f"ahead on pykoop score: {case['pykoop_score_ahead']}")
        lines.append(" | ".join(parts))
    return "\n".join(lines)


def _cached(path: Path, quick: bool, force: bool, symmetry: str = "none") -> dict | None:
    """The case stored at ``path`` if it was run the same way (files without ``symmetry`` were
    run without one)."""
    if path.exists() and not force:
        case = json.loads(path.read_text())
        same = case.get("quick") == quick and case.get("format") == CASE_FORMAT
        if same and case.get("symmetry", "none") == symmetry:
            return case
    return None


def run(
    seeds,
    protocols,
    out: Path,
    *,
    quick: bool,
    force: bool,
    n_jobs: int,
    cv: int = 0,
    fold_check: bool = True,
    aggregate: str = "mean",
    symmetry: str = "none",
    scheduler: str | None = None,
    cached_only: bool = False,
) -> list[dict]:
    """Run (or load) every case; returns them in protocol, seed order (with ``cv``: the
    cross-validated records merged into each case; ``symmetry`` "mirror": every method fitted
    on the training rollouts and their mirror images under
    :data:`pendulum_env.constants.MIRROR_SYMMETRY`; ``scheduler``: a Dask scheduler address,
    one task per case not yet cached, as the rl job runs its units; ``cached_only``: the cases
    already on disk, nothing computed)."""
    sym = SYMMETRIES[symmetry]
    cached: dict[tuple[str, int], dict] = {}
    specs = []
    for proto in protocols:
        for seed in seeds:
            case = _cached(out / f"{proto}_seed{seed}.json", quick, force, symmetry)
            if case is not None:
                cached[(proto, seed)] = case
                print(case_line_safe(case), "(cached)", flush=True)
            elif not cached_only:
                specs.append(
                    {"name": f"{proto}_seed{seed}", "protocol": proto, "seed": seed,
                     "quick": quick, "n_jobs": n_jobs, "symmetry": symmetry}
                )  # fmt: skip

    def store(spec: dict, case: dict) -> None:
        path = out / f"{spec['name']}.json"
        write_json(path, case)
        cached[(spec["protocol"], spec["seed"])] = stored = json.loads(path.read_text())
        print(case_line_safe(stored), f"({case.get('worker', 'local')})", flush=True)

    run_units(specs, run_cell, scheduler=scheduler, on_done=store)
    cases = []
    for proto in protocols:
        for seed in seeds:
            if (proto, seed) not in cached:
                continue  # cached_only: not run yet
            case = cached[(proto, seed)]
            case.pop("worker", None)
            data = None
            if cv:
                cv_path = out / f"{proto}_seed{seed}_{cv_tag(cv, fold_check, aggregate)}.json"
                cv_case = _cached(cv_path, quick, force, symmetry)
                if cv_case is None:
                    data = data or protocol_data(proto, seed, quick=quick)
                    reuse = baseline_folds(
                        out, proto, seed, cv, quick=quick, force=force, data=data,
                        symmetry=symmetry,
                    )  # fmt: skip
                    cv_case = {
                        "quick": quick,
                        "format": CASE_FORMAT,
                        "symmetry": symmetry,
                        **run_cv_case(
                            data,
                            folds=cv,
                            quick=quick,
                            n_jobs=n_jobs,
                            fold_check=fold_check,
                            aggregate=aggregate,
                            reuse=reuse,
                            symmetry=sym,
                        ),
                    }
                    cv_case.pop("fold_errors")  # kept once, in folds_path
                    write_json(cv_path, cv_case)
                    cv_case = json.loads(cv_path.read_text())
                case["methods"].update(cv_case["methods"])
                case["ratio" + CV_SUFFIX] = cv_case["ratio" + CV_SUFFIX]
                case["ratio_dmd" + CV_SUFFIX] = cv_case["ratio_dmd" + CV_SUFFIX]
                print(case_line_safe(case, suffixes=(CV_SUFFIX,)), flush=True)
            cases.append(case)
    return cases


def cv_tag(cv: int, fold_check: bool = True, aggregate: str = "mean") -> str:
    """File tag of a cross-validated case: ``cv<K>`` (+ ``r``: only the refit on all rollouts
    judged; + ``_<aggregate>`` unless the mean)."""
    return f"cv{cv}{'' if fold_check else 'r'}{'' if aggregate == 'mean' else '_' + aggregate}"


def folds_path(out: Path, proto: str, seed: int, cv: int) -> Path:
    """Cache of the baselines' fold errors of a case (:func:`baseline_fold_errors`): they depend
    on neither the aggregate nor the per-fold check, so every ``cv<K>*`` case shares them."""
    return out / f"{proto}_seed{seed}_cv{cv}_folds.json"


def baseline_folds(
    out: Path,
    proto: str,
    seed: int,
    cv: int,
    *,
    quick: bool,
    force: bool = False,
    data=None,
    symmetry: str = "none",
) -> dict:
    """The baselines' fold errors of a case, read from :func:`folds_path` or computed there."""
    path = folds_path(out, proto, seed, cv)
    cached = _cached(path, quick, force, symmetry)
    if cached is not None and cached.get("folds") == cv:
        return cached["fold_errors"]
    data = data or protocol_data(proto, seed, quick=quick)
    rollouts = list(data["train"]) + list(data["validation"])
    errors = baseline_fold_errors(rollouts, cv, quick=quick, symmetry=SYMMETRIES[symmetry])
    record = {"quick": quick, "format": CASE_FORMAT, "symmetry": symmetry, "folds": cv}
    write_json(path, {**record, "fold_errors": errors})
    return json.loads(path.read_text())["fold_errors"]


def case_line_safe(case: dict, suffixes: tuple[str, ...] = ("", "_refit")) -> str:
    """:func:`case_line` with JSON's None (non-finite) shown as inf."""
    for r in case["methods"].values():
        for k in ("test_mean_abs", "test_max_abs", "long_max_dev", "val_mean_abs"):
            if r.get(k) is None:
                r[k] = float("inf")
    for k in ("ratio_dmd", "ratio_dmd_refit", "ratio_dmd_cv"):
        if k in case and case[k] is None:
            case[k] = float("nan")
    return case_line(case, suffixes)


def variants_markdown(cases: list[dict], args: argparse.Namespace) -> str:
    """Run (or load) ``args.variants`` on every case; one row per case and variant."""
    lines = [
        "| protocol | seed | variant | ours ε | ours / best pykoop | ours / default | bounded |",
        "|---|---|---|---|---|---|---|",
    ]
    for case in cases:
        path = args.out / f"{case['protocol']}_seed{case['seed']}_variants.json"
        stored = json.loads(path.read_text()) if path.exists() and not args.force else {}
        todo = [v for v in args.variants if v not in stored]
        if todo:
            data = protocol_data(case["protocol"], case["seed"], quick=args.quick)
            stored.update(run_variants(data, case, todo, n_jobs=args.n_jobs))
            write_json(path, stored)
            stored = json.loads(path.read_text())
        lines.append(
            f"| {case['protocol']} | {case['seed']} | default | "
            f"{case['methods']['ours']['test_mean_abs']:.3g} | {case['ratio']:.3g} | 1 | "
            f"{case['methods']['ours']['bounded_10x']} |"
        )
        for v in args.variants:
            r = stored[v]
            lines.append(
                f"| {case['protocol']} | {case['seed']} | {v} | {r['test_mean_abs']:.3g} | "
                f"{r['ratio']:.3g} | {r['ratio_default']:.3g} | {r['bounded_10x']} |"
            )
    return "\n".join(lines) + "\n"


def _run_args(args: argparse.Namespace) -> list[dict]:
    """:func:`run` with the parsed command line."""
    return run(
        args.seeds,
        args.protocols,
        args.out,
        quick=args.quick,
        force=args.force,
        n_jobs=args.n_jobs,
        cv=args.cv,
        fold_check=not args.cv_refit_only,
        aggregate=args.cv_aggregate,
        symmetry=args.symmetry,
        scheduler=args.scheduler,
        cached_only=args.cached_only,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--protocols", nargs="+", choices=PROTOCOLS, default=list(PROTOCOLS))
    ap.add_argument("--out", type=Path, default=Path("results/bench_vs_pykoop"))
    ap.add_argument("--quick", action="store_true", help="tiny data and grids (tests)")
    ap.add_argument("--force", action="store_true", help="recompute cached cases")
    ap.add_argument(
        "--n-jobs",
        type=int,
        default=1,
        help="joblib workers of our sweep per case (1: its CPU seconds are measured)",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler (tcp://host:8786): one task per case on that cluster "
        "(extra: distributed); default: in this process",
    )
    ap.add_argument(
        "--cv", type=int, default=0, metavar="K", help="also K-fold cross-validated (0: off)"
    )
    ap.add_argument(
        "--cv-refit-only",
        action="store_true",
        help="cross-validated sweep without its per-fold stability check (fold_check=False)",
    )
    ap.add_argument(
        "--symmetry",
        choices=tuple(SYMMETRIES),
        default="none",
        help="mirror: every method fitted on the training rollouts and their mirror images "
        "(x, v, θ, ω, u) -> -(x, v, θ, ω, u); use another --out",
    )
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="only the tables of the cases already in --out (nothing computed)",
    )
    ap.add_argument(
        "--variants",
        nargs="+",
        choices=tuple(OURS_VARIANTS),
        default=(),
        help="also these variants of our sweep on every case (development seeds only), "
        "cached in <out>/<protocol>_seed<seed>_variants.json",
    )
    ap.add_argument(
        "--cv-aggregate",
        choices=AGGREGATES,
        default="mean",
        help="how every method's fold errors are combined (koopman_models.selection.cv)",
    )
    args = ap.parse_args(argv)
    if args.cv and args.cv < 2:
        ap.error(f"--cv must be 0 (off) or at least 2 folds, got {args.cv}")
    try:
        cases = _run_args(args)
    except SchedulerUnavailable as exc:
        print(f"bench_vs_pykoop: error: {exc}", file=sys.stderr)
        return 2
    if not cases:
        print(f"bench_vs_pykoop: no case in {args.out}", file=sys.stderr)
        return 0
    for c in cases:
        case_line_safe(c)
    variants = variants_markdown(cases, args) if args.variants else ""
    table = "\n".join(
        [
            *(
                ["Every method fitted on the training rollouts and their mirror images.\n"]
                if args.symmetry == "mirror"
                else []
            ),
            "As selected (every method fitted on the training rollouts):\n",
            summary_markdown(cases),
            "Refitted on training + validation after the selection:\n",
            summary_markdown(cases, refit=True),
            *(
                [
                    f"Selected by {args.cv}-fold cross-validation over training + validation "
                    f"(folds by rollout, fold errors combined by {args.cv_aggregate}), "
                    "refitted on all of it:\n",
                    summary_markdown(cases, suffix=CV_SUFFIX),
                ]
                if args.cv
                else []
            ),
            "Per case:\n",
            cell_markdown(cases),
            "Smaller grids (the sweep's rule on a subset of the default grid's rows):\n",
            subgrid_markdown(cases),
            *(
                ["Variants of our sweep (test ε / best pykoop, / default):\n", variants]
                if variants
                else []
            ),
        ]
    )
    write_summary(args.out, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
