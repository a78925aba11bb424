"""Where a long ``koopman-pendulum rl`` run stands (``rl --report-only``).

A full comparison runs for many hours, across sessions and workers. For every unit the job plans
(:func:`~koopman_pendulum.rl.config.planned_units`) this tells, from the files in the output
folder alone (nothing is trained, nothing written):

==============  ===================================================================================
``done``        ``units/<name>.json`` is valid and was run with the job's signature
``error``       the same, but the unit holds an error (the next run retries it)
``in progress`` an RL unit with a complete training checkpoint of the job's signature
                (``checkpoints/<name>/``): the next run goes on from its step
``to run``      nothing usable: no file, a damaged one, or one of another signature (``note``)
==============  ===================================================================================

and the nominal training time left (:data:`~koopman_pendulum.rl.config.THROUGHPUT`, the
machine's measured steps per second; classical units count as free). The report aggregates only
``done`` and ``error`` units: a unit of another budget left in the folder is never mixed in.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from agents.rl.checkpoint import latest_checkpoint, load_state
from koopman_pendulum.reporting import markdown_table, to_jsonable
from koopman_pendulum.rl.cache import cached_unit, unit_name
from koopman_pendulum.rl.config import (
    EVAL_EPISODE_COST,
    THROUGHPUT,
    UnitKey,
    algorithm_and_mode,
    planned_units,
)
from koopman_pendulum.rl.units import Runner

__all__ = ["STATES", "measured_throughput", "progress_table", "run_status", "unit_status"]

#: The states of :func:`unit_status`, in the order of the table's columns.
STATES = ("done", "error", "in progress", "to run")


def unit_status(runner: Runner, key: UnitKey) -> dict[str, Any]:
    """The state of one planned unit: ``{"name", "key", "state", "note", "unit", "at", "steps",
    "seconds_left"}``.

    ``unit`` is the cached unit (``done`` / ``error``), ``at`` and ``steps`` the training steps
    reached and planned (RL units), ``seconds_left`` the nominal training time still needed.
    """
    name = unit_name(key.task, key.method, key.seed, key.n_real)
    if key.kind == "rl":
        sig = runner.rl_signature(key.task, key.method, key.n_real)
        algo = algorithm_and_mode(key.method)[0]
        steps = runner.b.timesteps[key.task][algo]
    else:
        sig, algo, steps = runner.classical_signature(key.n_real), None, None
    sig = to_jsonable(sig)
    out: dict[str, Any] = {"name": name, "key": key, "state": "to run", "note": ""}
    out.update(unit=None, at=0 if steps else None, steps=steps, seconds_left=0.0)
    state, unit, detail = cached_unit(runner.units / f"{name}.json", name, sig)
    if state in ("done", "error"):
        out.update(state=state, unit=unit, at=steps, note=detail[:120])
        return out
    if state == "damaged":
        out["note"] = f"damaged unit file: {detail}"
    elif state == "stale":
        out["note"] = "unit file of another signature (budget or hyperparameters)"
    if algo is None:
        return out
    folder = latest_checkpoint(runner.checkpoints / name)
    if folder is not None:
        try:
            saved = load_state(folder)
        except ValueError as exc:
            out["note"] = f"damaged checkpoint {folder.name}: {exc}"
        else:
            if saved.get("signature") == sig and saved.get("records"):
                out.update(state="in progress", at=int(saved["records"][-1]["train_steps"]))
            else:
                out["note"] = f"checkpoint {folder.name} of another signature"
    left = steps - out["at"]
    evals_left = round(runner.b.eval_points * left / steps)
    out["seconds_left"] = (
        left / THROUGHPUT[algo] + evals_left * runner.b.eval_episodes * EVAL_EPISODE_COST
    )
    return out


def run_status(
    runner: Runner, tasks: Iterable[str], methods: Iterable[str]
) -> list[dict[str, Any]]:
    """:func:`unit_status` of every unit the job plans, in the job's order."""
    return [unit_status(runner, k) for k in planned_units(runner.b, tasks, methods)]


def measured_throughput(statuses: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Median training steps per second (evaluations excluded) of the finished RL units, per
    algorithm: the machine's real pace, against the nominal
    :data:`~koopman_pendulum.rl.config.THROUGHPUT`."""
    rates: dict[str, list[float]] = {}
    for s in statuses:
        unit = s["unit"]
        if s["state"] != "done" or s["key"].kind != "rl" or not unit.get("train_steps"):
            continue
        train = float(unit.get("wall_time", 0.0)) - float(unit.get("eval_time", 0.0))
        if train > 0:
            rates.setdefault(algorithm_and_mode(s["key"].method)[0], []).append(
                unit["train_steps"] / train
            )
    return {a: float(np.median(r)) for a, r in sorted(rates.items())}


def progress_table(statuses: Sequence[dict[str, Any]]) -> str:
    """A markdown table of the units per (task, method), then the units in progress and the
    totals with the nominal time left on one worker."""
    groups: dict[tuple[str, str], dict[str, int]] = {}
    for s in statuses:
        counts = groups.setdefault((s["key"].task, s["key"].method), dict.fromkeys(STATES, 0))
        counts[s["state"]] += 1
    rows = []
    for (task, method), counts in groups.items():
        left = sum(
            s["seconds_left"]
            for s in statuses
            if (s["key"].task, s["key"].method) == (task, method)
        )
        rows.append([task, method, *(str(counts[k]) for k in STATES), f"{left / 3600:.1f}"])
    lines = [markdown_table(("task", "method", *STATES, "hours left (nominal)"), rows), ""]
    for s in statuses:
        if s["state"] == "in progress":
            lines.append(f"- {s['name']}: at {s['at']} of {s['steps']} training steps")
        elif s["note"]:
            lines.append(f"- {s['name']}: {s['state']}, {s['note']}")
    total = {k: sum(s["state"] == k for s in statuses) for k in STATES}
    hours = sum(s["seconds_left"] for s in statuses) / 3600
    lines.append(
        f"{len(statuses)} units: "
        + ", ".join(f"{n} {k}" for k, n in total.items())
        + f"; nominal training time left {hours:.1f} h on one worker"
    )
    rates = measured_throughput(statuses)
    if rates:
        # the nominal time of each unit, rescaled by its algorithm's measured pace
        scaled = 0.0
        for s in statuses:
            if s["key"].kind == "rl":
                algo = algorithm_and_mode(s["key"].method)[0]
                scaled += s["seconds_left"] * THROUGHPUT[algo] / rates.get(algo, THROUGHPUT[algo])
        pace = ", ".join(f"{a.upper()} {r:.0f}" for a, r in rates.items())
        lines.append(
            f"at the pace of the finished units here (training steps/s: {pace}): "
            f"{scaled / 3600:.1f} h on one worker"
        )
    return "\n".join(lines)
