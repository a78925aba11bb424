"""The markdown tables of ``results.md``, one function per section."""

from __future__ import annotations

from typing import Any

from koopman_pendulum.reporting import markdown_table
from koopman_pendulum.reproduce.config import NO_SELECTION
from koopman_pendulum.reproduce.data import data_summary
from koopman_pendulum.reproduce.formatting import (
    basis_cell,
    error_pair,
    fit_options,
    md_num,
    pq_cells,
    selection_cells,
    sweep_header,
)
from koopman_pendulum.reproduce.selection import SweepOutcome

__all__ = ["md_data", "md_edmd", "md_encoder", "md_headline", "md_long", "md_pq", "md_trig"]

#: Columns of a model's test errors beside the paper's, the cells of :func:`_beside_paper`.
_BESIDE_PAPER = ("ε test", "paper ε", "ε_M test", "paper ε_M", "3× ε / ε_M")


def _beside_paper(mean_abs: str, max_abs: str, paper_result: Any, long_pair: str) -> list[str]:
    """The :data:`_BESIDE_PAPER` cells: our test ε and ε_M (formatted), each followed by the
    paper's of ``paper_result`` (``–`` when it is None), then our 3× pair ``long_pair``."""
    pr = paper_result
    return [
        mean_abs,
        "–" if pr is None else md_num(pr.mean_abs),
        max_abs,
        "–" if pr is None else md_num(pr.max_abs),
        long_pair,
    ]


def md_headline(paper_res: dict[str, Any], enc: dict[str, Any]) -> str:
    """One table with the paper's headline numbers beside ours (paper protocol)."""
    from koopman_pendulum.reproduce import paper_reference as ref

    def pair(r: dict[str, Any] | None, ev: str) -> str:
        if r is None or f"{ev}_mean_abs" not in r:
            return "–"
        return f"{md_num(r[f'{ev}_mean_abs'])} / {md_num(r[f'{ev}_max_abs'])}"

    def ppair(pr: Any) -> str:
        return f"{md_num(pr.mean_abs)} / {md_num(pr.max_abs)}"

    rows = []
    for (p, r), pr in zip(paper_res["edmd"].items(), ref.EDMD, strict=True):
        rows.append(
            [
                f"EDMD Jacobi(5,3) p = {p}",
                NO_SELECTION,
                basis_cell(r),
                pair(r, "test"),
                ppair(pr),
                pair(r, "long"),
                "–",
                pair(r, "stability"),
            ]
        )
    lt = ref.LONG_TERM["simulation"]
    for label, oc, pr, plong in (
        ("p-q-EDMD Jacobi(5,3)", paper_res["pq"], ref.PQ_EDMD, None),
        ("trig p-q-EDMD", paper_res["trig"], ref.TRIG_BEST, lt),
    ):
        for sel, r in oc.selections():
            name = (
                f"{label}, {r['family']} p = {pq_cells(r)[0]}, q = {pq_cells(r)[1]}" if r else label
            )
            rows.append(
                [
                    name,
                    sel,
                    basis_cell(r),
                    pair(r, "test"),
                    ppair(pr),
                    pair(r, "long"),
                    ppair(plong) if plong else "–",
                    pair(r, "stability"),
                ]
            )
    oc = enc["sweep"]
    pe, pl = ref.EXPERIMENT["selected"], ref.LONG_TERM["experiment"]
    for sel, r in oc.selections():
        name = "simulated rig: trig p-q-EDMD" + (
            f", {r['family']} p = {pq_cells(r)[0]}, q = {pq_cells(r)[1]}" if r else ""
        )
        rows.append(
            [
                f"{name} (vs filtered; vs true)",
                sel,
                basis_cell(r),
                f"{pair(r, 'test')}; {pair(r, 'test_true')}",
                ppair(pe),
                f"{pair(r, 'long')}; {pair(r, 'long_true')}",
                ppair(pl),
                pair(r, "stability_true"),
            ]
        )
    return markdown_table(
        [
            "model",
            "selection",
            "basis",
            "test ε / ε_M",
            "paper ε / ε_M",
            "3× ε / ε_M",
            "paper 3×",
            "10× ε / ε_M",
        ],
        rows,
    )


def md_data(data: dict[str, list[Any]]) -> str:
    """The data table of a protocol: one row per split."""
    s = data_summary(data)
    rows = [
        [
            split,
            v["n_rollouts"],
            f"{v['samples']} ({'/'.join(str(n) for n in sorted(set(v['samples_each'])))} each)",
            v["rejected_draws"],
            md_num(v["max_abs_x"], 3),
            md_num(v["max_abs_theta_from_hanging"], 3),
        ]
        for split, v in s.items()
    ]
    return markdown_table(
        [
            "split",
            "rollouts",
            "samples (steps)",
            "draws rejected (track)",
            "max |x| [m]",
            "max |θ − π| [rad]",
        ],
        rows,
    )


def md_edmd(res: dict[str, Any], paper: bool) -> str:
    """Traditional EDMD, p = 1 and 2, beside the paper's numbers if ``paper``."""
    from koopman_pendulum.reproduce import paper_reference as ref

    rows = []
    for (p, r), pr in zip(res["edmd"].items(), ref.EDMD, strict=True):
        if r.get("error"):
            rows.append([f"p = {p}", "error", r["error"], *[""] * 7])
            continue
        rows.append(
            [
                f"Jacobi(5,3) full tensor p = {p}",
                f"{r['n_observables']} (+1)",
                pr.basis if paper else "–",
                *_beside_paper(
                    md_num(r["test"]["mean_abs"]),
                    md_num(r["test"]["max_abs"]),
                    pr if paper else None,
                    error_pair(r, "long"),
                ),
                error_pair(r, "stability"),
                md_num(r["spectral_radius"]),
            ]
        )
    return markdown_table(
        ["model", "basis", "paper basis", *_BESIDE_PAPER, "10× ε / ε_M", "ρ(A)"],
        rows,
    )


def md_pq(oc: SweepOutcome, paper: bool) -> str:
    """The p-q-EDMD sweep: both selections, beside the paper's numbers if ``paper``."""
    from koopman_pendulum.reproduce import paper_reference as ref

    pr = ref.PQ_EDMD
    rows = []
    for sel, r in oc.selections():
        c = selection_cells(r)
        rows.append(
            [
                sel,
                *c[:3],
                md_num(r.get("val_mean_abs")) if r else "–",
                *_beside_paper(
                    c[3], c[4], pr if paper else None, error_pair(r, "long") if r else "–"
                ),
                c[5],
            ]
        )
    head = sweep_header(oc)
    if paper:
        head += (
            f" The paper: {ref.PQ_EDMD_DISTINCT_BASES} distinct bases (6 … 173 elements with the "
            f"input), selected basis {pr.basis} elements."
        )
    return (
        head
        + "\n\n"
        + markdown_table(
            ["selection", "p", "q", "basis", "ε val", *_BESIDE_PAPER, "status; fit"],
            rows,
        )
    )


def md_trig(res: dict[str, Any], paper: bool) -> str:
    """The Table 3 analogue: per family both selections, and the overall winners."""
    from koopman_pendulum.reproduce import paper_reference as ref

    rows = []
    for fam, v in res["trig_families"].items():
        h, t = v["honest"], v["paper_style"]
        ph = ref.TRIG_TABLE3.get(fam) if paper else None
        hc, tc = selection_cells(h), selection_cells(t)
        rows.append(
            [
                fam,
                *hc[:5],
                hc[5],
                *tc[:5],
                md_num(ph[0]) if ph else "–",
                md_num(ph[1]) if ph else "–",
            ]
        )
    table = markdown_table(
        [
            "family",
            "honest p",
            "q",
            "basis",
            "ε",
            "ε_M",
            "status; fit",
            "test-sel. p",
            "q",
            "basis",
            "ε",
            "ε_M",
            "paper ε",
            "paper ε_M",
        ],
        rows,
    )
    oc = res["trig"]
    best = ""
    for sel, r in oc.selections():
        if r is not None:
            p, q = pq_cells(r)
            best += (
                f"\n- overall, {sel}: **{r['family']} p = {p}, q = {q}, "
                f"{basis_cell(r)} observables**, "
                f"test ε = {md_num(r.get('test_mean_abs'))}, ε_M = {md_num(r.get('test_max_abs'))} "
                f"({r.get('status')}; {fit_options(r)})"
            )
    if paper:
        b = ref.TRIG_BEST
        best += (
            f"\n- the paper: {b.family} p = {b.p}, q = {b.q}, {b.basis} observables, "
            f"ε = {b.mean_abs}, ε_M = {b.max_abs} (test-selected)"
        )
    return sweep_header(oc) + "\n\n" + table + "\n" + best


def md_long(oc: SweepOutcome, paper: bool, factor_long: int, factor_stab: int) -> str:
    """Long (3×) and stability (10×) rollouts of the selected trig models."""
    from koopman_pendulum.reproduce import paper_reference as ref

    pr = ref.LONG_TERM["simulation"]
    rows = []
    for sel, r in oc.selections():
        if r is None:
            continue
        p, q = pq_cells(r)
        rows.append(
            [
                sel,
                f"{r['family']} p={p} q={q}",
                basis_cell(r),
                md_num(r.get("long_mean_abs")),
                md_num(r.get("long_max_abs")),
                md_num(pr.mean_abs) if paper else "–",
                md_num(pr.max_abs) if paper else "–",
                md_num(r.get("stability_mean_abs")),
                md_num(r.get("stability_max_abs")),
                md_num(r.get("stability_max_abs_prediction")),
                md_num(r.get("spectral_radius")),
            ]
        )
    return markdown_table(
        [
            "selection",
            "model",
            "basis",
            f"{factor_long}× ε",
            f"{factor_long}× ε_M",
            "paper ε",
            "paper ε_M",
            f"{factor_stab}× ε",
            f"{factor_stab}× ε_M",
            f"{factor_stab}× max|x̂|",
            "ρ(A)",
        ],
        rows,
    )


def md_encoder(enc: dict[str, Any]) -> str:
    """Section 4 on the simulated rig: Kalman errors, EDMD and trig selections."""
    from koopman_pendulum.reproduce import paper_reference as ref

    oc = enc["sweep"]
    ps, pl = ref.EXPERIMENT["selected"], ref.LONG_TERM["experiment"]
    k = enc["kalman_test_rms"]
    lines = [
        f"Same excitations and true states as the simulation: {enc['same_true_states']}. "
        f"Kalman RMS errors on the test rollouts: x {md_num(k['x_rms'] * 1e3, 2)} mm, "
        f"v {md_num(k['v_rms'], 4)} m/s, θ {md_num(k['theta_rms'] * 1e3, 2)} mrad, "
        f"ω {md_num(k['omega_rms'], 4)} rad/s.",
        "",
        sweep_header(oc),
        "",
    ]
    rows = []
    e = enc["edmd"]
    if not e.get("error"):
        rows.append(
            [
                "EDMD p = 1 (fixed)",
                "–",
                "–",
                f"{e['n_observables']} (+1)",
                md_num(e["test"]["mean_abs"]),
                md_num(e["test"]["max_abs"]),
                md_num(e["test_true"]["mean_abs"]),
                md_num(e["test_true"]["max_abs"]),
                "–",
                "–",
                "–",
            ]
        )
    for sel, r in oc.selections():
        if r is None:
            continue
        p, q = pq_cells(r)
        rows.append(
            [
                f"trig p-q-EDMD, {sel}",
                f"{r['family']} {p}",
                q,
                basis_cell(r),
                md_num(r.get("test_mean_abs")),
                md_num(r.get("test_max_abs")),
                md_num(r.get("test_true_mean_abs")),
                md_num(r.get("test_true_max_abs")),
                error_pair(r, "long"),
                error_pair(r, "long_true"),
                f"{r.get('status')}; {fit_options(r)}",
            ]
        )
    lines.append(
        markdown_table(
            [
                "model",
                "family p",
                "q",
                "basis",
                "ε vs filtered",
                "ε_M vs filtered",
                "ε vs true",
                "ε_M vs true",
                "3× ε / ε_M (filtered)",
                "3× ε / ε_M (true)",
                "status; fit",
            ],
            rows,
        )
    )
    lines.append(
        f"\nThe paper (real rig): {ps.family} p = {ps.p}, q = {ps.q}, {ps.basis} observables, "
        f"ε = {ps.mean_abs}, ε_M = {ps.max_abs} (selected on ε_M over the test set); best ε "
        f"{ref.EXPERIMENT['best_mean'].mean_abs} with p = 4, q = 0.9 (85 observables); "
        f"long-term (3×) ε = {pl.mean_abs}, ε_M = {pl.max_abs}."
    )
    return "\n".join(lines)
