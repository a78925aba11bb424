"""The stages of the LQR job: model selection, controller designs, evaluation on the plant."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.lqr.config import MISMATCH, LqrConfig

__all__ = [
    "conditions",
    "design_controllers",
    "evaluate",
    "limits",
    "roa_grids",
    "select_model",
    "windows",
]


def windows(rollouts: list[Any], width: int) -> list[Any]:
    """Consecutive non-overlapping windows of ``width`` steps of each rollout."""
    out = []
    for states, inputs, dt in rollouts:
        for a in range(0, len(inputs) - width + 1, width):
            out.append((states[a : a + width + 1], inputs[a : a + width], dt))
    return out


def select_model(train: list[Any], val: list[Any], test: list[Any], cfg: LqrConfig, n_jobs: int):
    """Sweep without and with trig on θ; the stable model with the smallest validation error.

    ``radius_tol=0.2``: the upright is unstable (ρ ≈ 1.055 per step), so the usual ``ρ ≤ 1``
    test does not apply; ρ > 1.2 is rejected as spurious. Returns ``(model, label, sweeps,
    test score)``.
    """
    from koopman_models.selection.sweep import sweep

    results = {}
    for label, trig in (("plain", None), ("trig", [2])):
        results[label] = sweep(
            train,
            val,
            trig=trig,
            radius_tol=0.2,
            long_horizon=1,
            divergence_factor=10.0,
            # LQR designs need a linear lifted model (the bilinear re-lifted variants of the
            # default grid are for prediction and the constrained MPC).
            inputs=("linear",),
            predictor=("lifted",),
            n_jobs=n_jobs,
            progress=False,
            **cfg.sweep_grid(),
        )
    ranked = sorted(
        (r.best_row["val_mean_abs"], label) for label, r in results.items() if r.best is not None
    )
    if not ranked:
        raise RuntimeError("no model of the sweep passed the stability test")
    label = ranked[0][1]
    model = results[label].best
    return model, label, results, model.score(test)


def design_controllers(model: Any, label: str, sweeps: dict[str, Any]):
    """The four designs; returns ``(controllers, design errors, design (b) info)``."""
    from agents.lqr import KoopmanLQR, LinearizedLQR
    from agents.mpc import KoopmanMPC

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
    return controllers, design_errors, b_info


def roa_grids(cfg: LqrConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ0 [rad], x0 [m], ω0 [rad/s] grids, wide enough to enclose the success regions."""
    return (
        np.linspace(-1.0, 1.0, cfg.n_theta),
        np.linspace(-0.4, 0.4, cfg.n_x),
        np.linspace(-6.0, 6.0, cfg.n_omega),
    )


def conditions(seed: int) -> dict[str, dict[str, Any]]:
    """Keywords of ``evaluate_controller`` per condition: nominal, noise + Kalman, mismatches."""
    from agents.evaluation import Measurement
    from pendulum_env.dynamics import CartPendulumParams

    nominal = CartPendulumParams()
    out: dict[str, dict[str, Any]] = {
        "nominal": {},
        "noise_kalman": {"noise": Measurement(), "seed": seed},
    }
    for name, factor in MISMATCH:
        value = getattr(nominal, name) * factor
        out[f"{name}_x{factor:g}"] = {"params": dataclasses.replace(nominal, **{name: value})}
    return out


def evaluate(
    controllers: dict[str, Any],
    grids: tuple[np.ndarray, np.ndarray, np.ndarray],
    conds: dict[str, dict[str, Any]],
    out: Path,
    t0: float,
) -> dict[str, dict[str, Any]]:
    """Region-of-attraction summaries per controller and condition; heat maps of two conditions.

    Prints one line per controller (``t0``: the job's start, for the elapsed time).
    """
    from agents.evaluation import evaluate_controller
    from koopman_pendulum.lqr.figures import plot_success_map

    theta, xs, om = grids
    figures: dict[str, dict[str, Any]] = {}
    for cname, ctrl in controllers.items():
        figures[cname] = {}
        for cond, kw in conds.items():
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
    return figures


def limits(controllers: dict[str, Any], theta: np.ndarray) -> dict[str, dict[str, Any]]:
    """What limits the region: the first failing start at rest on the x0 = 0 line, θ0 > 0."""
    from agents.evaluation import simulate

    out = {}
    for k, c in controllers.items():
        probe = np.zeros((len(theta), 4))
        probe[:, 2] = theta
        res = simulate(c, probe, record=True)
        bad = np.flatnonzero(~res.success & (theta > 0))
        if bad.size == 0:
            continue
        i = int(bad[0])
        step = int(res.failed_step[i])
        out[k] = {
            "theta0": float(theta[i]),
            "failed_at_s": step * res.dt,
            "reason": str(res.reason[i]),
            "max_abs_x": float(np.abs(res.states[: step + 1, i, 0]).max()),
            "saturated_fraction": float(np.mean(np.abs(res.inputs[:step, i]) >= 1.0 - 1e-9)),
        }
    return out
