"""Benchmark of ``koopman-pendulum fit`` on a 10,000-row log from the simulator.

Makes a rig-like log (20 episodes × 500 samples of the paper's excitation, read through the
default encoders: cart position and angle only, quantized and noisy) as CSV, then times
``python -m koopman_pendulum.cli fit LOG --estimate-velocities ...`` end to end in a subprocess
(imports included) and prints the wall time. ``--rows`` changes the size, ``--keep DIR`` keeps
the log and outputs.

    python scripts/bench_fit.py            # prints e.g. "fit on 10000 rows: 3.1 s"

``--scaling 1e4,1e5,1e6,1e7`` prints the scaling table instead: for each size a log made on the
fly (``--distinct`` simulated episodes of 500 samples, repeated under new episode labels up to
the size, written in chunks to a temporary folder and deleted after its fits), fitted by the
default command (``--fit-mode auto``) and, up to ``--memory-up-to`` rows, by ``--fit-mode
memory`` beside it; wall time, CPU time (user + system: less sensitive to a loaded machine) and
peak RSS of each command (``/usr/bin/time``), and where the rollouts were held (in memory, or
in the temporary store of a long log). ``--reader 1e5,1e6,2e6`` prints the peak RSS of reading
the log alone (no fit) and the bytes per row it grows by.
"""

from __future__ import annotations

import argparse
import json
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


def make_tiled_log(path: Path, rows: int, distinct: int, samples: int = 500) -> Path:
    """A CSV log of ``rows`` rows: ``distinct`` simulated episodes repeated under new episode
    labels (time restarting per episode), written chunk by chunk (never all rows in memory)."""
    from pendulum_env.datasets import collect_excitation_rollouts

    rollouts = collect_excitation_rollouts(distinct, samples - 1, seed=0, measurement="encoder")
    episodes = []
    for r in rollouts:
        n = len(r.measurements)
        u = np.append(r.inputs[:, 0], 0.0)
        episodes.append(np.column_stack([np.arange(n) * r.dt, r.measurements, u]))
    with path.open("w") as fh:
        fh.write("t,ep,x,theta,u\n")
        written, ep = 0, 0
        while written < rows:
            block = episodes[ep % distinct][: rows - written]
            table = np.column_stack([block[:, :1], np.full(len(block), ep), block[:, 1:]])
            np.savetxt(fh, table, delimiter=",", fmt="%.9g")
            written += len(block)
            ep += 1
    return path


def timed_fit(log: Path, out: Path, mode: str) -> dict:
    """Wall, CPU and peak RSS of ``koopman-pendulum fit LOG --fit-mode MODE`` (a subprocess)."""
    cmd = [
        "/usr/bin/time", "-f", "TIME %e %U %S %M", sys.executable, "-m", "koopman_pendulum.cli",
        "fit", str(log), "--time", "t", "--episode", "ep", "--states", "x,theta", "--inputs",
        "u", "--angles", "theta", "--estimate-velocities", "--fit-mode", mode, "--out",
        str(out), "--force",
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("TIME ")]
    if proc.returncode != 0 or not line:
        return {"status": f"exit {proc.returncode}: {proc.stderr.strip()[-200:]}"}
    wall, user, system, kb = (float(v) for v in line[-1].split()[1:])
    fit = json.loads((out / "fit.json").read_text())
    return {
        "status": "ok",
        "wall": wall,
        "cpu": user + system,
        "peak_mb": kb / 1024,
        "how": fit["data"].get("fit", {}).get("mode", "?"),
        "held": "store" if "store" in fit["data"].get("held", "") else "memory",
        "test": fit["test"]["mean_abs"],
        "selected": f"p={fit['selected']['p']} q={fit['selected']['q']} "
        f"{fit['selected'].get('stabilize')}",
    }


#: The reader alone (``--reader``): ``load_data`` of the fit job's arguments, with the job's
#: scratch (a long log spilled to temporary files, as the command does), in a subprocess.
LOAD_ONLY = (
    "import contextlib, sys; from koopman_pendulum.cli import build_parser; "
    "from koopman_pendulum.fit.config import DEFAULT; "
    "from koopman_pendulum.fit.stages import load_data; "
    "scratch = contextlib.ExitStack(); "
    "d = load_data(build_parser().parse_args(sys.argv[1:]), DEFAULT, scratch); "
    "print(d.summary['snapshot_pairs'], d.summary['held']); scratch.close()"
)


def reader_table(sizes: list[int], distinct: int) -> int:
    """Peak RSS of reading, checking, splitting and Kalman-filtering a log of each size (no
    fit), and the bytes per row above the smallest size: a log held in memory shows its
    rollouts' 40 bytes per row (4 estimated states and 1 input as float64) and the readings';
    a log spilled to temporary files (above the fit's in-memory limit) a few per episode."""
    print("| rows | wall [s] | CPU [s] | peak RSS [MB] | bytes per row above the first |")
    print("| --- | --- | --- | --- | --- |", flush=True)
    first = None
    for rows in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            log = make_tiled_log(Path(tmp) / "log.csv", rows, distinct)
            cmd = [
                "/usr/bin/time", "-f", "TIME %e %U %S %M", sys.executable, "-c", LOAD_ONLY,
                "fit", str(log), "--time", "t", "--episode", "ep", "--states", "x,theta",
                "--inputs", "u", "--angles", "theta", "--estimate-velocities",
            ]  # fmt: skip
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        line = [ln for ln in proc.stderr.splitlines() if ln.startswith("TIME ")]
        if proc.returncode != 0 or not line:
            print(f"| {rows:,} | exit {proc.returncode}: {proc.stderr.strip()[-200:]} | | | |")
            continue
        wall, user, system, kb = (float(v) for v in line[-1].split()[1:])
        first = first or (rows, kb)
        per_row = (kb - first[1]) * 1024 / (rows - first[0]) if rows > first[0] else float("nan")
        print(
            f"| {rows:,} | {wall:.1f} | {user + system:.1f} | {kb / 1024:.0f} | {per_row:.0f} |",
            flush=True,
        )
    return 0


def scaling_table(sizes: list[int], distinct: int, memory_up_to: int) -> int:
    """Print the scaling table (markdown) of ``sizes`` rows, one line per size as it ends."""
    print(
        "| rows | command | fit | rollouts | wall [s] | CPU [s] | peak RSS [MB] | test ε | "
        "selected |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |", flush=True)
    for rows in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            log = make_tiled_log(Path(tmp) / "log.csv", rows, distinct)
            modes = ["auto"] + (["memory"] if rows <= memory_up_to else [])
            for mode in modes:
                r = timed_fit(log, Path(tmp) / f"fit-{mode}", mode)
                if r["status"] != "ok":
                    print(f"| {rows:,} | --fit-mode {mode} | {r['status']} | | | | | | |")
                    continue
                print(
                    f"| {rows:,} | --fit-mode {mode} | {r['how']} | {r['held']} | "
                    f"{r['wall']:.1f} | {r['cpu']:.1f} | {r['peak_mb']:.0f} | {r['test']:.4g} | "
                    f"{r['selected']} |",
                    flush=True,
                )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=10_000)
    parser.add_argument("--keep", type=Path, help="folder for the log and outputs")
    parser.add_argument("--scaling", help="comma-separated row counts, e.g. 1e4,1e5,1e6,1e7")
    parser.add_argument("--reader", help="row counts: peak RSS of reading the log alone")
    parser.add_argument("--distinct", type=int, default=40, help="simulated episodes (tiled)")
    parser.add_argument("--memory-up-to", type=float, default=1e6, help="in-memory fit up to")
    args = parser.parse_args()
    if args.reader:
        return reader_table([int(float(v)) for v in args.reader.split(",")], args.distinct)
    if args.scaling:
        sizes = [int(float(v)) for v in args.scaling.split(",")]
        return scaling_table(sizes, args.distinct, int(args.memory_up_to))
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
