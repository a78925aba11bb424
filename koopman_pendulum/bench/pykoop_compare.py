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

import importlib.util
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.selection.candidate import StabilityRule, state_deviations
from koopman_pendulum.bench.methods import (
    ANGLE_STATES,
    PYKOOP_METHODS,
    REFIT_SUFFIX,
    Fitted,
    fit_dmd,
    fit_ours,
    fit_pykoop,
    refit_ours,
    rollout_errors,
    selected_fitted,
)
from koopman_pendulum.bench.pykoop_pipelines import LIFTINGS, pykoop_score
from koopman_pendulum.bench.subgrids import SUBGRIDS, passing_in_order, subgrid_selections

__all__ = [
    "CASE_FORMAT",
    "LONG_FACTOR",
    "METHODS",
    "REFIT_METHODS",
    "bounded_long_rollout",
    "cell_markdown",
    "data_box",
    "method_record",
    "ratios_to_references",
    "run_case",
    "run_cell",
    "subgrid_markdown",
    "summary_markdown",
]

METHODS: tuple[str, ...] = ("ours", *PYKOOP_METHODS, "dmd")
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
        "test_pykoop_score": _pykoop_score_if_installed(fitted.predict, data["test"]),
        "bounded_10x": bounded,
        "long_max_dev": dev,
        "long_max_dev_unwrapped": dev_unwrapped,
        "fit_time": fitted.fit_time,
        "cpu_time": fitted.cpu_time,
        **fitted.extra,
    }


def _pykoop_score_if_installed(predict: Any, test: Any) -> float | None:
    """pykoop's own score of ``predict`` on ``test``, None without pykoop (the bench extra):
    the benchmarks that compare no pykoop method run without it."""
    if importlib.util.find_spec("pykoop") is None:
        return None
    return pykoop_score(predict, test, angles=ANGLE_STATES)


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
            pk = min(_num(methods[m + sfx]["test_mean_abs"]) for m in PYKOOP_METHODS)
            r["ratio"] = r["test_mean_abs"] / pk if pk > 0 else None
            r["ratio_dmd"] = r["test_mean_abs"] / methods["dmd" + sfx]["test_mean_abs"]
            rec[key] = r
        out[name] = rec
    return out


def ratios_to_references(
    methods: Mapping[str, Mapping[str, Any]], suffix: str
) -> tuple[Any, float]:
    """(ours / best pykoop method, ours / DMD) of the methods with the name ``suffix``; the
    best pykoop method is the one of smallest *test* ε (the strictest reference for ours)."""
    ours = methods["ours" + suffix]["test_mean_abs"]
    pk = min(_num(methods[m + suffix]["test_mean_abs"]) for m in PYKOOP_METHODS)
    # ours / inf = 0 when pykoop diverged
    return (ours / pk if pk > 0 else None), ours / methods["dmd" + suffix]["test_mean_abs"]


def best_pykoop(methods: Mapping[str, Mapping[str, Any]], suffix: str = "") -> str:
    """The pykoop method of smallest test ε among those named ``<method><suffix>``, with its
    configuration: e.g. ``"bilinear o2 α0 re-lifted"``."""
    name = min(PYKOOP_METHODS, key=lambda m: _num(methods[m + suffix]["test_mean_abs"]))
    return config_label(methods[name + suffix]["config"])


def config_label(cfg: Mapping[str, Any]) -> str:
    """Short label of a pykoop configuration (lifting, order, α, predictor)."""
    predictor = "re-lifted" if cfg["relift_state"] else "lifted"
    return f"{cfg.get('lifting', 'polynomial')} o{cfg['order']} α{cfg['alpha']:g} {predictor}"


def pykoop_score_ahead(methods: Mapping[str, Mapping[str, Any]], suffix: str = "") -> bool:
    """Whether ours scores above every pykoop method on pykoop's own scorer (negative MSE of
    the test rollouts; NaN, a diverged prediction, counts as the worst score)."""

    def score(name: str) -> float:
        v = methods[name + suffix]["test_pykoop_score"]
        return -math.inf if v is None or not math.isfinite(v) else float(v)

    return all(score("ours") > score(m) for m in PYKOOP_METHODS)


def cpu_record(methods: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """CPU seconds of the selections of one case: ours (None when its sweep ran in worker
    processes), pykoop's whole grid (every lifting's fits and both predictors' validation),
    and their ratio."""
    grid = 0.0
    for i in range(0, len(PYKOOP_METHODS), 2):  # (re-lifted, lifted) of each lifting
        rel, lift = (methods[m] for m in PYKOOP_METHODS[i : i + 2])
        grid += rel["cpu_time"] + lift["cpu_time"] - rel["grid_fit_cpu"]
    ours = methods["ours"]["cpu_time"]
    return {"ours": ours, "pykoop_grid": grid, "ratio": None if ours is None else ours / grid}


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
    orders = {lifting: (1, 2) for lifting in LIFTINGS} if quick else None
    fitted.update(fit_pykoop(train, val, orders=orders, symmetry=symmetry))
    fitted["dmd"], fitted["dmd" + REFIT_SUFFIX] = fit_dmd(train, val, symmetry=symmetry)
    box = data_box(train + val)
    methods = {name: method_record(fitted[name], data, box) for name in METHODS + REFIT_METHODS}
    ratio, ratio_dmd = ratios_to_references(methods, "")
    ratio_refit, ratio_dmd_refit = ratios_to_references(methods, REFIT_SUFFIX)
    subgrids = _subgrid_records(res, rule, train, val, data, box, methods)
    best = {sfx or "selected": best_pykoop(methods, sfx) for sfx in ("", REFIT_SUFFIX)}
    theta = np.concatenate([s[:, 2] for s, _, _ in train + val])
    return {
        "methods": methods,
        "ratio": ratio,
        "ratio_dmd": ratio_dmd,
        "ratio_refit": ratio_refit,
        "ratio_dmd_refit": ratio_dmd_refit,
        "subgrids": subgrids,
        "best_pykoop": best,
        "pykoop_score_ahead": pykoop_score_ahead(methods, ""),
        "pykoop_score_ahead_refit": pykoop_score_ahead(methods, REFIT_SUFFIX),
        "cpu": cpu_record(methods),
        "data": {
            split: {
                "n_rollouts": len(data[split]),
                "n_pairs": int(sum(len(u) for _, u, _ in data[split])),
            }
            for split in ("train", "validation", "test")
        },
        "theta_range": [float(theta.min()), float(theta.max())],
    }


#: Layout version of a case (older cached files are recomputed): 2 adds the refitted methods,
#: 3 the sub-grids, 4 angles on the circle in the 10× rule, 5 pykoop's bilinear pipeline, pykoop's
#: score and CPU seconds, 6 ours with the cart's position linear (``OURS_LINEAR_STATES``).
CASE_FORMAT = 6


def run_cell(spec: Mapping[str, Any]) -> dict[str, Any]:
    """One case from its picklable ``spec`` (``protocol``, ``seed``, ``quick``, ``n_jobs``,
    ``symmetry``: "none" or "mirror"): the task of a cell, in this process or on a Dask worker
    (:func:`koopman_pendulum.rl.distributed.run_units`)."""
    from koopman_pendulum.bench.protocols import protocol_data
    from pendulum_env.constants import MIRROR_SYMMETRY

    symmetry = {"none": None, "mirror": MIRROR_SYMMETRY}[spec["symmetry"]]
    data = protocol_data(spec["protocol"], spec["seed"], quick=spec["quick"])
    return {
        "protocol": spec["protocol"],
        "seed": spec["seed"],
        "quick": spec["quick"],
        "format": CASE_FORMAT,
        "symmetry": spec["symmetry"],
        **run_case(data, quick=spec["quick"], n_jobs=spec["n_jobs"], symmetry=symmetry),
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
    """Per protocol: median [min–max] over seeds of the test ε of ours, of the best pykoop
    method per case (smallest test ε of every lifting × predictor) and of DMD, the ratios and
    how many cases reach ≤ 0.5× / ≤ 0.8× the best pykoop, ours' bounded 10× count, ours ahead
    on pykoop's scorer, and the median CPU seconds of ours and of pykoop's grid.
    ``refit``: the methods refitted on training + validation (:data:`REFIT_METHODS`);
    ``suffix``: the methods named ``<method><suffix>`` (e.g. ``"_cv"``)."""
    suffix = REFIT_SUFFIX if refit else suffix
    header = [
        "protocol",
        "seeds",
        "ours ε",
        "best pykoop ε",
        "DMD ε",
        "ours / best pykoop",
        "≤ 0.5×",
        "≤ 0.8×",
        "ours / DMD",
        "ours bounded 10×",
        "ahead on pykoop's score",
        "ours CPU [s]",
        "pykoop grid CPU [s]",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for proto in dict.fromkeys(c["protocol"] for c in cases):
        cs = [c for c in cases if c["protocol"] == proto]
        ours = [c["methods"]["ours" + suffix] for c in cs]
        pk = [
            min(_num(c["methods"][m + suffix]["test_mean_abs"]) for m in PYKOOP_METHODS) for c in cs
        ]
        ratios = [_num(c["ratio" + suffix]) for c in cs]
        ahead = [c.get("pykoop_score_ahead" + suffix) for c in cs]
        cpu = [c.get("cpu", {}) for c in cs]
        cells = [proto, str(len(cs)), _med_range([r["test_mean_abs"] for r in ours])]
        cells += [
            _med_range(pk),
            _med_range([c["methods"]["dmd" + suffix]["test_mean_abs"] for c in cs]),
        ]
        cells += [
            _med_range(ratios),
            str(sum(r <= 0.5 for r in ratios)),
            str(sum(r <= 0.8 for r in ratios)),
        ]
        cells += [_med_range([c["ratio_dmd" + suffix] for c in cs])]
        cells += [f"{sum(bool(r['bounded_10x']) for r in ours)}/{len(cs)}"]
        cells += [f"{sum(bool(a) for a in ahead)}/{len(cs)}" if None not in ahead else "—"]
        cells += [
            _median_of([c.get("ours") for c in cpu]),
            _median_of([c.get("pykoop_grid") for c in cpu]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _median_of(values: Sequence[float | None]) -> str:
    v = [x for x in values if x is not None]
    return f"{np.median(v):.1f}" if v else "—"


def cell_markdown(cases: Sequence[Mapping[str, Any]]) -> str:
    """One row per case (protocol × seed): test ε of ours, of the best pykoop method (named)
    and of DMD, the ratios, ours' 10× bound, pykoop's score of ours and of the best pykoop
    method by that score, CPU seconds, as selected; then ours / best pykoop refitted."""
    header = [
        "protocol",
        "seed",
        "ours ε",
        "best pykoop ε",
        "best pykoop",
        "DMD ε",
        "ours / pykoop",
        "ours / DMD",
        "ours bounded",
        "pykoop score: ours",
        "best pykoop",
        "CPU ours / pykoop [s]",
        "refit: ours / pykoop",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for c in cases:
        m = c["methods"]
        pk = min(_num(m[k]["test_mean_abs"]) for k in PYKOOP_METHODS)
        scores = [m[k].get("test_pykoop_score") for k in PYKOOP_METHODS]
        finite = [x for x in scores if x is not None and math.isfinite(x)]
        cpu = c.get("cpu", {})
        cells = [c["protocol"], str(c["seed"]), _fmt(_num(m["ours"]["test_mean_abs"])), _fmt(pk)]
        cells += [c.get("best_pykoop", {}).get("selected", "—")]
        cells += [
            _fmt(_num(m["dmd"]["test_mean_abs"])),
            _fmt(c.get("ratio")),
            _fmt(c.get("ratio_dmd")),
        ]
        cells += ["yes" if m["ours"]["bounded_10x"] else "**no**"]
        cells += [_fmt(m["ours"].get("test_pykoop_score")), _fmt(max(finite) if finite else None)]
        cells += [f"{_fmt(cpu.get('ours'))} / {_fmt(cpu.get('pykoop_grid'))}"]
        cells += [_fmt(c.get("ratio" + REFIT_SUFFIX))]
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
