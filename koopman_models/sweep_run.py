"""Running a sweep's candidates: one fit per clipping-margin group, stability checks in order.

Two savings that leave the sweep's table and selection as they were:

- **Shared fits.** Re-lifted candidates that differ only in ``relift_margin`` (without
  ``multistep``, whose acceptance test uses the margin) have the same fitted matrices: the
  margin only acts in the prediction. One fit serves the group (:func:`fit_key`,
  :func:`koopman_models.candidate.evaluate_group`); the default grid's 714 candidates are 238
  fits.
- **Checks in order** (:func:`check_in_order`). The selection needs the stability rule's
  verdict of the best candidate that passes it, not of every candidate: the stress rollouts
  (most of a candidate's cost, ×10 the validation rollout per source) run on the unchecked
  candidates in the order of increasing validation error (then grid order, the selection's
  tie rule) until one passes; the others stay ``"unchecked"``. When none passes, every
  candidate gets checked, so the least-diverging fallback sees every deviation. Candidates
  checked in parallel beyond the first pass are discarded, so the table does not depend on
  ``n_jobs``.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from typing import Any

from koopman_models.candidate import (
    ExtraScores,
    StabilityRule,
    check_group,
    evaluate_group,
)
from koopman_models.data import Trajectory

__all__ = ["check_in_order", "evaluate_all", "fit_key", "score_value"]


def fit_key(cid: int, config: Mapping[str, Any]) -> Hashable:
    """Configurations with the same key have the same fit: re-lifted ones without
    ``multistep`` that differ only in ``relift_margin``; any other has its own (``cid``)."""
    if config.get("predictor") != "relifted" or config.get("multistep") is not None:
        return ("own", cid)
    return tuple(sorted((k, repr(v)) for k, v in config.items() if k != "relift_margin"))


def _groups(configs: Sequence[Mapping[str, Any]], ids: Sequence[int]) -> list[list[int]]:
    """``ids`` grouped by :func:`fit_key`, groups in the order of their first id."""
    groups: dict[Hashable, list[int]] = {}
    for cid in ids:
        groups.setdefault(fit_key(cid, configs[cid]), []).append(cid)
    return list(groups.values())


def _parallel(jobs: list[Any], n_jobs: int) -> list[Any]:
    """Run ``(fn, args, kwargs)`` jobs in order, here or in joblib workers."""
    if n_jobs == 1 or len(jobs) <= 1:
        return [fn(*a, **kw) for fn, a, kw in jobs]
    from joblib import Parallel

    return list(Parallel(n_jobs=n_jobs)(jobs))


def evaluate_all(
    configs: list[dict[str, Any]],
    sizes: list[int],
    tr: list[Trajectory],
    va: list[Trajectory],
    rule: StabilityRule,
    *,
    keep_models: bool,
    extra_scores: ExtraScores | None,
    reserved: Sequence[str],
    judge: bool,
    n_jobs: int,
    progress: bool,
) -> list[tuple[dict[str, Any], dict[str, Any], Any]]:
    """``(result, extra, model)`` of every candidate, in candidate order (one fit per group)."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    groups = _groups(configs, range(len(configs)))
    shared = (tr, va, rule, keep_models, extra_scores, reserved, judge)
    jobs = (
        delayed(evaluate_group)([configs[c] for c in g], [sizes[c] for c in g], *shared)
        for g in groups
    )
    bar = tqdm(total=len(configs), disable=not progress, desc="sweep", unit="fit")
    results: list[Any] = [None] * len(configs)
    outputs = (
        (fn(*a, **kw) for fn, a, kw in jobs)
        if n_jobs == 1
        else Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
    )
    for g, out in zip(groups, outputs, strict=True):
        for cid, res in zip(g, out, strict=True):
            results[cid] = res
        bar.update(len(g))
    bar.close()
    return results


def score_value(row: Mapping[str, Any], column: str) -> float:
    """``row[column]`` as a float, ``inf`` when missing, not a number or not finite (a table
    cell read for ordering: a failed candidate sorts last)."""
    try:
        v = float(row.get(column, math.inf))
    except (TypeError, ValueError):
        return math.inf
    return v if math.isfinite(v) else math.inf


def check_in_order(
    table: list[dict[str, Any]],
    configs: list[dict[str, Any]],
    tr: list[Trajectory],
    rule: StabilityRule,
    models: Mapping[int, Any],
    criterion: str,
    n_jobs: int,
) -> dict[int, Any]:
    """Apply the stability rule to the ``"unchecked"`` rows of ``table`` (updated in place) in
    the order of ``val_<criterion>`` (module doc) until one passes.

    ``models``: fitted models by id (used instead of a refit when present). Returns the
    fitted models of the rows checked and kept in the table, by id.
    """
    from joblib import effective_n_jobs

    column = "val_" + criterion
    pending = [r for r in table if r["status"] == "unchecked"]
    finite = sorted(
        (r for r in pending if score_value(r, column) < math.inf),
        key=lambda r: (score_value(r, column), r["id"]),
    )
    order = finite + [r for r in pending if score_value(r, column) == math.inf]
    width = 1 if n_jobs == 1 else max(1, int(effective_n_jobs(n_jobs)))
    checked: dict[int, Any] = {}
    cache: dict[Hashable, Any] = {}  # the last batch's fitted models, by fit key
    start = 0
    while start < len(order):
        # A batch: `width` fits, each with the following rows of the order that share it.
        batch: list[list[int]] = []
        keys: dict[Hashable, list[int]] = {}
        pos = start
        while pos < len(order):
            cid = order[pos]["id"]
            key = fit_key(cid, configs[cid])
            if key not in keys:
                if len(batch) == width:
                    break
                keys[key] = []
                batch.append(keys[key])
            keys[key].append(cid)
            pos += 1
        jobs = []
        for g in batch:
            key = fit_key(g[0], configs[g[0]])
            model = models.get(g[0], cache.get(key))
            jobs.append(
                (check_group, ([configs[c] for c in g], [table[c] for c in g], tr, rule, model), {})
            )
        outputs = _parallel(jobs, n_jobs)
        cache = {}
        updates: dict[int, tuple[dict[str, Any], Any]] = {}
        for g, out in zip(batch, outputs, strict=True):
            for cid, res in zip(g, out, strict=True):
                updates[cid] = res
            cache[fit_key(g[0], configs[g[0]])] = out[0][1]
        # Record in the selection order; stop at the first pass (later ones are discarded).
        for row in order[start:pos]:
            upd, model = updates[row["id"]]
            row.update(upd)
            checked[row["id"]] = model
            if row["stable"]:
                return checked
        start = pos
    return checked
