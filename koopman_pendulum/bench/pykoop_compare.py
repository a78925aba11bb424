"""One benchmark case (protocol × seed): every method on the same data, scored on the test set.

For each method (:mod:`koopman_pendulum.bench.methods`, all selected on the validation rollouts
only) the case records the selected configuration, validation ε, test ε and ε_M (all states,
all samples, θ wrapped), the fit + selection time, and whether the **10× rollout** stays bounded:
each test rollout predicted from its first state with its inputs repeated 10 times
(``numpy.tile``) must be finite and stay within ``|x̂_j - c_j| ≤ 10 w_j``, with ``c``, ``w`` the
centre and width of each state over the training and validation states (the sweep's rule,
applied to the test inputs). ``ratio`` = ours / the better of pykoop's two predictors.

:func:`run_case` returns a JSON-ready dict; :func:`summary_markdown` turns a list of them into
the per-protocol table (median and range over seeds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from koopman_pendulum.bench.methods import Fitted, fit_dmd, fit_ours, fit_pykoop, rollout_errors

__all__ = ["LONG_FACTOR", "METHODS", "bounded_long_rollout", "run_case", "summary_markdown"]

METHODS: tuple[str, ...] = ("ours", "pykoop_relifted", "pykoop_lifted", "dmd")
#: Length of the long rollout (multiple of each test rollout) and the allowed deviation (widths).
LONG_FACTOR = 10


def _box(rollouts: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    states = np.concatenate([s for s, _, _ in rollouts])
    lo, hi = states.min(axis=0), states.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(hi - lo, 1e-12)


def bounded_long_rollout(
    fitted: Fitted, test: Sequence[Any], center: np.ndarray, width: np.ndarray
) -> tuple[bool, float]:
    """(bounded, largest deviation in widths) of the 10× rollouts of the test inputs."""
    dev = 0.0
    for s, u, _ in test:
        try:
            with np.errstate(all="ignore"):
                x = np.asarray(fitted.predict(s[0], np.tile(u, (LONG_FACTOR, 1))), dtype=float)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, OverflowError):
            return False, math.inf
        if not np.all(np.isfinite(x)):
            return False, math.inf
        dev = max(dev, float(np.max(np.abs(x - center) / width)))
    return dev <= LONG_FACTOR, dev


def _method_record(fitted: Fitted, data: Mapping[str, Any], box: tuple[Any, Any]) -> dict:
    test = rollout_errors(fitted.predict, data["test"])
    bounded, dev = bounded_long_rollout(fitted, data["test"], *box)
    return {
        "config": fitted.config,
        "val_mean_abs": fitted.val_mean_abs,
        "test_mean_abs": test["mean_abs"],
        "test_max_abs": test["max_abs"],
        "bounded_10x": bounded,
        "long_max_dev": dev,
        "fit_time": fitted.fit_time,
        **fitted.extra,
    }


def run_case(data: Mapping[str, Sequence[Any]], *, quick: bool = False, n_jobs: int = 2) -> dict:
    """Fit every method on ``data["train"]``, select on ``data["validation"]``, score on
    ``data["test"]``; returns ``{"methods": {name: record}, "ratio", "ratio_dmd", "data"}``."""
    train, val = list(data["train"]), list(data["validation"])
    fitted: dict[str, Fitted] = {"ours": fit_ours(train, val, quick=quick, n_jobs=n_jobs)}
    fitted.update(fit_pykoop(train, val, orders=(1, 2) if quick else (1, 2, 3)))
    fitted["dmd"] = fit_dmd(train, val)
    box = _box(train + val)
    methods = {name: _method_record(fitted[name], data, box) for name in METHODS}
    ours = methods["ours"]["test_mean_abs"]
    pk = min(methods["pykoop_relifted"]["test_mean_abs"], methods["pykoop_lifted"]["test_mean_abs"])
    theta = np.concatenate([s[:, 2] for s, _, _ in train + val])
    return {
        "methods": methods,
        "ratio": ours / pk if pk > 0 else None,  # ours / inf = 0 when pykoop diverged
        "ratio_dmd": ours / methods["dmd"]["test_mean_abs"],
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


def summary_markdown(cases: Sequence[Mapping[str, Any]]) -> str:
    """Per protocol: median [min–max] over seeds of the test ε of every method, the ratios,
    the fraction of seeds whose 10× rollout stays bounded, and the median fit time of ours."""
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
        m = {k: [c["methods"][k] for c in cs] for k in METHODS}
        bounded = ", ".join(f"{sum(r['bounded_10x'] for r in m[k])}/{len(cs)}" for k in METHODS)
        cells = [proto, str(len(cs))]
        cells += [_med_range([r["test_mean_abs"] for r in m[k]]) for k in METHODS]
        cells += [_med_range([c["ratio"] for c in cs]), _med_range([c["ratio_dmd"] for c in cs])]
        cells += [
            bounded,
            f"{np.median([r['fit_time'] for r in m['ours']]):.0f}",
            f"{np.median([r['fit_time'] for r in m['pykoop_relifted']]):.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
