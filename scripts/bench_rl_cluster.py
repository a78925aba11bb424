"""Wall time of ``koopman-pendulum rl --quick`` in one local process and through a Dask
``LocalCluster`` of K single-threaded worker processes, measured in the same run (target:
≤ 150 s through a 2-worker cluster).

    python scripts/bench_rl_cluster.py --workers 2 --repeats 2

Every run starts from an empty output folder (no cached unit), so each time is the whole quick
job: model fits, training and evaluation of every unit. Needs the ``distributed`` extra.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Issue 12 target [s] for the 2-worker cluster.
TARGET_S = 150.0


def time_quick_run(out: Path, *extra: str) -> float:
    """Seconds for one ``rl --quick`` into the empty folder ``out``; raises on a failed run."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "koopman_pendulum.cli", "rl", "--quick", "--no-progress"]
    cmd += ["--out", str(out), *extra]
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        raise RuntimeError(f"rl --quick {' '.join(extra)} failed:\n{run.stderr[-2000:]}")
    return seconds


@contextlib.contextmanager
def quiet_stdout():
    """File descriptor 1 to /dev/null meanwhile, so the worker processes started inside (they
    inherit it) do not print every unit's progress among the timings."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def time_both(workers: int, repeats: int, local_cluster) -> tuple[list[float], list[float]]:
    """``repeats`` quick runs in one process, then as many through a ``local_cluster`` (Dask's
    ``LocalCluster``) of ``workers`` single-threaded processes; each from an empty folder [s]."""
    with tempfile.TemporaryDirectory() as tmp:
        local = [time_quick_run(Path(tmp) / f"local{i}") for i in range(repeats)]
        with (
            quiet_stdout(),
            local_cluster(n_workers=workers, threads_per_worker=1, processes=True) as c,
        ):
            addr = c.scheduler_address
            cluster = [
                time_quick_run(Path(tmp) / f"cluster{i}", "--scheduler", addr)
                for i in range(repeats)
            ]
    return local, cluster


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--workers", type=int, default=2, help="cluster worker processes (1 thread)")
    p.add_argument("--repeats", type=int, default=1, help="runs per backend")
    args = p.parse_args(argv)
    if args.workers < 1 or args.repeats < 1:
        p.error("--workers and --repeats must be at least 1")
    try:
        from distributed import LocalCluster
    except ImportError:
        p.error("needs the distributed extra: pip install -e '.[distributed]'")
    try:
        local, cluster = time_both(args.workers, args.repeats, LocalCluster)
    except RuntimeError as e:  # a failed job: its own message, not a traceback
        print(f"bench_rl_cluster: {e}", file=sys.stderr)
        return 1
    for s in local:
        print(f"local, one process: {s:.1f} s")
    for s in cluster:
        print(f"local cluster, {args.workers} workers x 1 thread: {s:.1f} s")
    print(f"cluster / local (best of {args.repeats} each): {min(cluster) / min(local):.2f}")
    if args.workers == 2:  # the target holds for every run, not only the best
        verdict = "met" if max(cluster) <= TARGET_S else "missed"
        print(f"target <= {TARGET_S:.0f} s through 2 workers: {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
