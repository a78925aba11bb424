"""Surrogate-trained policies on their surrogate and on the real env (the sim-to-real gap).

Usage::

    python scripts/rl_surrogate_gap.py --out results/rl_full --task balance
    python scripts/rl_surrogate_gap.py --out results/rl_full --methods koopman_relift_ppo

Reads the finished surrogate units of an ``koopman-pendulum rl --out`` folder (their final
policies and models; :mod:`koopman_pendulum.rl.surrogate_gap`), prints one row per unit and
writes ``<out>/<task>_surrogate_gap.json``, ``.md`` and ``.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from koopman_pendulum.reporting import write_json, write_text
from koopman_pendulum.rl.config import SURROGATE_METHODS, TASKS
from koopman_pendulum.rl.surrogate_gap import gap_markdown, plot_gap, surrogate_gap


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the rl output folder")
    ap.add_argument("--task", choices=TASKS, default="balance")
    ap.add_argument("--methods", nargs="+", choices=list(SURROGATE_METHODS),
                    default=list(SURROGATE_METHODS))  # fmt: skip
    ap.add_argument("--episodes", type=int, default=5)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    if not (args.out / "units").is_dir():
        ap.error(f"{args.out} has no units folder (the --out of koopman-pendulum rl)")

    def progress(row: dict) -> None:
        print(f"{row['unit']}: surrogate {row['surrogate_return']:.1f}, "
              f"real {row['real_return']:.1f}", flush=True)  # fmt: skip

    rows = surrogate_gap(args.out, args.task, args.methods, episodes=args.episodes, on_row=progress)
    if not rows:
        ap.error(f"no finished surrogate units with policy and model in {args.out}")
    stem = args.out / f"{args.task}_surrogate_gap"
    write_json(stem.with_suffix(".json"), rows)
    table = gap_markdown(rows)
    write_text(stem.with_suffix(".md"), table)
    plot_gap(rows, stem.with_suffix(".png"), task=args.task)
    print()
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
