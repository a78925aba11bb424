"""Outputs of the swingup job: ``results.json``, ``summary.md``, ``model.npz`` (atomic)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.numbers import fmt
from koopman_pendulum.reporting import atomic_path, markdown_table, write_json, write_text

__all__ = ["recovery_dict", "results_dict", "write_outputs"]

HISTORY_COLUMNS = (
    "iteration", "real_steps", "data_steps", "n_observables", "val_error", "episode_steps",
    "episode_return", "max_abs_theta", "held_time", "success", "median_step_time",
)  # fmt: skip


RECOVERY_COLUMNS = ("theta0", "success", "time_to_catch", "max_abs_x", "reason")

#: Header cells with units of the history and recovery columns (``summary.md``).
HEADINGS = {
    "iteration": "iteration", "real_steps": "real steps", "data_steps": "data steps",
    "n_observables": "observables", "val_error": "validation ε", "episode_steps": "episode [steps]",
    "episode_return": "return", "max_abs_theta": "max swing |θ − π| [rad]",
    "held_time": "held [s]", "success": "success", "median_step_time": "median MPC step [s]",
    "theta0": "θ0 [rad]", "time_to_catch": "time to catch [s]", "max_abs_x": "max |x| [m]",
    "reason": "end",
}  # fmt: skip


def _table(columns: tuple[str, ...], records: list[dict[str, Any]]) -> str:
    """A markdown table of ``records`` with unit headers and 3 significant digits."""
    return markdown_table(
        [HEADINGS[c] for c in columns], [[fmt(r.get(c)) for c in columns] for r in records]
    )


def recovery_dict(recovery: Any) -> dict[str, Any]:
    """The recovery sweep (:class:`agents.rest_recovery.RecoveryResult`) as JSON content."""
    return {
        "n_success": recovery.n_success,
        "n_starts": int(recovery.thetas.size),
        "x0": recovery.x0,
        "time_limit": recovery.time_limit,
        "hold_angle": recovery.hold_angle,
        "hold_time": recovery.hold_time,
        "starts": recovery.rows(),
    }


def results_dict(
    result: Any, settings: dict[str, Any], recovery: Any | None = None
) -> dict[str, Any]:
    """The JSON content: success, real steps, history, the final fit, timing, the recovery
    sweep (``None`` without one) and the run's settings."""
    times = [h["median_step_time"] for h in result.history]
    cpu = [h["median_step_cpu_time"] for h in result.history]
    return {
        "success": bool(result.success),
        "real_steps": int(result.real_steps),
        "learning_steps": int(getattr(result, "learning_steps", result.real_steps)),
        "p99_control_step_cpu_time": max(
            (h.get("p99_step_cpu_time", 0.0) for h in result.history), default=None
        ),
        "invalid_qp_steps": sum(h.get("invalid_qp_steps", 0) for h in result.history),
        "mpc_settings": getattr(result, "settings", {}),
        "dt": result.dt,
        "track_limit": result.track_limit,
        "median_control_step_time": float(np.median(times)) if times else None,
        "median_control_step_cpu_time": float(np.median(cpu)) if cpu else None,
        "history": result.history,
        "final_fit": getattr(result, "final_fit", None),
        "recovery": None if recovery is None else recovery_dict(recovery),
        "settings": settings,
    }


def summary_markdown(results: dict[str, Any]) -> str:
    """A short markdown report with the per-iteration table."""
    step = results["median_control_step_time"]
    cpu = results["median_control_step_cpu_time"]
    lines = [
        "# Swing-up learned from data (constrained Koopman MPC)",
        "",
        f"- success: **{results['success']}** after **{results['real_steps']}** real env steps"
        f" ({results['real_steps'] * results['dt']:.1f} s of interaction, excitation included"
        + (
            f"; {results['learning_steps']} before the successful episode)"
            if results["success"] and "learning_steps" in results
            else ")"
        ),
        f"- median control step: {1e3 * step:.2f} ms wall, {1e3 * cpu:.2f} ms CPU (one core)"
        if step is not None
        else "- no MPC step",
        f"- settings: `{results['settings']}`",
        "",
        _table(HISTORY_COLUMNS, results["history"]),
        "",
    ]
    rec = results.get("recovery")
    if rec is not None:
        lines += [
            f"## Recovery from rest (x0 = {fmt(rec['x0'])} m, v0 = ω0 = 0)",
            "",
            f"The final controller caught and held the rod (|θ| < {fmt(rec['hold_angle'])} rad for "
            f"{fmt(rec['hold_time'])} s inside the track, within {fmt(rec['time_limit'])} s) from "
            f"**{rec['n_success']} of {rec['n_starts']}** start angles.",
            "",
            _table(RECOVERY_COLUMNS, rec["starts"]),
            "",
        ]
    return "\n".join(lines)


def write_outputs(
    out: Path, result: Any, settings: dict[str, Any], recovery: Any | None = None
) -> dict[str, Any]:
    """Write ``results.json``, ``summary.md`` and the final model; returns the results dict."""
    results = results_dict(result, settings, recovery)
    write_json(out / "results.json", results)
    write_text(out / "summary.md", summary_markdown(results))
    if result.model is not None:
        with atomic_path(out / "model.npz") as tmp:
            result.model.save(tmp)
    return results
