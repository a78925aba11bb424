"""Benchmark: our default sweep against pykoop's best and a linear DMD, same data, ≥ 5 seeds.

Usage::

    python scripts/bench_vs_pykoop.py                        # 5 seeds × 4 protocols
    python scripts/bench_vs_pykoop.py --seeds 7 8 --protocols paper resonant
    python scripts/bench_vs_pykoop.py --quick --seeds 0      # tiny problem (the tests)

Protocols: :mod:`koopman_pendulum.bench.protocols`; methods and their selection (validation
rollouts only): :mod:`koopman_pendulum.bench.methods`; scores and the 10× rollout rule:
:mod:`koopman_pendulum.bench.pykoop_compare`. Needs pykoop (``pip install pykoop``).

Resumable: each seed × protocol is written to ``<out>/<protocol>_seed<seed>.json`` (atomic
writes) and skipped when it exists (``--force`` recomputes). Prints one line per case and the
summary tables (markdown: per protocol as selected, per protocol refitted on training +
validation, and one row per case), also written to ``<out>/summary.md``.
"""

from __future__ import annotations

import os

# One BLAS thread per process (set before numpy loads): small fits, the sweep's workers
# inherit it and its table does not depend on the thread count.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from koopman_pendulum.bench.protocols import PROTOCOLS, protocol_data  # noqa: E402
from koopman_pendulum.bench.pykoop_compare import (  # noqa: E402
    METHODS,
    REFIT_METHODS,
    cell_markdown,
    run_case,
    subgrid_markdown,
    summary_markdown,
)
from koopman_pendulum.reporting import write_json, write_text  # noqa: E402

DEFAULT_SEEDS = (7, 8, 9, 10, 11)
#: Version of a cached case's layout (older files are recomputed): 2 adds the refitted methods,
#: 3 the sub-grids, 4 angles on the circle in the 10× rule (θ wrapped).
CASE_FORMAT = 4


def case_line(case: dict) -> str:
    """Printed lines: per method test ε / ε_M, bounded, time; then the ratios (as selected, and
    refitted on training + validation)."""
    lines = []
    for names, suffix in ((METHODS, ""), (REFIT_METHODS, "_refit")):
        parts = [f"{case['protocol']:>8} seed {case['seed']:>3}{suffix:>6}"]
        for name in names:
            r = case["methods"][name]
            parts.append(
                f"{name} ε {r['test_mean_abs']:.3g} ε_M {r['test_max_abs']:.3g} "
                f"{'bounded' if r['bounded_10x'] else 'OUT'} {r['fit_time']:.1f}s"
            )
        ratio = case["ratio" + suffix]
        parts.append(f"ours/pykoop {ratio:.2f}" if ratio is not None else "ours/pykoop —")
        parts.append(f"ours/dmd {case['ratio_dmd' + suffix]:.2f}")
        lines.append(" | ".join(parts))
    return "\n".join(lines)


def run(seeds, protocols, out: Path, *, quick: bool, force: bool, n_jobs: int) -> list[dict]:
    """Run (or load) every case; returns them in protocol, seed order."""
    cases = []
    for proto in protocols:
        for seed in seeds:
            path = out / f"{proto}_seed{seed}.json"
            if path.exists() and not force:
                case = json.loads(path.read_text())
                if case.get("quick") == quick and case.get("format") == CASE_FORMAT:
                    cases.append(case)
                    print(case_line_safe(case), "(cached)", flush=True)
                    continue
            data = protocol_data(proto, seed, quick=quick)
            case = {
                "protocol": proto,
                "seed": seed,
                "quick": quick,
                "format": CASE_FORMAT,
                **run_case(data, quick=quick, n_jobs=n_jobs),
            }
            write_json(path, case)
            case = json.loads(path.read_text())  # the stored form (inf -> None)
            cases.append(case)
            print(case_line_safe(case), flush=True)
    return cases


def case_line_safe(case: dict) -> str:
    """:func:`case_line` with JSON's None (non-finite) shown as inf."""
    for r in case["methods"].values():
        for k in ("test_mean_abs", "test_max_abs", "long_max_dev", "val_mean_abs"):
            if r.get(k) is None:
                r[k] = float("inf")
    for k in ("ratio_dmd", "ratio_dmd_refit"):
        if case.get(k) is None:
            case[k] = float("nan")
    return case_line(case)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--protocols", nargs="+", choices=PROTOCOLS, default=list(PROTOCOLS))
    ap.add_argument("--out", type=Path, default=Path("results/bench_vs_pykoop"))
    ap.add_argument("--quick", action="store_true", help="tiny data and grids (tests)")
    ap.add_argument("--force", action="store_true", help="recompute cached cases")
    ap.add_argument("--n-jobs", type=int, default=2)
    args = ap.parse_args(argv)
    cases = run(
        args.seeds, args.protocols, args.out, quick=args.quick, force=args.force, n_jobs=args.n_jobs
    )
    for c in cases:
        case_line_safe(c)
    table = "\n".join(
        [
            "As selected (every method fitted on the training rollouts):\n",
            summary_markdown(cases),
            "Refitted on training + validation after the selection:\n",
            summary_markdown(cases, refit=True),
            "Per case:\n",
            cell_markdown(cases),
            "Smaller grids (the sweep's rule on a subset of the default grid's rows):\n",
            subgrid_markdown(cases),
        ]
    )
    write_text(args.out / "summary.md", table)
    print()
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
