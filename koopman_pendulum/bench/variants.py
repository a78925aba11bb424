"""Variants of our sweep judged on a benchmark case beside the default: which change helps?

Each variant is the default sweep (:func:`koopman_pendulum.bench.methods.fit_ours`) with some
arguments changed (:data:`OURS_VARIANTS`), selected by the same rule on the same validation
rollouts; its test ε is compared with the case's best pykoop method and with the default's.
Meant for the development seeds (never the benchmark's): the test scores here decide which
change enters the default.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from koopman_pendulum.bench.methods import PYKOOP_METHODS, fit_ours
from koopman_pendulum.bench.pykoop_compare import data_box, method_record

__all__ = ["OURS_VARIANTS", "run_variants"]

#: name -> arguments of :func:`koopman_models.selection.sweep.sweep` that differ from the default.
OURS_VARIANTS: dict[str, dict[str, Any]] = {
    "alpha": {"alpha": (0.0, 1e-6, 1e-3)},
    "alpha_small": {"alpha": (0.0, 1e-8, 1e-6)},
    "margins_wide": {"relift_margin": (0.25, 1.0, 3.0, None)},
    # Ours without OURS_LINEAR_STATES: the cart's position in products too.
    "x_in_products": {"model_kw": {"linear_states": None}},
}


def run_variants(
    data: Mapping[str, Sequence[Any]],
    case: Mapping[str, Any],
    names: Sequence[str],
    *,
    n_jobs: int = 1,
) -> dict[str, dict[str, Any]]:
    """Records of the variants ``names`` on ``data`` (the data of ``case``, a stored benchmark
    case): :func:`~koopman_pendulum.bench.pykoop_compare.method_record` plus ``ratio`` (to the
    case's best pykoop method, test ε) and ``ratio_default`` (to the case's default sweep)."""
    unknown = sorted(set(names) - set(OURS_VARIANTS))
    if unknown:
        raise ValueError(f"unknown variants {unknown}; expected some of {sorted(OURS_VARIANTS)}")
    train, val = list(data["train"]), list(data["validation"])
    box = data_box(train + val)
    pk = min(_num(case["methods"][m]["test_mean_abs"]) for m in PYKOOP_METHODS)
    default = _num(case["methods"]["ours"]["test_mean_abs"])
    out = {}
    for name in names:
        fitted, *_ = fit_ours(train, val, n_jobs=n_jobs, sweep_kw=OURS_VARIANTS[name])
        rec = method_record(fitted, data, box)
        rec["ratio"] = rec["test_mean_abs"] / pk
        rec["ratio_default"] = rec["test_mean_abs"] / default
        out[name] = rec
    return out


def _num(x: float | None) -> float:
    return float("inf") if x is None else float(x)
