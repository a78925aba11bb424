"""The reproduction's outputs: ``results.csv``, ``results.json``, ``results.md``, the summary."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import to_jsonable, write_csv, write_json, write_text
from koopman_pendulum.reproduce.config import (
    CSV_COLUMNS,
    HONEST,
    PAPER,
    PAPER_STYLE,
    RESONANT,
    Protocol,
)
from koopman_pendulum.reproduce.context import Context
from koopman_pendulum.reproduce.data import data_summary
from koopman_pendulum.reproduce.formatting import basis_cell, md_num, pq_cells
from koopman_pendulum.reproduce.markdown import build_markdown
from koopman_pendulum.reproduce.selection import SweepOutcome

__all__ = [
    "brief",
    "build_json",
    "print_summary",
    "sweep_json",
    "write_outputs",
    "write_results_csv",
]


def brief(r: dict[str, Any] | None, evals: tuple[str, ...] = ("test", "long")) -> dict[str, Any]:
    """JSON-ready summary of a selected row."""
    if r is None:
        return {}
    out = {
        "family": r["family"],
        "p": r["p"],
        "q": r.get("q"),
        "stabilize": r.get("stabilize"),
        "inputs": r.get("inputs"),
        "predictor": r.get("predictor"),
        "trig_mode": r.get("trig_mode"),
        "prune": r.get("prune"),
        "basis_initial": r.get("n_initial"),
        "basis": r.get("n_observables", r.get("n_final")),
        "val_mean_abs": r.get("val_mean_abs"),
        "val_max_abs": r.get("val_max_abs"),
        "spectral_radius": r.get("spectral_radius"),
        "status": r.get("status"),
    }
    for ev in evals:
        for k in ("mean_abs", "max_abs", "max_abs_prediction"):
            if f"{ev}_{k}" in r:
                out[f"{ev}_{k}"] = r[f"{ev}_{k}"]
    return to_jsonable(out)


def write_results_csv(ctx: Context) -> Path:
    """``results.csv``: one row per model × selection × evaluation set (:data:`CSV_COLUMNS`)."""
    return write_csv(ctx.out / "results.csv", CSV_COLUMNS, ctx.csv_rows)


def write_outputs(ctx: Context, paper_data, res_data, paper_res, enc, res_res, radii) -> None:
    """Write results.csv, results.json (indent 2) and results.md into ``ctx.out``."""
    from koopman_pendulum.reproduce import paper_reference as ref

    write_results_csv(ctx)
    ctx.json = build_json(ctx, paper_data, res_data, paper_res, enc, res_res, radii, ref)
    write_json(ctx.out / "results.json", ctx.json, indent=2)
    md = build_markdown(ctx, paper_data, res_data, paper_res, enc, res_res, radii)
    write_text(ctx.out / "results.md", md)


def sweep_json(oc: SweepOutcome, evals: tuple[str, ...]) -> dict[str, Any]:
    """JSON summary of a sweep: sizes, stable count, time and both selections."""
    return {
        "n_grid_points": oc.n_grid_points,
        "n_distinct_bases": len(oc.rows),
        "basis_sizes_initial": sorted({int(r["n_initial"]) for r in oc.rows}),
        "n_stable": sum(1 for r in oc.rows if r.get("stable")),
        "elapsed_s": round(oc.elapsed, 3),
        "honest": brief(oc.honest, evals),
        "paper_style": brief(oc.paper_style, evals),
        "warning": oc.warning,
    }


def _variants_json(v: dict[str, Any], evals: tuple[str, ...]) -> dict[str, Any]:
    """Section 8 in results.json: the two variant sweeps, the honest rows and the ordering."""
    from koopman_pendulum.reproduce.variants import ordering

    return {
        "variants": {
            "pq_sweep": sweep_json(v["sweeps"]["pq"], evals),
            "trig_sweep": sweep_json(v["sweeps"]["trig"], evals),
            **{
                k: brief(v[k], evals)
                for k in ("pq_bilinear", "pq_all", "trig_bilinear", "trig_all")
            },
            "ordering": ordering(v),
        }
    }


def build_json(ctx, paper_data, res_data, paper_res, enc, res_res, radii, ref) -> dict[str, Any]:
    """The content of ``results.json`` (non-finite numbers become null on writing)."""

    def proto(res: dict[str, Any], data: dict[str, Any], p: Protocol) -> dict[str, Any]:
        evals = ("test", "long", "stability")
        return {
            "protocol": asdict(p),
            "data": data_summary(data),
            "edmd": {
                f"p{p_}": {
                    "basis": r.get("n_observables"),
                    "spectral_radius": r.get("spectral_radius"),
                    **{
                        f"{ev}_{k}": r.get(ev, {}).get(k)
                        for ev in evals
                        for k in ("mean_abs", "max_abs")
                    },
                    "error": r.get("error", ""),
                }
                for p_, r in res["edmd"].items()
            },
            "pq_edmd": sweep_json(res["pq"], evals),
            "trig": sweep_json(res["trig"], evals),
            "trig_per_family": {
                fam: {
                    "honest": brief(v["honest"], evals),
                    "paper_style": brief(v["paper_style"], evals),
                }
                for fam, v in res["trig_families"].items()
            },
            **(_variants_json(res["variants"], evals) if "variants" in res else {}),
        }

    return {
        "seed": ctx.seed,
        "quick": ctx.grids.quick,
        "n_jobs": ctx.n_jobs,
        "grids": asdict(ctx.grids),
        "timings_s": ctx.timings,
        "paper": proto(paper_res, paper_data, PAPER),
        "paper_encoder": {
            "same_true_states_as_simulation": enc["same_true_states"],
            "kalman_test_rms": enc["kalman_test_rms"],
            "edmd_p1": {k: enc["edmd"].get(k, {}) for k in ("test", "test_true")},
            "trig": sweep_json(
                enc["sweep"], ("test", "test_true", "long", "long_true", "stability_true")
            ),
        },
        "resonant": proto(res_res, res_data, RESONANT),
        "eigenvalue_radius": radii,
        "models": ctx.models,
        "figures": ctx.figures,
        "warnings": ctx.warnings,
        "reference": ref.as_dict(),
    }


def print_summary(ctx: Context, paper_res, enc, res_res) -> None:
    """Print the headline numbers of every protocol, the warnings and the timing."""

    def line(label: str, r: dict[str, Any] | None, ev: str = "test") -> str:
        if r is None:
            return f"  {label:<44} –"
        p, q = pq_cells(r)
        return (
            f"  {label:<44} {r['family']:<11} p={p:<3} q={q:<5} basis {basis_cell(r):<8} "
            f"ε {md_num(r.get(f'{ev}_mean_abs')):>8}  ε_M {md_num(r.get(f'{ev}_max_abs')):>8}  "
            f"[{r.get('status')}]"
        )

    e1 = paper_res["edmd"][1]
    print("paper protocol (test ε / ε_M; paper: EDMD 1.31/11.79, p-q 0.62/4.85, trig 0.17/2.47)")
    if not e1.get("error"):
        e1 = {
            **e1,
            "test_mean_abs": e1["test"]["mean_abs"],
            "test_max_abs": e1["test"]["max_abs"],
            "n_observables": e1["n_observables"],
        }
        print(line("EDMD Jacobi(5,3) p=1", e1))
    print(line(f"p-q-EDMD, {HONEST}", paper_res["pq"].honest))
    print(line(f"p-q-EDMD, {PAPER_STYLE}", paper_res["pq"].paper_style))
    print(line(f"trig p-q-EDMD, {HONEST}", paper_res["trig"].honest))
    print(line(f"trig p-q-EDMD, {PAPER_STYLE}", paper_res["trig"].paper_style))
    print(line("trig, 3x long-term (paper 0.75/6.05)", paper_res["trig"].honest, "long"))
    print(line("trig, 10x stability", paper_res["trig"].honest, "stability"))
    print("simulated rig (paper: 0.85/11.79)")
    print(line("trig, vs filtered", enc["sweep"].honest))
    print(line("trig, vs true", enc["sweep"].honest, "test_true"))
    print("resonant protocol")
    print(line(f"p-q-EDMD, {HONEST}", res_res["pq"].honest))
    print(line(f"trig p-q-EDMD, {HONEST}", res_res["trig"].honest))
    print(line("trig, 3x long-term", res_res["trig"].honest, "long"))
    for w in ctx.warnings:
        print(f"warning: {w}")
    t = ctx.timings
    print(f"done in {t.get('total', 0):.1f} s; results in {ctx.out / 'results.md'}")
