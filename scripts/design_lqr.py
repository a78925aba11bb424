"""Design LQR balancing controllers on a learned Koopman model, judge them on the nonlinear plant.

Run as ``koopman-pendulum lqr`` or ``python -m scripts.design_lqr``. Steps:

1. Data around the upright (:func:`pendulum_env.control_data.collect_upright_rollouts`), split
   60/20/20 into train / validation / test rollouts.
2. Model selection with :func:`koopman_models.basis_sweep.sweep`, once without and once with the
   trigonometric embedding of θ, on validation *windows* of 25 steps (0.25 s, the horizon that
   matters for feedback; whole open-loop rollouts of an unstable plant measure only the growth of
   the unstable mode) with ``radius_tol=0.2`` (the upright is unstable, ρ ≈ 1.055 per step, so
   the usual ``ρ ≤ 1`` test does not apply; ρ > 1.2 is rejected as spurious).
3. Controllers: ``linearized_lqr`` (:class:`agents.LinearizedLQR`), ``koopman_lqr_a`` and
   ``koopman_lqr_b`` (:class:`agents.lqr.KoopmanLQR`, designs "linearization" and "reduced"),
   ``koopman_mpc_c`` (:class:`agents.lqr.KoopmanMPC`).
4. Region of attraction on grids of (θ0, x0) at rest and (θ0, ω0) at the centre, success = balanced
   within the track for 10 s (:mod:`agents.evaluation`), plus the success rate from rest at the
   centre for |θ0| ≤ 0.2 rad; nominal, with encoder noise and Kalman filter in the loop, and under
   ±20 % mismatch of pole length, pole mass and cart friction in the test plant.
5. Outputs in ``--out``: ``results.json``, ``summary.md``, one heat map PNG per controller and
   condition (nominal, noise), ``trajectories.png``, the selected model (``model.npz``) and the
   sweep tables.

Heavy imports stay inside :func:`run` so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

MISMATCH = (("pole_length", 0.8), ("pole_length", 1.2), ("pole_mass", 0.8), ("pole_mass", 1.2))
MISMATCH += (("cart_friction", 0.8), ("cart_friction", 1.2))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/lqr"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of data and noise")
    parser.add_argument("--quick", action="store_true", help="small data, sweep and grids (<60 s)")
    parser.add_argument("--n-jobs", type=int, default=1, help="joblib workers of the sweep")


def _windows(rollouts: list[Any], width: int) -> list[Any]:
    """Consecutive non-overlapping windows of ``width`` steps of each rollout."""
    out = []
    for states, inputs, dt in rollouts:
        for a in range(0, len(inputs) - width + 1, width):
            out.append((states[a : a + width + 1], inputs[a : a + width], dt))
    return out


def _select_model(train: list[Any], val: list[Any], test: list[Any], args: argparse.Namespace):
    from koopman_models.basis_sweep import sweep

    if args.quick:
        grid = {"families": ["legendre", "chebyshev_t"], "p": [2, 3], "q": [1.0, 1.3]}
    else:
        grid = {
            "families": ["legendre", "chebyshev_t", "hermite", "laguerre"],
            "p": [2, 3, 4],
            "q": [0.7, 1.0, 1.3],
        }
    results = {}
    for label, trig in (("plain", None), ("trig", [2])):
        results[label] = sweep(
            train,
            val,
            trig=trig,
            radius_tol=0.2,
            long_horizon=1,
            divergence_factor=10.0,
            n_jobs=args.n_jobs,
            progress=False,
            **grid,
        )
    ranked = sorted(
        (r.best_row["val_mean_abs"], label) for label, r in results.items() if r.best is not None
    )
    if not ranked:
        raise RuntimeError("no model of the sweep passed the stability test")
    label = ranked[0][1]
    model = results[label].best
    return model, label, results, model.score(test)


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from agents.evaluation import (
        Measurement,
        evaluate_controller,
        plot_success_map,
        plot_trajectories,
        simulate,
    )
    from agents.lqr import KoopmanLQR, KoopmanMPC, LinearizedLQR
    from pendulum_env.control_data import collect_upright_rollouts, split_rollouts
    from pendulum_env.dynamics import CartPendulumParams

    t0 = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    quick = bool(args.quick)

    # 1-2. data and model
    rollouts = collect_upright_rollouts(150 if quick else 300, seed=args.seed)
    train, val, test = split_rollouts(rollouts)
    model, label, sweeps, test_score = _select_model(
        train, _windows(val, 25), _windows(test, 25), args
    )
    model.save(out / "model.npz")
    for name, res in sweeps.items():
        res.to_csv(out / f"sweep_{name}.csv")
    row = sweeps[label].best_row
    model_info = {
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
    print(f"model: {model_info}  ({time.perf_counter() - t0:.1f} s)")

    # 3. controllers
    controllers: dict[str, Any] = {"linearized_lqr": LinearizedLQR()}
    design_errors: dict[str, str] = {}
    controllers["koopman_lqr_a"] = KoopmanLQR(model, design="linearization")
    # Design (b): on the selected model, then on the other embedding's winner, with both rules of
    # which modes to keep; the first that exists is evaluated.
    candidates = [(label, model)] + [
        (k, r.best) for k, r in sweeps.items() if k != label and r.best is not None
    ]
    b_info = None
    for mlabel, mdl in candidates:
        for keep in ("matched", "controllable"):
            try:
                controllers["koopman_lqr_b"] = KoopmanLQR(mdl, design="reduced", keep=keep)
            except ValueError as exc:
                design_errors[f"koopman_lqr_b[{mlabel}, keep={keep}]"] = str(exc)
                print(f"koopman_lqr_b on the {mlabel} model, keep={keep}: no design ({exc})")
                continue
            b_info = {"model": mlabel, "keep": keep, **controllers["koopman_lqr_b"].info_}
            break
        if b_info is not None:
            break
    # Design (c): horizon 20 steps; 40+ steps fail on models with spurious modes (ρ ≈ 1.16).
    controllers["koopman_mpc_c"] = KoopmanMPC(model, horizon=20, block=4, iterations=30)

    # 4. evaluation
    # Grids wide enough to enclose the success regions (the θ0 × ω0 one is a diagonal band).
    n_th, n_x, n_om = (21, 9, 11) if quick else (41, 17, 21)
    theta = np.linspace(-1.0, 1.0, n_th)
    xs = np.linspace(-0.4, 0.4, n_x)
    om = np.linspace(-6.0, 6.0, n_om)
    nominal = CartPendulumParams()
    conditions: dict[str, dict[str, Any]] = {
        "nominal": {},
        "noise_kalman": {"noise": Measurement(), "seed": args.seed},
    }
    for name, factor in MISMATCH:
        value = getattr(nominal, name) * factor
        conditions[f"{name}_x{factor:g}"] = {
            "params": dataclasses.replace(nominal, **{name: value})
        }
    figures: dict[str, dict[str, Any]] = {}
    for cname, ctrl in controllers.items():
        figures[cname] = {}
        for cond, kw in conditions.items():
            ev = evaluate_controller(ctrl, theta, xs, om, **kw)
            figures[cname][cond] = {
                "x_map": ev["x_map"].summary(),
                "omega_map": ev["omega_map"].summary(),
                "small_angle_rate_at_rest_centre": ev["small_angle_rate"],
            }
            if cond in ("nominal", "noise_kalman"):
                for m in ("x_map", "omega_map"):
                    plot_success_map(ev[m], out / f"roa_{cname}_{cond}_{m}.png", f"{cname}, {cond}")
        nom = figures[cname]["nominal"]
        print(
            f"{cname:16s} area x-map {nom['x_map']['area']:.3f} rad·m, ω-map "
            f"{nom['omega_map']['area']:.3f} rad²/s, |θ0|≤0.2: "
            f"{nom['small_angle_rate_at_rest_centre']:.2f} (noise "
            f"{figures[cname]['noise_kalman']['small_angle_rate_at_rest_centre']:.2f})  "
            f"({time.perf_counter() - t0:.1f} s)"
        )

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

    # What limits the region: the first failing start at rest on the x0 = 0 line, per controller.
    limits = {}
    for k, c in controllers.items():
        probe = np.zeros((len(theta), 4))
        probe[:, 2] = theta
        res = simulate(c, probe, record=True)
        bad = np.flatnonzero(~res.success & (theta > 0))
        if bad.size == 0:
            continue
        i = int(bad[0])
        step = int(res.failed_step[i])
        limits[k] = {
            "theta0": float(theta[i]),
            "failed_at_s": step * res.dt,
            "reason": str(res.reason[i]),
            "max_abs_x": float(np.abs(res.states[: step + 1, i, 0]).max()),
            "saturated_fraction": float(np.mean(np.abs(res.inputs[:step, i]) >= 1.0 - 1e-9)),
        }

    summary = {
        "settings": {"quick": quick, "seed": args.seed, "grid": [n_th, n_x, n_om]},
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
        "limits": limits,
        "trajectory_costs": {k: r.cost for k, r in recs.items()},
        "elapsed_s": time.perf_counter() - t0,
    }
    (out / "results.json").write_text(json.dumps(_jsonable(summary), indent=1))
    (out / "summary.md").write_text(_markdown(summary))
    print(f"default Koopman LQR design: {best_design}; outputs in {out}")
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0


def _markdown(summary: dict[str, Any]) -> str:
    m = summary["model"]
    lines = [
        "# LQR on a Koopman model, judged on the nonlinear cart-pendulum",
        "",
        f"Model: {m['embedding']} {m['family']} p={m['p']} q={m['q']}, {m['n_observables']} "
        f"observables, ρ(A) = {m['spectral_radius']:.4f}; 25-step error validation "
        f"{m['val_mean_abs_25']:.4g}, test {m['test_mean_abs_25']:.4g} "
        f"(max {m['test_max_abs_25']:.4g}).",
        "",
        "Success = balanced within the track for 10 s. Areas: θ0 × x0 at rest [rad·m], "
        "θ0 × ω0 at the centre [rad²/s]; last column: success from rest at the centre for "
        "θ0 ∈ [−0.2, 0.2] rad.",
        "",
        "| controller | condition | area x-map | area ω-map | success θ0 ∈ [−0.2, 0.2] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for cname, conds in summary["figures"].items():
        for cond, f in conds.items():
            lines.append(
                f"| {cname} | {cond} | {f['x_map']['area']:.3f} | {f['omega_map']['area']:.3f} | "
                f"{f['small_angle_rate_at_rest_centre']:.2f} |"
            )
    lines += ["", f"Default Koopman LQR design (larger region): `{summary['default_design']}`."]
    lines += ["", "What limits the region (first failing start at rest, x0 = 0, θ0 > 0):"]
    for k, v in summary["limits"].items():
        lines.append(
            f"- `{k}`: θ0 = {v['theta0']:.2f} rad fails at t = {v['failed_at_s']:.2f} s "
            f"({v['reason']}; max |x| {v['max_abs_x']:.3f} m), input saturated "
            f"{100 * v['saturated_fraction']:.0f} % of the time"
        )
    for k, v in summary["design_errors"].items():
        lines.append(f"- `{k}` not available: {v}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
