"""Outputs of the LQR job: ``results.json`` and ``summary.md``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from koopman_pendulum.numbers import basis_label, fmt
from koopman_pendulum.reporting import markdown_table, write_json, write_text

__all__ = ["markdown", "write_outputs"]


def markdown(summary: dict[str, Any]) -> str:
    """``summary.md``: the model, one table row per controller × condition, the limits."""
    m = summary["model"]
    rows = [
        [
            cname,
            cond,
            fmt(f["x_map"]["area"]),
            fmt(f["omega_map"]["area"]),
            f"{f['small_angle_rate_at_rest_centre']:.0%}",
        ]
        for cname, conds in summary["figures"].items()
        for cond, f in conds.items()
    ]
    table = markdown_table(
        [
            "controller",
            "condition",
            "area x-map [rad·m]",
            "area ω-map [rad²/s]",
            "success, |θ0| ≤ 0.2 rad",
        ],
        rows,
    )
    lines = [
        "# LQR on a Koopman model, judged on the nonlinear cart-pendulum",
        "",
        f"Model: {m['embedding']} {basis_label(m)}, {m['n_observables']} observables, "
        f"ρ(A) = {m['spectral_radius']:.4f}; mean absolute error over 25 steps (0.25 s), "
        f"validation {fmt(m['val_mean_abs_25'])}, test {fmt(m['test_mean_abs_25'])} "
        f"(max {fmt(m['test_max_abs_25'])}).",
        "",
        "Success = balanced within the track for 10 s. Areas: θ0 × x0 at rest [rad·m], "
        "θ0 × ω0 at the centre [rad²/s]; last column: success from rest at the centre for "
        "θ0 ∈ [−0.2, 0.2] rad.",
        "",
        table,
    ]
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


def write_outputs(out: Path, summary: dict[str, Any]) -> None:
    """``results.json`` (indent 1) and ``summary.md`` in ``out``."""
    write_json(out / "results.json", summary, indent=1)
    write_text(out / "summary.md", markdown(summary))
