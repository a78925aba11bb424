"""How many real env steps does the Koopman route save, and what does it cost in control quality?

Run as ``koopman-pendulum rl`` or ``python scripts/rl_compare.py``. For the ``balance`` and
``swingup`` tasks and each seed:

``ppo``, ``sac``
    model-free, trained on the real env (PPO on 4 env copies), evaluated on the real env at
    checkpoints: return against real env steps.
``koopman_ppo``, ``koopman_sac``
    for each data budget ``N``: ``N`` real steps of excitation data
    (:func:`agents.rl.evaluation.collect_model_data`), a model selected with ``sweep``, the same
    agent trained on ``pendulum_env/CartPendulumSurrogate-v0`` for the same number of (surrogate)
    steps, evaluated on the real env; next to it, the model's open-loop error along the agent's
    real closed loop.
``koopman_relift_ppo``, ``koopman_relift_sac``
    the same with the surrogate re-lifting its state every step
    (``KoopmanSurrogateEnv(relift=True)``, ``x̂⁺ = C (A Ψ(x̂) + B u)``): the lifted surrogate
    carries unstable modes the input cannot reach (see :mod:`agents.rl.agent`), on which not even
    the
    LQR that balances the real plant can balance it. Its episodes also end where the state
    leaves the model's data box widened by 25 % (``data_margin``,
    :data:`~koopman_pendulum.rl.config.SURROGATE_DATA_MARGIN`; ``--surrogate-data-margin``).
``koopman_swing_ppo``, ``koopman_swing_sac`` (swing-up)
    the same agents on the re-lifted surrogate of the learned swing-up's final model
    (:func:`agents.learn_swingup` with at most ``N`` real steps, the smallest ``N`` only: it stops
    at its first success), fitted on the data of its own swings, where the excitation models
    have none.
classical
    ``lqr`` (linearized LQR) and ``koopman_lqr`` (LQR on the model of budget ``N``) for balance;
    ``energy_swingup`` (energy pumping + linearized LQR catch) and ``energy_koopman_lqr`` (the
    same pumping, Koopman LQR catch) for swing-up.
model predictive
    ``koopman_mpc``: for balance the constrained Koopman MPC
    (:class:`agents.ConstrainedKoopmanMPC`) on the model of budget ``N``; for swing-up the
    data-driven swing-up :func:`agents.learn_swingup` with at most ``N`` real steps (excitation,
    fits and its MPC episodes), no physical parameter read.

Every evaluation runs :func:`agents.rl.evaluation.evaluate_agent` (SB3 ``evaluate_policy``) on the
same seeded real-env starts. ``--stress`` adds a final evaluation through ``EncoderNoise`` +
``KalmanVelocityEstimator``.

Outputs in ``--out``: ``<task>.png`` (return vs real env steps, mean ± std over seeds, classical
controllers as horizontal lines), ``results.md`` (table), ``results.json`` (everything),
``units/*.json`` (one cached result per (task, method, seed, N): a rerun skips what exists, so
the run can be resumed or run in parts with ``--task`` / ``--method`` / ``--seeds`` / ``--n-real``;
``--force`` recomputes; a unit or model file that is damaged, edited or holds an error is
recomputed, with a warning naming it; see :mod:`koopman_pendulum.rl.cache`), ``policies/``
(saved agents), ``models/`` (the selected Koopman models), ``tb/`` (TensorBoard logs, only if
``tensorboard`` is installed).

``--report-only`` trains nothing: it writes the outputs from the finished units and prints which
units are done, in progress (their checkpoint's step) or still to run, with the nominal time left
(:mod:`koopman_pendulum.rl.progress`), e.g. to follow a long run from another shell.

Ctrl-C stops the run with exit code 130; the finished units stay (every file is written
atomically) and a rerun of the same command resumes.

Sizes in :mod:`koopman_pendulum.rl.config` (``FULL`` / ``QUICK``), the cached units of work in
:mod:`koopman_pendulum.rl.units`, outputs in :mod:`koopman_pendulum.rl.report` and
:mod:`koopman_pendulum.rl.figures`. Heavy imports stay inside the functions so that the CLI's
``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict

from koopman_pendulum.rl.config import (
    TASK_METHODS,
    TASKS,
    budget_for,
)
from koopman_pendulum.rl.options import add_arguments
from koopman_pendulum.threads import limit_blas_threads

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the comparison with ``args`` of :func:`add_arguments`."""
    # The sweep's fits are small; extra BLAS threads only oversubscribe the 2 cores (effective
    # when numpy is not loaded yet; the sweep passes it to its workers in any case).
    limit_blas_threads(("OPENBLAS_NUM_THREADS",), only_before_numpy=False)
    import torch

    from koopman_pendulum.reporting import write_json, write_text
    from koopman_pendulum.rl.distributed import SchedulerUnavailable, run_rl_units
    from koopman_pendulum.rl.figures import plot, plot_failures, plot_profiles
    from koopman_pendulum.rl.progress import progress_table, run_status
    from koopman_pendulum.rl.report import markdown, summarize
    from koopman_pendulum.rl.statistics import add_statistics, route_ratios
    from koopman_pendulum.rl.units import Runner

    torch.set_num_threads(max(1, int(args.torch_threads)))
    budget = budget_for(args)
    tasks = tuple(t for t in TASKS if t in args.task)
    methods = tuple(args.method)
    report_only = getattr(args, "report_only", False)
    if report_only and (args.force or getattr(args, "scheduler", None)):
        print(
            "koopman-pendulum rl: error: --report-only runs nothing; drop --force / --scheduler",
            file=sys.stderr,
        )
        return 2
    if report_only and not (args.out / "units").is_dir():
        print(f"koopman-pendulum rl: error: --report-only: no units in {args.out}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)

    est = budget.estimate(tasks, methods)
    print(f"RL comparison ({'quick' if args.quick else 'full'}) -> {args.out}")
    print(
        f"seeds: {list(budget.seeds)}; evaluation seed {budget.eval_seed}, "
        f"{budget.eval_episodes} episodes x {budget.eval_points} checkpoints"
    )
    for task in tasks:
        ts = budget.timesteps[task]
        print(
            f"  {task}: PPO {ts['ppo']} / SAC {ts['sac']} training steps per run; Koopman data "
            f"N = {list(budget.n_real[task])}; methods "
            f"{[m for m in TASK_METHODS[task] if m in methods]}"
        )
    per_task = ", ".join(f"{t} {s / 60:.1f}" for t, s in est.items())
    print(f"budget: ~{sum(est.values()) / 60:.1f} min nominal ({per_task}); cached units skipped")

    runner = Runner(args, budget)
    t_start = time.perf_counter()
    backend = "none (--report-only)"
    if not report_only:
        try:
            backend = run_rl_units(args, budget, tasks, methods, runner=runner)
        except SchedulerUnavailable as exc:  # a usage problem: one line, exit code 2
            print(f"koopman-pendulum rl: error: argument --scheduler: {exc}", file=sys.stderr)
            return 2

    # Aggregate the job's units that ran with its signature (a unit of another budget left in
    # the folder is never mixed in); with --report-only, say what is still missing.
    statuses = run_status(runner, tasks, methods)
    units = [s["unit"] for s in statuses if s["unit"] is not None]
    if report_only or len(units) < len(statuses):
        print(progress_table(statuses))
    rows = add_statistics(summarize(units), units)
    ratios = route_ratios(units, tasks)
    reference_ratios = route_ratios(units, tasks, to_reference=True)
    figures = [str(plot(t, units, rows, args.out / f"{t}.png")) for t in tasks]
    figures += [str(plot_profiles(t, units, args.out / f"{t}_profiles.png")) for t in tasks]
    failures = [plot_failures(t, units, args.out / f"{t}_failures.png") for t in tasks]
    figures += [str(f) for f in failures if f is not None]
    md = markdown(rows, budget, ratios, reference_ratios)
    write_text(args.out / "results.md", md)
    payload = {
        "budget": asdict(budget),
        "tasks": list(tasks),
        "methods": list(methods),
        "backend": backend,
        "summary": rows,
        "ratios": ratios,
        "reference_ratios": reference_ratios,
        "units": units,
        "figures": figures,
        "wall_time": time.perf_counter() - t_start,
    }
    write_json(args.out / "results.json", payload, indent=1)
    print(md)
    print(f"total wall time {time.perf_counter() - t_start:.0f} s; outputs in {args.out}")
    return 0


if __name__ == "__main__":
    # Through the console entry point, for its one-line usage errors and Ctrl-C handling.
    from koopman_pendulum.cli import main

    raise SystemExit(main(["rl", *sys.argv[1:]]))
