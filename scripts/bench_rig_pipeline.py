"""From a CSV log to ``controller.json`` in two commands: wall time of each, for a 10,000-row log.

Writes a log of the nominal simulator (20 episodes of 500 samples, columns ``t, ep, x, theta,
u``, θ = 0 upright; the resonant large-swing excitation of
:mod:`pendulum_env.resonant_excitation`), then times, as a user runs them::

    koopman-pendulum fit LOG --time t --episode ep --states x,theta --inputs u --angles theta
        --estimate-velocities --out DIR
    koopman-pendulum lqr --model DIR/model.npz --track-limit 0.5 --out DIR2

each as a new process (``python -m koopman_pendulum.cli``, interpreter start and imports
included), ``--repeat`` times; prints every wall time and CPU time (user + system) and the
median totals.

Run: ``nice python scripts/bench_rig_pipeline.py [--rows 10000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_log(path: Path, rows: int, seed: int = 0) -> None:
    """A CSV log of about ``rows`` samples (episodes of the resonant excitation)."""
    from pendulum_env.dynamics import CartPendulumParams
    from pendulum_env.resonant_excitation import resonant_hanging_log

    rolls, info = resonant_hanging_log(CartPendulumParams(), 0.5, 1, seed=seed)
    n_ep = -(-rows // info["steps"])
    rolls, _ = resonant_hanging_log(CartPendulumParams(), 0.5, n_ep, seed=seed)
    lines = ["t,ep,x,theta,u"]
    count = 0
    for ep, (states, inputs, dt) in enumerate(rolls):
        for k in range(len(inputs)):
            if count == rows:
                break
            x, theta, u = float(states[k, 0]), float(states[k, 2]), float(inputs[k, 0])
            lines.append(f"{k * dt:.4f},{ep},{x!r},{theta!r},{u!r}")
            count += 1
    path.write_text("\n".join(lines) + "\n")


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the child) [s] of a command: the CPU time does
    not grow with the other jobs on a shared machine."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-800:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return elapsed, cpu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cli = [sys.executable, "-m", "koopman_pendulum.cli"]
    totals = []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "runs.csv"
        write_log(log, args.rows)
        print(f"log: {args.rows} rows, {log.stat().st_size / 1e6:.2f} MB")
        for r in range(args.repeat):
            fit_dir, lqr_dir = Path(tmp) / f"fit{r}", Path(tmp) / f"rig{r}"
            t_fit = timed([*cli, "fit", str(log), "--time", "t", "--episode", "ep", "--states",
                           "x,theta", "--inputs", "u", "--angles", "theta",
                           "--estimate-velocities", "--out", str(fit_dir)])  # fmt: skip
            t_lqr = timed([*cli, "lqr", "--model", str(fit_dir / "model.npz"), "--track-limit",
                           "0.5", "--out", str(lqr_dir)])  # fmt: skip
            totals.append((t_fit[0] + t_lqr[0], t_fit[1] + t_lqr[1]))
            print(f"run {r}: wall fit {t_fit[0]:.2f} s + lqr {t_lqr[0]:.2f} s; CPU fit "
                  f"{t_fit[1]:.2f} s + lqr {t_lqr[1]:.2f} s", flush=True)  # fmt: skip
    wall, cpu = np.median(np.array(totals), axis=0)
    print(f"median total over {len(totals)} runs: wall {wall:.2f} s, CPU {cpu:.2f} s "
          "(target < 10 s); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")  # fmt: skip


if __name__ == "__main__":
    main()
