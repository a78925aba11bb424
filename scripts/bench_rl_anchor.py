"""Sanity anchor: env steps for the project's PPO / SAC to reach a return of 950 on MuJoCo
``InvertedPendulum-v5`` (target: SAC ≤ 25 k, PPO ≤ 35 k on ≥ 4 of 5 seeds).

    python scripts/bench_rl_anchor.py --algos sac ppo --seeds 0 1 2 3 4 --out results/anchor.json

The agents come from :func:`agents.rl.agent.make_agent` with the balance hyperparameters of
:mod:`agents.rl.hyperparams` (see :mod:`koopman_pendulum.rl.anchor`). ``--out`` is resumable: each
(algorithm, seed) is written when it finishes and skipped on a rerun (``--force`` recomputes).
Needs the ``bench`` extra (``gymnasium[mujoco]``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from koopman_pendulum.threads import limit_blas_threads

#: Issue 12 targets [env steps to 950].
TARGETS = {"sac": 25_000, "ppo": 35_000}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--algos", nargs="+", default=["sac", "ppo"], choices=["sac", "ppo"])
    p.add_argument(
        "--variant",
        default="project",
        choices=["project", "zoo", "gamma"],
        help="hyperparameters: the balance entry; PPO with rl-zoo3's InvertedPendulum values; "
        "PPO with only the zoo's gamma",
    )
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument(
        "--max-steps", type=int, help="training cap per run (default: sac 30000, ppo 50000)"
    )
    p.add_argument("--eval-freq", type=int, default=1000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    p.add_argument("--threshold", type=float, default=950.0, help="evaluation return to reach")
    p.add_argument("--out", type=Path, default=Path("results/rl_anchor.json"), help="JSON file")
    p.add_argument("--force", action="store_true", help="recompute runs already in --out")
    p.add_argument("--torch-threads", type=int, default=1)
    return p.parse_args(argv)


def table(runs: dict[str, dict[str, dict]], algos: list[str], seeds: list[int]) -> str:
    """Markdown table: steps to the threshold per algorithm and seed, and the target count."""
    lines = [
        "| algorithm | " + " | ".join(f"seed {s}" for s in seeds) + " | median | ≤ target |",
        "|---" * (len(seeds) + 3) + "|",
    ]
    for algo in algos:
        got = [runs.get(algo, {}).get(str(s)) for s in seeds]
        steps = [None if r is None else r["steps_to_threshold"] for r in got]
        cells = [
            "–" if r is None else ("> cap" if n is None else str(n))
            for r, n in zip(got, steps, strict=True)
        ]
        reached = sorted(n for n in steps if n is not None)
        median = f"{reached[len(reached) // 2]}" if len(reached) * 2 > len(steps) else "> cap"
        goal = TARGETS[algo.split("_")[0]]
        ok = sum(n is not None and n <= goal for n in steps)
        lines.append(
            f"| {algo} | " + " | ".join(cells) + f" | {median} | {ok}/{len(seeds)} "
            f"(≤ {goal // 1000} k) |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    limit_blas_threads(("OPENBLAS_NUM_THREADS",), only_before_numpy=False)
    import torch

    from koopman_pendulum.reporting import write_json
    from koopman_pendulum.rl.anchor import VARIANTS, steps_to_threshold

    torch.set_num_threads(max(1, args.torch_threads))
    runs: dict[str, dict[str, dict]] = {}
    if args.out.is_file():
        runs = json.loads(args.out.read_text(encoding="utf-8")).get("runs", {})
    # The training cap and the evaluation rule, the same for every run.
    budget = {
        "max_steps": args.max_steps,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "threshold": args.threshold,
    }
    t_start = time.perf_counter()
    labels = []
    for algo in args.algos:
        label = algo if args.variant == "project" else f"{algo}_{args.variant}"
        labels.append(label)
        for seed in args.seeds:
            if str(seed) in runs.get(label, {}) and not args.force:
                print(f"[cached] {label} seed {seed}", flush=True)
                continue
            print(f"[run] {label} seed {seed}", flush=True)
            res = steps_to_threshold(algo, seed, **budget, **VARIANTS[args.variant][algo])
            runs.setdefault(label, {})[str(seed)] = res
            write_json(args.out, {"env": "InvertedPendulum-v5", "runs": runs}, indent=1)
            print(
                f"  steps to {args.threshold:.0f}: {res['steps_to_threshold']} "
                f"(best {res['best_return']:.0f}, {res['train_steps']} steps, "
                f"{res['wall_time']:.0f} s, {res['steps_per_s']:.0f} steps/s)",
                flush=True,
            )
    print(table(runs, labels, args.seeds))
    print(f"wall time {time.perf_counter() - t_start:.0f} s; results in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
