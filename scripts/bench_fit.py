"""Benchmark of ``koopman-pendulum fit`` on a 10,000-row log from the simulator.

Makes a rig-like log (20 episodes × 500 samples of the paper's excitation, read through the
default encoders: cart position and angle only, quantized and noisy) as CSV, then times
``python -m koopman_pendulum.cli fit LOG --estimate-velocities ...`` end to end in a subprocess
(imports included) and prints the wall time. ``--rows`` changes the size, ``--keep DIR`` keeps
the log and outputs.

    python scripts/bench_fit.py            # prints e.g. "fit on 10000 rows: 3.1 s"
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def make_log(path: Path, rows: int, samples: int = 500, seed: int = 0) -> Path:
    """A CSV log ``t, ep, x, theta, u`` of ``rows`` rows (encoder readings, no velocities)."""
    from pendulum_env.datasets import collect_excitation_rollouts

    n_episodes = max(1, rows // samples)
    rollouts = collect_excitation_rollouts(
        n_episodes, samples - 1, seed=seed, measurement="encoder"
    )
    blocks = []
    for ep, r in enumerate(rollouts):
        n = len(r.measurements)
        u = np.append(r.inputs[:, 0], 0.0)  # the last row's command is not used
        t = np.arange(n) * r.dt
        blocks.append(np.column_stack([t, np.full(n, ep), r.measurements, u]))
    table = np.concatenate(blocks)
    np.savetxt(path, table, delimiter=",", header="t,ep,x,theta,u", comments="", fmt="%.9g")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=10_000)
    parser.add_argument("--keep", type=Path, help="folder for the log and outputs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log = make_log(folder / "log.csv", args.rows)
        n_rows = sum(1 for _ in log.open()) - 1
        cmd = [
            sys.executable, "-m", "koopman_pendulum.cli", "fit", str(log),
            "--time", "t", "--episode", "ep", "--states", "x,theta", "--inputs", "u",
            "--angles", "theta", "--estimate-velocities", "--out", str(folder / "fit"),
        ]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        print(proc.stdout.strip() or proc.stderr.strip())
        print(f"fit on {n_rows} rows: {wall:.1f} s (whole command, imports included)")
        return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
