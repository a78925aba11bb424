"""One benchmark case (protocol × seed): every method on the same data, scored on the test set.

For each method (:mod:`koopman_pendulum.bench.methods`, all selected on the validation rollouts
only) the case records the selected configuration, validation ε, test ε and ε_M (all states,
all samples, θ wrapped), the fit + selection time, and whether the **10× rollout** stays bounded:
each test rollout predicted from its first state with its inputs repeated 10 times
(``numpy.tile``) must be finite and stay within ``|x̂_j - c_j| ≤ 10 w_j``, with ``c``, ``w`` the
centre and width of each state over the training and validation states, θ's distance taken on
the circle (the sweep's rule, applied to the test inputs; the deviation with θ unwrapped is
recorded too, ``long_max_dev_unwrapped``). ``ratio`` = ours / the better of pykoop's two predictors.

Every method is recorded twice: as selected (fitted on the training rollouts, :data:`METHODS`)
and refitted on training + validation after the selection (:data:`REFIT_METHODS`, ratios
``ratio_refit`` / ``ratio_dmd_refit``; :mod:`koopman_pendulum.bench.methods`).

:func:`run_case` returns a JSON-ready dict; :func:`summary_markdown` turns a list of them into
the per-protocol table (median and range over seeds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.selection.candidate import StabilityRule, state_deviations
from koopman_pendulum.bench.methods import (
    ANGLE_STATES,
    REFIT_SUFFIX,
    Fitted,
    fit_dmd,
    fit_ours,
    fit_pykoop,
    refit_ours,
    rollout_errors,
    selected_fitted,
)
from koopman_pendulum.bench.subgrids import SUBGRIDS, passing_in_order, subgrid_selections

__all__ = [
    "LONG_FACTOR",
    "METHODS",
    "REFIT_METHODS",
    "bounded_long_rollout",
    "cell_markdown",
    "data_box",
    "method_record",
    "ratios_to_references",
    "run_case",
    "subgrid_markdown",
    "summary_markdown",
]

METHODS: tuple[str, ...] = ("ours", "pykoop_relifted", "pykoop_lifted", "dmd")
#: The same methods refitted on training + validation after their selection.
REFIT_METHODS: tuple[str, ...] = tuple(m + REFIT_SUFFIX for m in METHODS)
#: Length of the long rollout (multiple of each test rollout) and the allowed deviation (widths).
LONG_FACTOR = 10


def data_box(rollouts: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Centre and width of every state over ``rollouts`` (the 10× rule's box)."""
    states = np.concatenate([s for s, _, _ in rollouts])
    lo, hi = states.min(axis=0), states.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(hi - lo, 1e-12)


def bounded_long_rollout(
    fitted: Fitted,
    test: Sequence[Any],
    center: np.ndarray,
    width: np.ndarray,
    angles: Sequence[int] = ANGLE_STATES,
) -> tuple[bool, float, float]:
    """(bounded, largest deviation in widths, the same with θ unwrapped) of the 10× rollouts of
    the test inputs; θ's deviation is measured on the circle (a rollout that goes over the top
    keeps turning, as the plant does; :mod:`koopman_models.selection.candidate`)."""
    dev = dev_unwrapped = 0.0
    for s, u, _ in test:
        try:
            with np.errstate(all="ignore"):
                x = np.asarray(fitted.predict(s[0], np.tile(u, (LONG_FACTOR, 1))), dtype=float)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, OverflowError):
            return False, math.inf, math.inf
        if not np.all(np.isfinite(x)):
            return False, math.inf, math.inf
        dev = max(dev, float(np.max(state_deviations(x, center, width, angles))))
        dev_unwrapped = max(dev_unwrapped, float(np.max(np.abs(x - center) / width)))
    return dev <= LONG_FACTOR, dev, dev_unwrapped


def method_record(fitted: Fitted, data: Mapping[str, Any], box: tuple[Any, Any]) -> dict:
    """A method's record of one case: configuration, validation and test ε, the 10× check."""
    test = rollout_errors(fitted.predict, data["test"])
    bounded, dev, dev_unwrapped = bounded_long_rollout(fitted, data["test"], *box)
    return {
        "config": fitted.config,
        "val_mean_abs": fitted.val_mean_abs,
        "test_mean_abs": test["mean_abs"],
        "test_max_abs": test["max_abs"],
        "bounded_10x": bounded,
        "long_max_dev": dev,
        "long_max_dev_unwrapped": dev_unwrapped,
        "fit_time": fitted.fit_time,
        **fitted.extra,
    }


def _subgrid_records(
    res: Any,
    rule: StabilityRule,
    train: list[Any],
    val: list[Any],
    data: Mapping[str, Any],
    box: tuple[Any, Any],
    methods: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    """Test scores of the selections of :data:`koopman_pendulum.bench.subgrids.SUBGRIDS`
    (as selected and refitted under the sweep's ``rule``), with their ratios to the same
    pykoop / DMD records."""
    out: dict[str, Any] = {}
    for name, sel in subgrid_selections(res, train, rule).items():
        if sel is None:
            out[name] = None
            continue
        row, model, n_rows = sel
        chosen = selected_fitted("ours", row, model, math.nan, {"n_candidates": n_rows})
        passing = passing_in_order(res, train, rule, SUBGRIDS[name])
        refit = refit_ours(chosen, model, passing, res.configs, train, val, rule)
        rec = {"id": row["id"], "same_as_default": row["id"] == res.best_row["id"]}
        for key, fit in (("selected", chosen), ("refit", refit)):
            r = method_record(fit, data, box)
            sfx = REFIT_SUFFIX if key == "refit" else ""
            pk = min(methods[f"pykoop_{p}{sfx}"]["test_mean_abs"] for p in ("relifted", "lifted"))
            r["ratio"] = r["test_mean_abs"] / pk if pk > 0 else None
            r["ratio_dmd"] = r["test_mean_abs"] / methods["dmd" + sfx]["test_mean_abs"]
            rec[key] = r
        out[name] = rec
    return out


def ratios_to_references(
    methods: Mapping[str, Mapping[str, Any]], suffix: str
) -> tuple[Any, float]:
    """(ours / better pykoop, ours / DMD) of the methods with the name ``suffix``."""
    ours = methods["ours" + suffix]["test_mean_abs"]
    pk = min(methods[f"pykoop_{p}{suffix}"]["test_mean_abs"] for p in ("relifted", "lifted"))
    # ours / inf = 0 when pykoop diverged
    return (ours / pk if pk > 0 else None), ours / methods["dmd" + suffix]["test_mean_abs"]


def run_case(
    data: Mapping[str, Sequence[Any]],
    *,
    quick: bool = False,
    n_jobs: int = 2,
    symmetry: Any = None,
) -> dict:
    """Fit every method on ``data["train"]`` (with its mirror images under ``symmetry``, the
    same for every method), select on ``data["validation"]``, score on ``data["test"]``;
    returns ``{"methods": {name: record}, "ratio", "ratio_dmd", "ratio_refit",
    "ratio_dmd_refit", "data", "theta_range"}``."""
    train, val = list(data["train"]), list(data["validation"])
    fitted: dict[str, Fitted] = {}
    fitted["ours"], fitted["ours" + REFIT_SUFFIX], res, rule = fit_ours(
        train, val, quick=quick, n_jobs=n_jobs, symmetry=symmetry
    )
    orders = (1, 2) if quick else (1, 2, 3)
    fitted.update(fit_pykoop(train, val, orders=orders, symmetry=symmetry))
    fitted["dmd"], fitted["dmd" + REFIT_SUFFIX] = fit_dmd(train, val, symmetry=symmetry)
    box = data_box(train + val)
    methods = {name: method_record(fitted[name], data, box) for name in METHODS + REFIT_METHODS}
    ratio, ratio_dmd = ratios_to_references(methods, "")
    ratio_refit, ratio_dmd_refit = ratios_to_references(methods, REFIT_SUFFIX)
    subgrids = _subgrid_records(res, rule, train, val, data, box, methods)
    theta = np.concatenate([s[:, 2] for s, _, _ in train + val])
    return {
        "methods": methods,
        "ratio": ratio,
        "ratio_dmd": ratio_dmd,
        "ratio_refit": ratio_refit,
        "ratio_dmd_refit": ratio_dmd_refit,
        "subgrids": subgrids,
        "data": {
            split: {
                "n_rollouts": len(data[split]),
                "n_pairs": int(sum(len(u) for _, u, _ in data[split])),
            }
            for split in ("train", "validation", "test")
        },
        "theta_range": [float(theta.min()), float(theta.max())],
    }


def _fmt(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "inf" if x is not None and x == math.inf else "—"
    return f"{x:.2g}" if abs(x) < 100 else f"{x:.3g}"


def _med_range(values: Sequence[float | None]) -> str:
    v = [x if x is not None else math.inf for x in values]
    if not v:
        return "—"
    return f"{_fmt(float(np.median(v)))} [{_fmt(min(v))}–{_fmt(max(v))}]"


def summary_markdown(
    cases: Sequence[Mapping[str, Any]], *, refit: bool = False, suffix: str = ""
) -> str:
    """Per protocol: median [min–max] over seeds of the test ε of every method, the ratios,
    the fraction of seeds whose 10× rollout stays bounded, and the median fit time of ours.
    ``refit``: the methods refitted on training + validation (:data:`REFIT_METHODS`); ``suffix``:
    the methods named ``<method><suffix>`` (e.g. ``"_cv"``, the cross-validated ones)."""
    suffix = REFIT_SUFFIX if refit else suffix
    names = tuple(m + suffix for m in METHODS)
    header = [
        "protocol",
        "seeds",
        "ours ε",
        "pykoop re-lifted ε",
        "pykoop lifted ε",
        "DMD ε",
        "ours / pykoop",
        "ours / DMD",
        "bounded 10× (ours, pk re, pk lift, DMD)",
        "ours fit [s]",
        "pykoop fit [s]",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for proto in dict.fromkeys(c["protocol"] for c in cases):
        cs = [c for c in cases if c["protocol"] == proto]
        m = {k: [c["methods"][k] for c in cs] for k in names}
        bounded = ", ".join(f"{sum(r['bounded_10x'] for r in m[k])}/{len(cs)}" for k in names)
        cells = [proto, str(len(cs))]
        cells += [_med_range([r["test_mean_abs"] for r in m[k]]) for k in names]
        cells += [
            _med_range([c["ratio" + suffix] for c in cs]),
            _med_range([c["ratio_dmd" + suffix] for c in cs]),
        ]
        cells += [
            bounded,
            f"{np.median([r['fit_time'] for r in m[names[0]]]):.0f}",
            f"{np.median([r['fit_time'] for r in m[names[1]]]):.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def cell_markdown(cases: Sequence[Mapping[str, Any]]) -> str:
    """One row per case (protocol × seed): test ε of ours, the better pykoop and DMD, the
    ratios, ours' 10× bound, as selected and refitted."""
    header = [
        "protocol",
        "seed",
        "ours ε",
        "pykoop ε",
        "DMD ε",
        "ours / pykoop",
        "ours / DMD",
        "ours bounded",
        "refit: ours ε",
        "pykoop ε",
        "DMD ε",
        "ours / pykoop",
        "ours bounded",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for c in cases:
        cells = [c["protocol"], str(c["seed"])]
        for suffix in ("", REFIT_SUFFIX):
            m = c["methods"]
            pk = min(
                _num(m[f"pykoop_{p}{suffix}"]["test_mean_abs"]) for p in ("relifted", "lifted")
            )
            cells += [_fmt(_num(m["ours" + suffix]["test_mean_abs"])), _fmt(pk)]
            cells += [_fmt(_num(m["dmd" + suffix]["test_mean_abs"]))]
            cells += [_fmt(c.get("ratio" + suffix))]
            if not suffix:
                cells += [_fmt(c.get("ratio_dmd"))]
            cells += ["yes" if m["ours" + suffix]["bounded_10x"] else "**no**"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def subgrid_markdown(cases: Sequence[Mapping[str, Any]]) -> str:
    """Per sub-grid (:data:`koopman_pendulum.bench.subgrids.SUBGRIDS`): over all cases, how often
    it selects the default grid's model, the median and largest ours / pykoop (as selected and
    refitted), the cases above 0.8 or above DMD, the bounded count, and its size."""
    n = len(cases)
    rows: list[tuple[str, Any, int, list[Any], list[Any]]] = []
    default_sel = [
        {**c["methods"]["ours"], "ratio": c["ratio"], "ratio_dmd": c["ratio_dmd"]} for c in cases
    ]
    default_refit = [
        {**c["methods"]["ours" + REFIT_SUFFIX], "ratio": c["ratio_refit"]} for c in cases
    ]
    size = cases[0]["methods"]["ours"].get("n_candidates", "")
    rows.append(("default", size, n, default_sel, default_refit))
    names = list(dict.fromkeys(k for c in cases for k in c.get("subgrids", {})))
    missing = []
    for name in names:
        recs = [c["subgrids"].get(name) for c in cases]
        if any(r is None for r in recs):
            missing.append(name)
            continue
        size = recs[0]["selected"].get("n_candidates", "")
        same = sum(bool(r["same_as_default"]) for r in recs)
        rows.append((name, size, same, [r["selected"] for r in recs], [r["refit"] for r in recs]))
    header = [
        "grid",
        "candidates",
        "same model",
        "ours / pykoop median [max]",
        "> 0.8× pykoop",
        "> DMD",
        "bounded",
        "refit: ours / pykoop median [max]",
        "> 0.8×",
        "bounded",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, size, same, sel, ref in rows:
        cells = [name, str(size), f"{same}/{n}"]
        for recs, with_dmd in ((sel, True), (ref, False)):
            r = [_num(m["ratio"]) for m in recs]
            cells += [f"{_fmt(float(np.median(r)))} [{_fmt(max(r))}]", str(sum(x > 0.8 for x in r))]
            if with_dmd:
                cells.append(str(sum(_num(m["ratio_dmd"]) > 1 for m in recs)))
            cells.append(f"{sum(bool(m['bounded_10x']) for m in recs)}/{n}")
        lines.append("| " + " | ".join(cells) + " |")
    if missing:
        lines.append(f"\nNo selection in some cases: {', '.join(missing)}.")
    return "\n".join(lines) + "\n"


def _num(x: float | None) -> float:
    """JSON's None (a non-finite number) as inf."""
    return math.inf if x is None else float(x)
