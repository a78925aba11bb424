"""``results.md``: the sections in order, and the differences from the paper explained."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import markdown_table
from koopman_pendulum.reproduce.config import CSV_COLUMNS, HONEST, PAPER, PAPER_STYLE, RESONANT
from koopman_pendulum.reproduce.data import data_summary
from koopman_pendulum.reproduce.formatting import basis_cell, grid_text, md_num, pq_cells
from koopman_pendulum.reproduce.tables import (
    md_data,
    md_edmd,
    md_encoder,
    md_headline,
    md_long,
    md_pq,
    md_trig,
)

__all__ = ["build_markdown", "md_differences"]


def _same_family_count(res: dict[str, Any]) -> int:
    """How many families share the most common test ε (4 significant digits) of their
    test-selected basis."""
    from collections import Counter

    vals = [
        md_num(v["paper_style"].get("test_mean_abs"), 4)
        for v in res["trig_families"].values()
        if v["paper_style"] is not None
    ]
    return max(Counter(vals).values()) if vals else 0


def _diverges(r: dict[str, Any]) -> bool:
    """Whether a fixed model's 10× rollout blew up (error above 10 in the mixed units)."""
    v = r.get("stability", {}).get("mean_abs", math.inf)
    return not (math.isfinite(v) and v < 10.0)


def _ratio(ours: Any, paper: float) -> str:
    try:
        v = float(ours)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(v) or v <= 0:
        return "–"
    return f"{paper / v:.1f}× smaller" if v < paper else f"{v / paper:.1f}× larger"


def md_differences(
    paper_res: dict[str, Any], enc: dict[str, Any], data: dict[str, Any], quick: bool = False
) -> str:
    """The bullet list explaining where and why our numbers differ from the paper's."""
    from koopman_pendulum.reproduce import paper_reference as ref

    e1 = paper_res["edmd"][1]
    e2 = paper_res["edmd"][2]
    pq = paper_res["pq"].honest
    tr = paper_res["trig"].honest
    trp = paper_res["trig"].paper_style
    s = data_summary(data)
    swing = max(v["max_abs_theta_from_hanging"] for v in s.values())
    swing_test = s["test"]["max_abs_theta_from_hanging"]
    items = [
        "- **Physics.** We integrate the corrected Lagrangian equations of DESIGN.md, not the "
        "paper's eq. 2 (whose angular denominator is dimensionally inconsistent and whose cart "
        "equation lacks the `m g sin θ cos θ` coupling). With the paper's amplitudes and this "
        f"physics the rod swings at most {swing_test:.2f} rad from hanging on the test rollouts "
        f"({swing:.2f} rad over all splits): over 2.45 s "
        "every basis predicts well, so our errors are several times below the paper's and the "
        "bases barely differ on the short test; the 3× and 10× rollouts and the resonant protocol "
        "are where they do. The paper's larger errors may come from its eq. 2 (other dynamics), "
        "which we cannot check. We do not tune the protocol to match.",
    ]
    if not e1.get("error"):
        items.append(
            f"- **EDMD p = 1**: ε = {md_num(e1['test']['mean_abs'])} vs the paper's 1.31 "
            f"({_ratio(e1['test']['mean_abs'], 1.31)}). **p = 2** (81 observables): ε = "
            f"{md_num(e2.get('test', {}).get('mean_abs'))} vs 1.77; the paper also saw p = 2 get "
            "worse than p = 1 and blamed numerical issues; here the full tensor p = 2 fit has "
            f"ρ(A) = {md_num(e2.get('spectral_radius'))} and its 10× open-loop rollout "
            f"{'diverges' if _diverges(e2) else 'stays bounded'} (p = 1: ρ = "
            f"{md_num(e1.get('spectral_radius'))}, "
            f"{'diverges' if _diverges(e1) else 'stays bounded'})."
        )
    grid = "the reduced grid of --quick" if quick else "the paper's grid"
    if pq is not None:
        items.append(
            f"- **p-q-EDMD**: {len(paper_res['pq'].rows)} distinct bases over {grid} "
            f"(the paper: 12; the p-q rule `‖α‖_q < p` of DESIGN.md reproduces the paper's sizes). "
            f"Validation selects {basis_cell(pq)} observables (paper: 33); test ε "
            f"{md_num(pq.get('test_mean_abs'))} vs 0.62. Pruning is the robust variant of "
            "koopman_models (the paper's eq. 11 divides by |ψ(y)|, which crosses zero)."
        )
    if tr is not None:
        items.append(
            f"- **Trig p-q-EDMD**: validation selects {tr['family']} p = {pq_cells(tr)[0]}, q = "
            f"{pq_cells(tr)[1]} ({basis_cell(tr)}), test ε = {md_num(tr.get('test_mean_abs'))} "
            f"(paper: Laguerre p = 4, q = 0.7, 65, ε = 0.1712). "
            + (
                f"Selecting on test instead gives {trp['family']} p = {pq_cells(trp)[0]}, q = "
                f"{pq_cells(trp)[1]}, ε = {md_num(trp.get('test_mean_abs'))}. "
                if trp is not None
                else ""
            )
            + "The family ranking is not reproducible in principle: a p-q set is downward closed, "
            "so without pruning every family spans the same functions and differs only in "
            "conditioning (DESIGN.md); the paper's ranking reflects its numerics and its test-set "
            f"selection. Here {_same_family_count(paper_res)} of the "
            f"{len(paper_res['trig_families'])} families' test-selected bases give the same test "
            "ε to 4 significant digits. The trig bases are nearly rank-deficient (cos² + sin² = 1, "
            "and "
            "sin θ ≈ π − θ near hanging), so the plain least-squares fit often has spurious "
            "eigenvalues above 1 and diverges over long horizons; we sweep the paper's plain fit "
            "and koopman_models' stability-constrained fit (`stabilize='clip'`) side by side and "
            "let the validation set (with the sweep's 10× stability check) choose."
        )
    items += [
        "- **Scaling.** The paper does not say how data are mapped into each family's domain; we "
        "use koopman_models' default (`scaling='domain'`: the training range of each embedded "
        "variable onto the family's domain), which changes conditioning and pruning, not the span.",
        "- **Selection on test.** The paper picks its bases on the test set; those numbers are "
        "optimistic. Our honest rows select on 3 validation rollouts (never on test); the "
        "paper-style rows are given for comparison only.",
        "- **Simulated rig.** Encoder noise and quantization are assumptions (EncoderNoise's "
        "defaults: 0.1 mm and 4096 counts/turn, σ 0.5 mm and 1 mrad); the real rig has unmodelled "
        "friction, backlash and motor dynamics, so the paper's experimental errors (ε 0.85) are "
        "not comparable in size; the filtered data here differ from the truth only by the Kalman "
        "filter's lag and noise.",
        "- **Basis counts.** `basis` is the number of state observables after dropping dependent "
        "columns and pruning; `(+1)` is the input, as the paper counts (its 17 = 16 + 1).",
    ]
    del ref
    return "\n".join(items)


def _section_variants(ctx, paper_data, res_data, paper_res, res_res) -> list[str]:
    """Section 8 (when the variants ran): both protocols' tables and the ordering they find."""
    from koopman_pendulum.reproduce.variants import ORDERING_TEXT, md_variants

    if "variants" not in paper_res:
        return []
    return [
        "## 8. Bilinear re-lifted variants: honest trig vs p-q vs EDMD",
        "",
        "The sweeps of sections 2 and 3 again, with bilinear input lifting "
        "(`inputs='bilinear'`: regressors `[Ψ(x), u, u Ψ(x)]`) and the re-lifted predictor "
        "with clipping (`predictor='relifted'`, `relift_margin` "
        f"{' or '.join(str(m) for m in ctx.grids.relift_margins)}), the variants of the "
        "default sweep grid; *all variants* selects on validation over both tables. Every row "
        "is validation-selected (honest); θ errors wrapped.",
        "",
        f"### {PAPER.title}",
        "",
        md_variants(paper_res["variants"], paper_data),
        "",
        f"### {RESONANT.title}",
        "",
        md_variants(res_res["variants"], res_data),
        "",
        ORDERING_TEXT,
        "",
    ]


def build_markdown(ctx, paper_data, res_data, paper_res, enc, res_res, radii) -> str:
    """The whole ``results.md``: headline, data, sections 1-7, differences, files, timings."""
    g = ctx.grids
    t = ctx.timings
    parts = [
        "# Reproduction of Garcia-Tenorio et al. (2021), trigonometric embeddings in p-q-EDMD",
        "",
        f"Command: `koopman-pendulum reproduce --seed {ctx.seed} --out {ctx.out}"
        f"{' --quick' if g.quick else ''} --n-jobs {ctx.n_jobs}` "
        f"({'quick grids' if g.quick else 'full grids'}); total {t.get('total', 0):.1f} s.",
        "",
        "**How to read the tables.** ε is the mean and ε_M the max absolute error over all states "
        "and samples of an open-loop rollout from each rollout's first state with its recorded "
        "inputs (the paper's metric, states in m, m/s, rad, rad/s mixed). "
        f"*{HONEST}*: the basis is chosen on the validation rollouts (stable models only, smallest "
        f"ε); the test rollouts never influence it: these are the honest numbers. *{PAPER_STYLE}*: "
        "the basis with the smallest test ε, as the paper selects; optimistic, for comparison "
        "only. `status` is the sweep's stability verdict (`ok`, `unstable`: spectral radius > "
        "1.001, `diverged`: a 10× validation rollout leaves 10× the data's range); `fit` is the "
        "least-squares variant.",
        "",
        "## Headline: the paper's numbers beside ours (paper protocol)",
        "",
        md_headline(paper_res, enc),
        "",
        "Details, per-family tables and the resonant protocol below; the reasons for the "
        "differences at the end.",
        "",
        "## Data",
        "",
        f"### {PAPER.title}",
        "",
        f"A ∈ {PAPER.amplitude}, ω ∈ (π, 3π) rad/s, φ ∈ (0, 2π), from hanging at rest; "
        "dt = 0.01 s; a rollout whose cart leaves the ±0.5 m track is redrawn.",
        "",
        md_data(paper_data),
        "",
        f"### {RESONANT.title}",
        "",
        f"A ∈ {RESONANT.amplitude}, ω ∈ {RESONANT.omega} rad/s (√(g/l) = 5.18 rad/s), φ ∈ (0, 2π).",
        "",
        md_data(res_data),
        "",
        "## 1. Traditional EDMD (paper section 2, Figure 3)",
        "",
        md_edmd(paper_res, True),
        "",
        "## 2. p-q-EDMD, Jacobi(5, 3) with pruning (Figure 4)",
        "",
        md_pq(paper_res["pq"], True),
        "",
        "## 3. Trig p-q-EDMD on θ: Table 3 analogue (Figure 5)",
        "",
        f"{grid_text(g.trig)}. Per family: the honest "
        "(validation-selected) basis and the paper-style (test-selected) one, with the paper's "
        "Table 3 beside.",
        "",
        md_trig(paper_res, True),
        "",
        "## 4. Long-term rollouts (Figure 9)",
        "",
        md_long(paper_res["trig"], True, PAPER.long_factor, PAPER.stability_factor),
        "",
        "## 5. Simulated rig: encoders + Kalman filters (section 4, Figures 7, 8)",
        "",
        f"Measurements [x, θ] only; velocities from the two constant-acceleration Kalman filters; "
        f"models fitted on the filtered data; trig sweep: {grid_text(g.encoder)}. "
        "Errors against the filtered states (what the "
        "paper could measure) and against the true states.",
        "",
        md_encoder(enc),
        "",
        f"## 6. {RESONANT.title}",
        "",
        "### Traditional EDMD",
        "",
        md_edmd(res_res, False),
        "",
        "### p-q-EDMD, Jacobi(5, 3) with pruning",
        "",
        md_pq(res_res["pq"], False),
        "",
        "### Trig p-q-EDMD (Table 3 analogue)",
        "",
        f"{grid_text(g.resonant)}.",
        "",
        md_trig(res_res, False),
        "",
        "### Long-term rollouts",
        "",
        md_long(res_res["trig"], False, RESONANT.long_factor, RESONANT.stability_factor),
        "",
        "## 7. Eigenvalues of the selected models (eigenvalues.png)",
        "",
        markdown_table(
            ["model", "spectral radius (constant mode removed)"],
            [[k, md_num(v, 6)] for k, v in radii.items()],
        ),
        "",
        *_section_variants(ctx, paper_data, res_data, paper_res, res_res),
        "## Where our numbers differ from the paper's, and why",
        "",
        md_differences(paper_res, enc, paper_data, quick=ctx.grids.quick),
        "",
        "## Files",
        "",
        "- `results.csv`: every row of these tables (columns: "
        + ", ".join(f"`{c}`" for c in CSV_COLUMNS)
        + "); `eval` is the evaluation set (`test`, `long` = 3×, `stability` = 10×, `*_true` = "
        "against the true states of the measured rollouts).",
        "- `results.json`: the same figures machine-readable, with data summaries and timings.",
        "- `sweeps/*.csv`: every distinct basis of every sweep, validation and held-out errors.",
        "- `models/*.npz`: "
        + ", ".join(f"`{Path(v).name}`" for v in ctx.models.values())
        + " (load with `koopman_models.PQEDMD.load`).",
        "- figures: " + ", ".join(f"`{f}`" for f in ctx.figures) + ".",
        "",
        "## Timings [s]",
        "",
        markdown_table(["stage", "seconds"], [[k, f"{v:.2f}"] for k, v in ctx.timings.items()]),
    ]
    if ctx.warnings:
        parts += ["", "## Warnings", ""] + [f"- {w}" for w in ctx.warnings]
    return "\n".join(parts) + "\n"
