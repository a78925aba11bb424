"""Validation of the RL comparison's cache: unit files in ``units/``, model metadata in ``models/``.

A cached file is reused only when it is what this code would have written: JSON of the expected
schema with finite numbers in range, the same signature, and (for files written since checksums
exist) an unchanged checksum. Anything else is recomputed, with a :class:`CacheWarning` naming
the file. A unit that holds an error (a failed model fit, a failed design) is written so that the
tables show it, but it is never reused: the next run tries again. Files whose names are not unit
names (``notes.json``) are foreign and ignored.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any

from koopman_pendulum.rl.config import MAX_ABS_RETURN, TASK_METHODS

__all__ = [
    "CacheWarning",
    "cached_unit",
    "digest",
    "read_json",
    "unit_name",
    "unit_problem",
    "warn",
    "with_digest",
]

#: Key of the checksum stored in every unit file.
DIGEST_KEY = "digest"


def unit_name(task: str, method: str, seed: int | None, n_real: int | None) -> str:
    """``<task>__<method>__seed<s>[__N<n>]`` (``seedless`` for seed-independent methods)."""
    name = f"{task}__{method}__" + ("seedless" if seed is None else f"seed{seed}")
    return name + (f"__N{n_real}" if n_real is not None else "")


class CacheWarning(UserWarning):
    """A cached file was invalid and is recomputed (the message names the file)."""


def digest(obj: dict[str, Any]) -> str:
    """SHA-256 of ``obj`` without its checksum key, as canonical JSON (sorted keys)."""
    body = {k: v for k, v in obj.items() if k != DIGEST_KEY}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def with_digest(obj: dict[str, Any]) -> dict[str, Any]:
    """``obj`` (JSON-safe already) with its checksum added."""
    return {**obj, DIGEST_KEY: digest(obj)}


def warn(path: Path, problem: str) -> None:
    """Emit the :class:`CacheWarning` "``path``: ``problem``; recomputing"."""
    warnings.warn(f"{path}: {problem}; recomputing it", CacheWarning, stacklevel=3)


def read_json(path: Path) -> tuple[Any, str | None]:
    """``(content, None)``, or ``(None, problem)`` when the file is not readable JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8")), None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"unreadable cache file ({type(exc).__name__}: {exc})"


def _finite(value: Any, low: float = -math.inf, high: float = math.inf) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and low <= value <= high
    )


def _evaluation_problem(what: str, ev: Any) -> str | None:
    """Checks an evaluation record: finite return within bounds, std >= 0, success in [0, 1]."""
    if not isinstance(ev, dict):
        return f"{what} is not an object"
    if not _finite(ev.get("mean_return"), -MAX_ABS_RETURN, MAX_ABS_RETURN):
        return (
            f"{what}: mean_return {ev.get('mean_return')!r} is not a return in ±{MAX_ABS_RETURN:g}"
        )
    if "std_return" in ev and not _finite(ev["std_return"], 0.0, 2 * MAX_ABS_RETURN):
        return f"{what}: std_return {ev['std_return']!r} is not a finite std"
    if not _finite(ev.get("success_rate"), 0.0, 1.0):
        return f"{what}: success_rate {ev.get('success_rate')!r} is not in [0, 1]"
    return None


def unit_problem(unit: Any, name: str) -> str | None:
    """Why ``unit`` (the content of ``units/<name>.json``) is not a valid unit, or ``None``.

    A unit that holds an ``error`` is valid here (it is reported); :meth:`Runner.cached
    <koopman_pendulum.rl.units.Runner.cached>` never reuses it.
    """
    if not isinstance(unit, dict):
        return f"not a unit (a JSON {type(unit).__name__})"
    missing = [k for k in ("task", "method", "seed", "n_real", "signature") if k not in unit]
    if missing:
        return f"not a unit (no {', '.join(missing)})"
    task, method, seed, n_real = unit["task"], unit["method"], unit["seed"], unit["n_real"]
    if task not in TASK_METHODS or method not in TASK_METHODS[task]:
        return f"unknown task / method {task!r} / {method!r}"
    if not (seed is None or (isinstance(seed, int) and seed >= 0)):
        return f"seed {seed!r} is not a seed"
    if not (n_real is None or (isinstance(n_real, int) and n_real >= 1)):
        return f"n_real {n_real!r} is not a data budget"
    if unit_name(task, method, seed, n_real) != name:
        return f"its task / method / seed / N {task}, {method}, {seed}, {n_real} are not {name}"
    if DIGEST_KEY in unit and unit[DIGEST_KEY] != digest(unit):
        return "the checksum does not match the content (the file was edited or damaged)"
    if not _finite(unit.get("real_steps"), 0.0) or not _finite(unit.get("wall_time"), 0.0):
        return "real_steps or wall_time is missing or not a finite number >= 0"
    if unit.get("error"):
        return None
    problem = _evaluation_problem("final", unit.get("final"))
    if problem:
        return problem
    curve = unit.get("curve", [])
    if not isinstance(curve, list):
        return "curve is not a list"
    for i, rec in enumerate(curve):
        problem = _evaluation_problem(f"curve[{i}]", rec)
        if problem:
            return problem
    for key in ("stress", "evaluation"):
        if key in unit:
            problem = _evaluation_problem(key, unit[key])
            if problem:
                return problem
    return None


def cached_unit(path: Path, name: str, signature: dict[str, Any]) -> tuple[str, Any, str]:
    """How the unit file ``path`` of unit ``name`` stands against a job's ``signature`` (JSON-safe):
    ``(state, unit, detail)``, the one rule of what a cached unit counts for.

    ``state`` is ``"missing"``; ``"damaged"`` (``detail``: the problem, :func:`unit_problem`);
    ``"stale"`` (run with another signature); ``"error"`` (``detail``: the unit's error; never
    reused, but reported) or ``"done"``. ``unit`` is the file's content for the last two, else
    None.
    """
    if not path.is_file():
        return "missing", None, ""
    unit, problem = read_json(path)
    problem = problem or unit_problem(unit, name)
    if problem:
        return "damaged", None, problem
    if unit["signature"] != signature:
        return "stale", None, ""
    if unit.get("error"):
        return "error", unit, str(unit["error"])
    return "done", unit, ""
