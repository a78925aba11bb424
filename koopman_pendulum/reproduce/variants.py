"""Section 8 of the reproduction: the bilinear re-lifted variants, honest trig vs p-q vs EDMD.

For each protocol, two more sweeps on the same data and grids as sections 2 and 3, with
``inputs="bilinear"``, ``predictor="relifted"``, ``relift_margin`` in ``Grids.relift_margins``
(0.25, 1.0 and 3.0, as the default grid of :func:`koopman_models.selection.sweep.sweep`; 0.25 only
with
``--quick``):

- **p-q-EDMD** Jacobi(5, 3), the p-q grid of section 2, robust pruning, no trig;
- **trig p-q-EDMD**, the trig grid of section 3 (families × p × q), in ``append`` and
  ``replace`` trig modes (plain least squares: re-lifting with clipping bounds the rollouts, the
  stabilised fit is not needed).

Their held-out errors wrap θ (the replace-mode models return θ in (-π, π]). Three honest rows per
model: the plain grid (sections 2 / 3), the bilinear re-lifted sweep alone, and
**all variants** (the validation selection over the union of both tables: the stable row with the
smallest validation ε, first in order on ties). The rows go to ``results.csv`` as table
``variants``, after every row of the paper's tables (which stay as they were).
"""

from __future__ import annotations

import math
from typing import Any

from koopman_pendulum.reporting import markdown_table
from koopman_pendulum.reproduce.config import HONEST, THETA, Protocol, TrigGrid
from koopman_pendulum.reproduce.context import Context, timed
from koopman_pendulum.reproduce.formatting import basis_cell, error_pair, md_num, pq_cells, score
from koopman_pendulum.reproduce.selection import SweepOutcome, heldout_sweep
from koopman_pendulum.reproduce.stages import add_model_rows, write_sweep_csv

__all__ = ["ORDERING_TEXT", "VARIANT", "md_variants", "ordering", "run_variants"]

#: The new variant's options (those of the default sweep grid's bilinear candidates; the clipping
#: margins are ``Grids.relift_margins``).
VARIANT: dict[str, Any] = {"inputs": ["bilinear"], "predictor": ["relifted"]}


#: Why the ordering comes out as it does (measured; see the module docstring).
ORDERING_TEXT = (
    "**Why this ordering.** The cart's force enters the angular acceleration through "
    "`cos θ · u / (l D(θ))` and gravity through `sin θ`. A trigonometric basis holds `cos θ` and "
    "`sin θ` exactly and, with bilinear inputs, `u cos θ` as one of its `u ψ(x)` terms, so the "
    "honest trig row gains one to two orders of magnitude over p-q-EDMD once the bilinear "
    "variants are in its grid. A p-q basis on `[x, v, θ, ω]` can only approximate these terms by "
    "polynomials of θ over swings of up to about 2 rad (the degree-3 Taylor error of `cos θ` is "
    "`θ⁴/24` ≈ 0.7 at 2 rad), and with linear inputs (sections 2 and 3) no basis represents "
    "`u cos θ` at all: that is why the plain trig rows were no better than p-q-EDMD there (the "
    "old ordering). p-q-EDMD and EDMD p = 1 are both polynomial in θ; the bilinear p-q terms "
    "`u θ^k` approximate `u cos θ` the better the higher p (seed 0, full grid, p = 5: test ε "
    "0.0085 vs 0.0505 on the paper protocol, 0.077 vs 0.44 on the resonant one; with the p ≤ 3 "
    "of `--quick` they help little), and the fixed EDMD basis (no selection, no stability "
    "check) diverges at 10× on the paper protocol while every validation-selected row stays "
    "bounded."
)


def _union_honest(*outcomes: SweepOutcome) -> dict[str, Any] | None:
    from koopman_models.selection.rule import select_best

    rows = [r for oc in outcomes for r in oc.rows]
    return select_best(rows, fallback_unstable=True)


def _variant_label(r: dict[str, Any] | None) -> str:
    if r is None:
        return ""
    if r.get("inputs") == "bilinear":
        trig = f", trig {r['trig_mode']}" if r.get("trig") else ""
        return f"bilinear, {r.get('predictor')} (margin {r.get('relift_margin')}){trig}"
    return "linear input, lifted" + (f", stabilize={r['stabilize']}" if r.get("stabilize") else "")


def run_variants(
    ctx: Context,
    protocol: Protocol,
    data: dict[str, list[Any]],
    res: dict[str, Any],
    grid: TrigGrid,
) -> dict[str, Any]:
    """The bilinear re-lifted sweeps of one protocol and the honest rows of section 8."""
    from pendulum_env.datasets import as_tuples

    name = protocol.name
    g = ctx.grids
    train, val = as_tuples(data["train"]), as_tuples(data["val"])
    evalsets = {k: as_tuples(data[k]) for k in ("test", "long", "stability")}
    angles = (THETA,)
    with timed(ctx, f"{name}.variants.pq"):
        pq = heldout_sweep(
            ctx,
            "pq_jacobi_bilinear",
            train,
            val,
            evalsets,
            angles,
            **g.pq_sweep_keywords(),
            trig_mode=["append"],
            relift_margin=list(g.relift_margins),
            **VARIANT,
        )
    write_sweep_csv(ctx, name, pq)
    with timed(ctx, f"{name}.variants.trig"):
        trig = heldout_sweep(
            ctx,
            "trig_bilinear",
            train,
            val,
            evalsets,
            angles,
            **grid.sweep_keywords(),
            trig_mode=["append", "replace"],
            relift_margin=list(g.relift_margins),
            **VARIANT,
        )
    write_sweep_csv(ctx, name, trig)
    out = {
        "edmd": res["edmd"][1],
        "pq_plain": res["pq"].honest,
        "pq_bilinear": pq.honest,
        "pq_all": _union_honest(res["pq"], pq),
        "trig_plain": res["trig"].honest,
        "trig_bilinear": trig.honest,
        "trig_all": _union_honest(res["trig"], trig),
        "sweeps": {"pq": pq, "trig": trig},
    }
    for key, label in (
        ("pq_bilinear", "p-q-EDMD Jacobi(5,3), bilinear re-lifted"),
        ("pq_all", "p-q-EDMD Jacobi(5,3), all variants"),
        ("trig_bilinear", "trig p-q-EDMD, bilinear re-lifted"),
        ("trig_all", "trig p-q-EDMD, all variants"),
    ):
        r = out[key]
        if r is not None:
            add_model_rows(
                ctx, name, "variants", label, HONEST, r, tuple(evalsets), note=_variant_label(r)
            )
    return out


def _test(r: dict[str, Any] | None) -> float:
    v = None if r is None else score(r, "test")
    return float(v) if v is not None else math.inf


def _bounded(r: dict[str, Any] | None, box: float) -> bool:
    """Whether the 10× rollout stays finite and within ``box`` (10× the largest |state|)."""
    if r is None:
        return False
    peak = score(r, "stability", "max_abs_prediction")
    return peak is not None and math.isfinite(peak) and peak <= box


def ordering(v: dict[str, Any]) -> dict[str, Any]:
    """Test ε of the honest all-variant trig and p-q rows and EDMD p = 1, and whether
    trig ≤ p-q ≤ EDMD."""
    t, p, e = _test(v["trig_all"]), _test(v["pq_all"]), _test(v["edmd"])
    return {"trig": t, "pq": p, "edmd": e, "trig_le_pq": t <= p, "pq_le_edmd": p <= e}


def md_variants(v: dict[str, Any], data: dict[str, list[Any]]) -> str:
    """The table of section 8 for one protocol and the ordering it finds."""
    import numpy as np

    states = np.concatenate([np.asarray(r.states) for r in data["train"] + data["val"]])
    box = 10.0 * float(np.max(np.abs(states)))
    swing = float(np.max(np.abs(states[:, THETA] - np.pi)))

    def errors(r: dict[str, Any]) -> list[str]:
        """Test, 3× and 10× ``ε / ε_M``, and whether the 10× rollout stays bounded."""
        pairs = [error_pair(r, split) for split in ("test", "long", "stability")]
        return [*pairs, "yes" if _bounded(r, box) else "no"]

    rows = []
    e = v["edmd"]
    if not e.get("error"):
        edmd = ["EDMD Jacobi(5,3) p = 1 (fixed)", "–", f"{e['n_observables']} (+1)"]
        rows.append([*edmd, "linear input, lifted", *errors(e)])
    for key, label in (
        ("pq_plain", "p-q-EDMD, plain grid (section 2)"),
        ("pq_bilinear", "p-q-EDMD, bilinear re-lifted"),
        ("pq_all", "**p-q-EDMD, all variants**"),
        ("trig_plain", "trig p-q-EDMD, plain grid (section 3)"),
        ("trig_bilinear", "trig p-q-EDMD, bilinear re-lifted"),
        ("trig_all", "**trig p-q-EDMD, all variants**"),
    ):
        r = v[key]
        if r is None:
            rows.append([label, *["–"] * 7])
            continue
        p, q = pq_cells(r)
        cells = [label, f"{r['family']} p={p} q={q}", basis_cell(r), _variant_label(r)]
        rows.append([*cells, *errors(r)])
    table = markdown_table(
        [
            "model (validation-selected)",
            "basis",
            "size",
            "variant",
            "test ε / ε_M",
            "3× ε / ε_M",
            "10× ε / ε_M",
            "10× bounded",
        ],
        rows,
    )
    o = ordering(v)
    holds = o["trig_le_pq"] and o["pq_le_edmd"]
    bounded = all(_bounded(v[k], box) for k in ("trig_all", "pq_all")) and _bounded(e, box)
    text = (
        f"Ordering on test ε (all-variant honest rows): trig {md_num(o['trig'])}, p-q "
        f"{md_num(o['pq'])}, EDMD p = 1 {md_num(o['edmd'])}: trig ≤ p-q ≤ EDMD "
        f"**{'holds' if holds else 'does not hold'}** "
        f"(trig ≤ p-q: {'yes' if o['trig_le_pq'] else 'no'}, p-q ≤ EDMD: "
        f"{'yes' if o['pq_le_edmd'] else 'no'}); all three bounded at 10×: "
        f"{'yes' if bounded else 'no'}. Swings up to {swing:.2f} rad from hanging (train and "
        f"validation). 10× bounded: finite and within 10× the largest |state| of the data "
        f"({box:.3g})."
    )
    return table + "\n\n" + text
