"""The paper's reported numbers (Garcia-Tenorio et al., Mathematics 2021, 9, 1119).

Transcribed from the table "The paper's reported numbers" of the project's DESIGN.md and from the
paper's sections 2-4. ``None`` where the paper gives no number. The paper selects its bases on the
test set (it has no validation split), so these numbers are "paper-style" (test-selected).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = [
    "DATA",
    "EDMD",
    "EXPERIMENT",
    "LONG_TERM",
    "PQ_EDMD",
    "TRIG_BEST",
    "TRIG_TABLE3",
    "PaperResult",
    "as_dict",
]


@dataclass(frozen=True)
class PaperResult:
    """One reported result: model, family, p, q, basis size (with the input), ε, ε_M."""

    model: str
    family: str | None
    p: int | None
    q: float | None
    basis: int | None
    mean_abs: float | None
    max_abs: float | None
    note: str = ""


#: Section 2 data protocol: 5 training rollouts (1110 samples), 2 test (490), a long one 3x.
DATA: dict[str, Any] = {
    "n_train": 5,
    "train_samples": 1110,
    "n_test": 2,
    "test_samples": 490,
    "long_factor": 3,
    "dt": 0.01,
    "amplitude": (0.1, 1.0),
    "omega": ("pi", "3 pi"),
    "phase": (0.0, "2 pi"),
}

#: Traditional EDMD, Jacobi(5, 3) full tensor (section 2, Figure 3). Basis sizes include the input.
EDMD: tuple[PaperResult, ...] = (
    PaperResult("EDMD full tensor", "jacobi", 1, None, 17, 1.31, 11.79),
    PaperResult("EDMD full tensor", "jacobi", 2, None, 81, 1.77, 8.43),
)

#: p-q-EDMD, Jacobi, p in {2, 3, 5}, q in {0.3 … 1.3}, pruning (section 2, Figure 4).
PQ_EDMD = PaperResult(
    "p-q-EDMD",
    "jacobi",
    3,
    None,
    33,
    0.62,
    4.85,
    note="12 distinct bases, from 6 to 173 elements; the selected one has maximum order 3",
)
PQ_EDMD_DISTINCT_BASES = 12

#: Table 3: trig p-q-EDMD, best basis per family (p in {2, 3, 4, 5}, q in {0.3 … 1.3}).
TRIG_TABLE3: dict[str, tuple[float, float]] = {
    "hermite": (0.2008, 2.6163),
    "legendre": (0.2108, 3.3836),
    "laguerre": (0.1712, 2.4686),
    "chebyshev_t": (0.2211, 3.8535),
    "chebyshev_u": (0.2163, 2.4432),
    "gegenbauer": (0.1916, 2.5652),
    "jacobi": (0.2092, 3.6033),
}
#: The overall winner of Table 3 (Figure 5).
TRIG_BEST = PaperResult("trig p-q-EDMD", "laguerre", 4, 0.7, 65, 0.1712, 2.4686)

#: Long-term rollout (3x longer) with the selected trig model (Figure 9).
LONG_TERM: dict[str, PaperResult] = {
    "simulation": PaperResult("trig p-q-EDMD long-term (3x)", "laguerre", 4, 0.7, 65, 0.75, 6.05),
    "experiment": PaperResult(
        "trig p-q-EDMD long-term (3x), experiment", "chebyshev_t", 2, 1.1, 18, 0.72, 7.31
    ),
}

#: Section 4, noisy encoders + Kalman filters (real rig): p in {2, 3, 4}, q in {0.1 … 1.3}.
EXPERIMENT: dict[str, PaperResult] = {
    "selected": PaperResult(
        "trig p-q-EDMD, experiment",
        "chebyshev_t",
        2,
        1.1,
        18,
        0.85,
        11.79,
        note="chosen on ε_M, which the paper says is the same for every family",
    ),
    "best_mean": PaperResult("trig p-q-EDMD, experiment (best ε)", None, 4, 0.9, 85, 0.57, None),
}


def as_dict() -> dict[str, Any]:
    """Every reported number as plain JSON-ready data."""
    from dataclasses import asdict

    return {
        "data": dict(DATA),
        "edmd": [asdict(r) for r in EDMD],
        "pq_edmd": asdict(PQ_EDMD),
        "pq_edmd_distinct_bases": PQ_EDMD_DISTINCT_BASES,
        "trig_table3": {k: {"mean_abs": v[0], "max_abs": v[1]} for k, v in TRIG_TABLE3.items()},
        "trig_best": asdict(TRIG_BEST),
        "long_term": {k: asdict(v) for k, v in LONG_TERM.items()},
        "experiment": {k: asdict(v) for k, v in EXPERIMENT.items()},
    }
