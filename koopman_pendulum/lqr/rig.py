"""``koopman-pendulum lqr --model PATH``: a controller for a logged rig, from its model file alone.

The design (:mod:`agents.rig_design`): the Koopman LQR at the upright from the model's
linearization, Bryson weights from ``--track-limit``, ``--u-min`` / ``--u-max`` and the data's
ranges, or (``--controller mpc``) the linear MPC with the track and input bounds as constraints.

Outputs in ``--out``: ``controller.json`` (the law for :mod:`agents.runtime`: ``K``, ``x_op``,
``u_op``, ``u_min``, ``u_max``, ``dt``, closed-loop eigenvalues, state names and units, the
model's SHA-256, the upright check), ``controller.npz`` (:func:`agents.save_controller`),
``predicted_response.png`` (the closed loop simulated on the *model*, not the plant) and, when
the model's ``dt`` and layout are the built-in env's, ``simulator.json``: success from rest on
the simulator for a grid of start angles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["EXIT_BAD_INPUT", "run_on_model"]

#: Exit code of a model file the design cannot use (as argparse's usage errors).
EXIT_BAD_INPUT = 2
#: Start angles [rad] of the predicted response figure and of the simulator's check.
SHOWN_ANGLES = (0.05, 0.1, 0.2)
SIMULATOR_ANGLES = np.linspace(-0.3, 0.3, 13)


def _design(args: argparse.Namespace, model: Any) -> Any:
    from agents.rig_design import design_rig_lqr, design_rig_mpc

    kw = {"track_limit": args.track_limit, "u_min": args.u_min, "u_max": args.u_max}
    return design_rig_mpc(model, **kw) if args.controller == "mpc" else design_rig_lqr(model, **kw)


def predicted_response(model: Any, controller: Any, duration: float = 3.0) -> np.ndarray:
    """Closed loops on the model's re-lifted one-step map ``(len(SHOWN_ANGLES), T+1, 4)``."""
    from agents.koopman_dynamics import KoopmanDynamics

    dyn = KoopmanDynamics(model)
    steps = round(duration / float(model.dt_))
    out = np.zeros((len(SHOWN_ANGLES), steps + 1, 4))
    for i, th in enumerate(SHOWN_ANGLES):
        x = np.array([0.0, 0.0, th, 0.0])
        out[i, 0] = x
        for k in range(steps):
            x = dyn.step(x, float(controller.step(x)[0]))
            if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e6:
                out[i, k + 1 :] = np.nan
                break
            out[i, k + 1] = x
    return out


def plot_predicted(traj: np.ndarray, dt: float, track_limit: float, path: Path) -> Path:
    from koopman_pendulum.reporting import agg_pyplot, save_figure

    plt = agg_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    t = np.arange(traj.shape[1]) * dt
    for i, th in enumerate(SHOWN_ANGLES):
        axes[0].plot(t, traj[i, :, 2], label=f"θ0 = {th} rad")
        axes[1].plot(t, traj[i, :, 0], label=f"θ0 = {th} rad")
    axes[0].set(xlabel="t [s]", ylabel="θ [rad]")
    axes[1].set(xlabel="t [s]", ylabel="x [m]")
    for s in (-1, 1):
        axes[1].axhline(s * track_limit, color="k", ls="--", lw=0.8)
    axes[0].legend()
    fig.suptitle("predicted closed loop, simulated on the MODEL (not the plant)")
    return save_figure(fig, path, dpi=120)


def _on_simulator(model: Any, controller: Any, track_limit: float) -> dict[str, Any] | None:
    from agents.evaluation import simulate
    from agents.rig_design import RuntimePolicy
    from pendulum_env.constants import DT, TRACK_LIMIT

    if abs(float(model.dt_) - DT) > 1e-9 * DT or int(model.n_states_) != 4:
        return None
    starts = np.zeros((SIMULATOR_ANGLES.size, 4))
    starts[:, 2] = SIMULATOR_ANGLES
    res = simulate(RuntimePolicy(controller), starts, duration=10.0)
    return {
        "note": "the built-in simulator (nominal parameters), not your rig",
        "track_limit_simulated": TRACK_LIMIT,
        "track_limit_designed": track_limit,
        "start_angles": SIMULATOR_ANGLES.tolist(),
        "success": np.asarray(res.success).tolist(),
        "success_rate": float(np.mean(res.success)),
    }


def run_on_model(args: argparse.Namespace) -> int:
    """The ``--model`` path of the lqr job; returns the exit code."""
    from agents.controller_files import save_controller
    from agents.rig_design import STATE_NAMES, STATE_UNITS, RuntimePolicy, file_sha256
    from koopman_models.io.loading import load_model
    from koopman_pendulum.reporting import write_json

    prog = "koopman-pendulum lqr"
    if args.track_limit is None:
        print(f"{prog}: error: --model needs --track-limit (the rig's half travel [m])",
              file=sys.stderr)  # fmt: skip
        return EXIT_BAD_INPUT
    try:
        model = load_model(args.model)
        design = _design(args, model)
    except (FileNotFoundError, ValueError) as exc:
        print(f"{prog}: error: {args.model}: {exc}".splitlines()[0], file=sys.stderr)
        return EXIT_BAD_INPUT
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ctrl = design.controller
    doc = {
        **ctrl.to_document(),
        "law": "u = clip(u_op - K (x - x_op), u_min, u_max)"
        if ctrl.kind == "lqr"
        else "u = clip(u_op + U_0, u_min, u_max), U the ADMM solution of the condensed QP",
        "K": design.K.tolist(),
        "state_names": list(STATE_NAMES),
        "state_units": list(STATE_UNITS),
        "input_names": ["u"],
        "input_units": ["normalized command"],
        "track_limit": float(args.track_limit),
        "model": {"path": str(args.model), "sha256": file_sha256(args.model)},
        **design.summary(),
    }
    write_json(out / "controller.json", doc)
    save_controller(RuntimePolicy(ctrl), out / "controller.npz")
    traj = predicted_response(model, ctrl)
    plot_predicted(traj, float(model.dt_), float(args.track_limit), out / "predicted_response.png")
    sim = _on_simulator(model, ctrl, float(args.track_limit))
    if sim is not None:
        write_json(out / "simulator.json", sim)
    for msg in design.check.messages:
        print(f"warning: {msg}", file=sys.stderr)
    radius = design.summary()["closed_loop_spectral_radius"]
    on_sim = "" if sim is None else f"; simulator success {sim['success_rate']:.0%} from rest"
    print(f"{ctrl.kind} designed on {args.model}: K = {np.round(design.K[0], 4).tolist()}, "
          f"closed-loop radius {radius:.4f} (on the model){on_sim}; outputs in {out}")  # fmt: skip
    return 0
