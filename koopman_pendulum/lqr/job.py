"""Design LQR balancing controllers on a learned Koopman model, judge them on the nonlinear plant.

Run as ``koopman-pendulum lqr`` or ``python scripts/design_lqr.py``. Steps:

1. Data around the upright (:func:`pendulum_env.control_data.collect_upright_rollouts`), split
   60/20/20 into train / validation / test rollouts.
2. Model selection with :func:`koopman_models.selection.sweep.sweep`, once without and once with the
   trigonometric embedding of θ, on validation *windows* of 25 steps (0.25 s, the horizon that
   matters for feedback; whole open-loop rollouts of an unstable plant measure only the growth of
   the unstable mode) with ``radius_tol=0.2`` (the upright is unstable, ρ ≈ 1.055 per step, so
   the usual ``ρ ≤ 1`` test does not apply; ρ > 1.2 is rejected as spurious).
3. Controllers: ``linearized_lqr`` (:class:`agents.LinearizedLQR`), ``koopman_lqr_a`` and
   ``koopman_lqr_b`` (:class:`agents.lqr.KoopmanLQR`, designs "linearization" and "reduced"),
   ``koopman_mpc_c`` (:class:`agents.mpc.KoopmanMPC`).
4. Region of attraction on grids of (θ0, x0) at rest and (θ0, ω0) at the centre, success = balanced
   within the track for 10 s (:mod:`agents.evaluation`), plus the success rate from rest at the
   centre for |θ0| ≤ 0.2 rad; nominal, with encoder noise and Kalman filter in the loop, and under
   ±20 % mismatch of pole length, pole mass and cart friction in the test plant.
5. Outputs in ``--out``: ``results.json``, ``summary.md``, one heat map PNG per controller and
   condition (nominal, noise), ``trajectories.png``, the selected model (``model.npz``) and the
   sweep tables.

Sizes in :mod:`koopman_pendulum.lqr.config` (``FULL`` / ``QUICK``), computations in
:mod:`koopman_pendulum.lqr.stages`, outputs in :mod:`koopman_pendulum.lqr.report`. Heavy imports
stay inside :func:`run` so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from koopman_pendulum.lqr.config import config_for
from koopman_pendulum.lqr.options import add_arguments

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    """Run the LQR job with ``args`` of :func:`add_arguments`; returns the exit code."""
    if getattr(args, "model", None) is not None:
        from koopman_pendulum.lqr.rig import run_on_model

        return run_on_model(args)
    import numpy as np

    from agents.evaluation import simulate
    from koopman_pendulum.lqr import stages
    from koopman_pendulum.lqr.figures import plot_trajectories
    from koopman_pendulum.lqr.report import write_outputs

    t0 = time.perf_counter()
    cfg = config_for(args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    # 1-2. data and model
    model, label, sweeps, model_info = _selected_model(args, cfg, out)
    print(f"model: {_one_line(model_info)}  ({time.perf_counter() - t0:.1f} s)")

    # 3. controllers
    controllers, design_errors, b_info = stages.design_controllers(model, label, sweeps)

    # 4. evaluation
    grids = stages.roa_grids(cfg)
    figures = stages.evaluate(controllers, grids, stages.conditions(args.seed), out, t0)

    # Default design: the one with the larger nominal region of attraction (both maps).
    def score(name: str) -> float:
        f = figures[name]["nominal"]
        return f["x_map"]["fraction"] + f["omega_map"]["fraction"]

    lqr_designs = [k for k in ("koopman_lqr_a", "koopman_lqr_b") if k in controllers]
    best_design = max(lqr_designs, key=score) if lqr_designs else None

    # 5. trajectories from the same starts
    starts = np.array([[0.0, 0.0, a, 0.0] for a in (0.1, 0.2, 0.25)] + [[0.2, 0.0, -0.15, 1.0]])
    shown = {k: controllers[k] for k in ("linearized_lqr", best_design) if k in controllers}
    recs = {k: simulate(c, starts, duration=4.0, record=True) for k, c in shown.items()}
    plot_trajectories(recs, out / "trajectories.png", "closed loops from the same starts")

    summary: dict[str, Any] = {
        "settings": {
            "quick": cfg.quick,
            "seed": args.seed,
            "grid": [cfg.n_theta, cfg.n_x, cfg.n_omega],
        },
        "model": model_info,
        "design_errors": design_errors,
        "design_b": b_info,
        "default_design": best_design,
        "gains_state_level": {
            k: (c.K_state_ if hasattr(c, "K_state_") else getattr(c, "K_", None))
            for k, c in controllers.items()
            if hasattr(c, "K_state_") or k == "linearized_lqr"
        },
        "figures": figures,
        "limits": stages.limits(controllers, grids[0]),
        "trajectory_costs": {k: r.cost for k, r in recs.items()},
        "elapsed_s": time.perf_counter() - t0,
    }
    write_outputs(out, summary)
    print(f"default Koopman LQR design: {best_design}; outputs in {out}")
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0


def _selected_model(
    args: argparse.Namespace, cfg: Any, out: Path
) -> tuple[Any, str, dict[str, Any], dict[str, Any]]:
    """Rollouts around the upright, the validation-selected model (saved with its sweeps into
    ``out``): ``(model, embedding label, sweeps, model summary)``."""
    from koopman_pendulum.lqr import stages
    from koopman_pendulum.reporting import atomic_path
    from pendulum_env.control_data import collect_upright_rollouts, split_rollouts

    rollouts = collect_upright_rollouts(cfg.n_rollouts, seed=args.seed)
    train, val, test = split_rollouts(rollouts)
    model, label, sweeps, test_score = stages.select_model(
        train,
        stages.windows(val, cfg.window),
        stages.windows(test, cfg.window),
        cfg,
        args.n_jobs,
    )
    with atomic_path(out / "model.npz") as tmp:
        model.save(tmp)
    for name, res in sweeps.items():
        with atomic_path(out / f"sweep_{name}.csv") as tmp:
            res.to_csv(tmp)
    row = sweeps[label].best_row
    info = {
        "embedding": label,
        "family": row["family"],
        "p": row["p"],
        "q": row["q"],
        "n_observables": int(model.n_observables_),
        "spectral_radius": float(model.spectral_radius()),
        "val_mean_abs_25": float(row["val_mean_abs"]),
        "test_mean_abs_25": float(test_score["mean_abs"]),
        "test_max_abs_25": float(test_score["max_abs"]),
        "n_train_rollouts": len(train),
        "n_train_pairs": int(sum(len(u) for _, u, _ in train)),
    }
    return model, label, sweeps, info


def _one_line(info: dict[str, Any]) -> str:
    """``key value`` pairs, numbers to their precision."""
    from koopman_pendulum.numbers import fmt

    return ", ".join(f"{k} {fmt(v) if isinstance(v, float) else v}" for k, v in info.items())


if __name__ == "__main__":
    # Through the console entry point, for its one-line usage errors and Ctrl-C handling.
    from koopman_pendulum.cli import main

    raise SystemExit(main(["lqr", *sys.argv[1:]]))
