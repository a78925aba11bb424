"""Run the RL comparison's units on a Dask distributed cluster, or in-process.

Two layers:

:func:`run_units` (generic)
    Each unit is a task, ``run_one(spec) -> unit dict``, a pure function of its picklable spec
    (``spec["name"]`` names it). ``scheduler=None`` runs them in this process in order (today's
    path); with a scheduler address (``"tcp://host:8786"``) or a ``distributed.Client`` they are
    submitted at once and collected as they finish. Every unit gets ``"worker"``: the address of
    the Dask worker that ran it, or ``"local"``. ``on_done(spec, unit)`` runs *on the client*, as
    each unit arrives, so a result is on disk before any later failure: a worker that dies
    mid-unit costs that unit only (the scheduler reruns a task whose worker was lost, up to
    ``distributed.scheduler.allowed-failures`` times, and ``retries=`` reruns a task that raised);
    a finished unit is never rerun. A unit that fails for good is reported after the others have
    finished (:class:`UnitsFailed`).

:func:`run_rl_units` (the rl job)
    The units of ``koopman-pendulum rl`` in the job's order (:func:`rl_unit_specs`). Locally,
    :class:`koopman_pendulum.rl.units.Runner` runs them as today. On a cluster, each worker runs
    the same ``Runner`` in a scratch folder of its machine, one per job run and removed at its
    end (the Koopman models are fitted once per worker and run, in its ``models/``);
    the spec carries the client's cached unit JSON, if any, which the worker's ``Runner`` finds
    and returns when its signature matches: so resume is decided by the one cache rule of
    :mod:`koopman_pendulum.rl.units` on both backends (a unit done locally is not rerun on the
    cluster and vice versa). The client writes the returned unit to ``units/<name>.json``
    atomically (:func:`koopman_pendulum.reporting.write_json`) and the saved agent to
    ``policies/<name>/`` (its files travel back with the result), so workers need no shared
    file system. The training checkpoints of the units in progress go to a folder per output folder
    on the worker's machine (:func:`worker_checkpoints`), kept across job runs: a unit stopped with
    the job goes on from its last checkpoint when the job is run again and the unit lands on that
    machine (on any machine with a shared ``$KOOPMAN_PENDULUM_SCRATCH``).

Needs the ``distributed`` extra (``dask[distributed]``) only when a scheduler is given.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import atomic_path, to_jsonable, write_json
from koopman_pendulum.rl.cache import digest, with_digest
from koopman_pendulum.rl.config import Budget, planned_units
from koopman_pendulum.rl.units import Runner, unit_name

__all__ = [
    "LOCAL_WORKER",
    "SchedulerUnavailable",
    "UnitsFailed",
    "backend_name",
    "connect",
    "rl_unit_specs",
    "run_rl_unit",
    "run_rl_units",
    "run_units",
    "worker_checkpoints",
]

#: ``"worker"`` of a unit run in the client's process.
LOCAL_WORKER = "local"
#: Fields of the job's arguments that a unit depends on (the rest is the job's business).
_UNIT_ARGS = ("force", "stress", "torch_threads")


class UnitsFailed(RuntimeError):
    """Some units raised (after their retries); the others finished and were written.

    Attributes
    ----------
    failures : dict
        Unit name -> the exception's ``repr``.
    """

    def __init__(self, failures: dict[str, str]) -> None:
        self.failures = failures
        lines = "\n".join(f"  {k}: {v}" for k, v in failures.items())
        super().__init__(f"{len(failures)} unit(s) failed:\n{lines}")


class SchedulerUnavailable(RuntimeError):
    """The cluster cannot be used: ``distributed`` missing, or no scheduler at the address."""


# -- the generic runner -------------------------------------------------------------------------
def connect(scheduler: Any) -> Any:
    """A ``distributed.Client`` for a scheduler address, or ``scheduler`` if it is a client.

    Raises
    ------
    SchedulerUnavailable
        ``dask[distributed]`` is not installed (the message names the extra), or no scheduler
        answers at the address.
    """
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SchedulerUnavailable(
            "running units on a Dask cluster needs the `distributed` extra: "
            "pip install 'koopman-pendulum[distributed]'"
        ) from exc
    if isinstance(scheduler, Client):
        return scheduler
    try:
        return Client(scheduler)
    except (OSError, ValueError) as exc:  # unreachable address, malformed address
        raise SchedulerUnavailable(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from exc


def backend_name(scheduler: Any) -> str:
    """``"local"``, or ``"dask:<scheduler address>"`` (for ``results.json``)."""
    if scheduler is None:
        return "local"
    address = getattr(scheduler, "scheduler", None)
    address = getattr(address, "address", None) or str(scheduler)
    return f"dask:{address}"


def _on_worker(run_one: Callable[[dict[str, Any]], dict[str, Any]], spec: dict[str, Any]) -> Any:
    """The task: ``run_one(spec)`` with the worker's address recorded."""
    from distributed import get_worker

    unit = dict(run_one(spec))
    unit["worker"] = get_worker().address
    return unit


def run_units(
    specs: Sequence[dict[str, Any]],
    run_one: Callable[[dict[str, Any]], dict[str, Any]],
    *,
    scheduler: Any = None,
    on_done: Callable[[dict[str, Any], dict[str, Any]], Any] | None = None,
    retries: int = 2,
) -> dict[str, dict[str, Any]]:
    """Run every spec's unit, locally or on a Dask cluster; see the module docstring.

    Parameters
    ----------
    specs : sequence of dict
        Picklable unit specs with unique ``"name"`` entries.
    run_one : callable
        ``spec -> unit`` (a dict); a module-level function so that workers can import it.
    scheduler : str or distributed.Client, optional
        ``None``: in this process, in order.
    on_done : callable, optional
        ``(spec, unit) -> None`` on the client as each unit finishes (e.g. write its JSON).
    retries : int
        Reruns of a task that raised (Dask ``retries``; a lost worker's task is rerun anyway).

    Returns
    -------
    dict
        Unit name -> unit (with ``"worker"``), in the order of ``specs``.

    Raises
    ------
    UnitsFailed
        After all other units finished, if some raised (locally: the first exception
        propagates at once, as today).
    ValueError
        Duplicate unit names.
    """
    names = [s["name"] for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate unit names in {names}")
    done: dict[str, dict[str, Any]] = {}
    if scheduler is None:
        for spec in specs:
            unit = dict(run_one(spec))
            unit.setdefault("worker", LOCAL_WORKER)
            done[spec["name"]] = unit
            if on_done is not None:
                on_done(spec, unit)
        return done

    from dask.base import tokenize
    from distributed import as_completed

    client = connect(scheduler)
    by_key = {f"unit-{s['name']}-{tokenize(s)}": s for s in specs}
    futures = [
        client.submit(_on_worker, run_one, spec, key=key, pure=False, retries=int(retries))
        for key, spec in by_key.items()
    ]
    failures: dict[str, str] = {}
    for future in as_completed(futures):
        spec = by_key[future.key]
        try:
            unit = future.result()
        except Exception as exc:  # the unit failed for good; the others go on
            failures[spec["name"]] = repr(exc)
            continue
        finally:
            future.release()
        done[spec["name"]] = unit
        if on_done is not None:
            on_done(spec, unit)
    if failures:
        raise UnitsFailed(failures)
    return {n: done[n] for n in names}


# -- the rl job's units -------------------------------------------------------------------------
def rl_unit_specs(
    args: argparse.Namespace,
    budget: Budget,
    tasks: Iterable[str],
    methods: Iterable[str],
) -> list[dict[str, Any]]:
    """Specs of the rl job's units: ``{"name", "kind", "task", "method", "seed", "n_real",
    "budget", "args", "cached", "checkpoints"}`` (``cached``: the unit JSON in ``args.out/units``
    or None; ``checkpoints``: the key of :func:`worker_checkpoints`, from the output folder)."""
    units = Path(args.out) / "units"
    # the workers' checkpoint folder of this output folder: stable across job runs, so a unit
    # interrupted with the job (Ctrl-C, a session's end) goes on where it stopped next time
    checkpoints = digest({"out": str(Path(args.out).resolve())})[:16]
    specs = []
    for k in planned_units(budget, tasks, methods):
        name = unit_name(k.task, k.method, k.seed, k.n_real)
        path = units / f"{name}.json"
        cached = None
        if path.is_file() and not args.force:
            cached = json.loads(path.read_text(encoding="utf-8"))
        specs.append(
            {
                "name": name,
                "kind": k.kind,
                "task": k.task,
                "method": k.method,
                "seed": k.seed,
                "n_real": k.n_real,
                "budget": budget,
                "args": {a: getattr(args, a, None) for a in _UNIT_ARGS},
                "cached": cached,
                "checkpoints": checkpoints,
            }
        )
    return specs


def _scratch_root() -> Path:
    """This machine's folder for the rl job (``$KOOPMAN_PENDULUM_SCRATCH`` or the temp folder)."""
    root = Path(os.environ.get("KOOPMAN_PENDULUM_SCRATCH", tempfile.gettempdir()))
    return root / f"koopman_pendulum_rl_{os.getuid()}"


def _scratch(job: str) -> Path:
    """The worker's output folder for one job run: the units of the run share its ``models/``;
    nothing in it outlives the run."""
    return _scratch_root() / job


def worker_checkpoints(key: str) -> Path:
    """The training checkpoints of an output folder's units on this machine (``key``: the
    specs' ``"checkpoints"``). They outlive the job run, and each is removed when its unit is
    stored. Workers on one machine share them; on several machines a unit resumes where it runs
    again on the machine that saved it, or anywhere when ``$KOOPMAN_PENDULUM_SCRATCH`` is a
    shared file system."""
    return _scratch_root() / "checkpoints" / key


def _remove_scratch(job: str) -> None:
    """Delete a job run's scratch folder on this machine (run on every worker at the end)."""
    shutil.rmtree(_scratch(job), ignore_errors=True)


def run_rl_unit(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one spec of :func:`rl_unit_specs` with a ``Runner`` in a scratch folder (a worker).

    Returns the unit; ``"policy_files"`` holds the saved agent's files (name -> bytes) for the
    client to write, since the scratch folder is on the worker's machine.
    """
    import torch

    out = _scratch(spec["job"])
    a = spec["args"]
    torch.set_num_threads(max(1, int(a.get("torch_threads") or 1)))
    ns = argparse.Namespace(out=out, force=bool(a.get("force")), stress=bool(a.get("stress")))
    ns.no_progress = True
    runner = Runner(ns, spec["budget"])
    if spec.get("checkpoints"):
        runner.checkpoints = worker_checkpoints(spec["checkpoints"])
    cached = spec.get("cached")
    if cached is not None:  # the client's cache: the Runner's own rule decides if it is current
        write_json(runner.units / f"{spec['name']}.json", cached, indent=1)
    t0, c0 = time.perf_counter(), time.process_time()
    unit = getattr(runner, spec["kind"])(spec["task"], spec["method"], spec["seed"], spec["n_real"])
    unit = dict(unit)
    if cached is not None and unit.get("signature") == cached.get("signature"):
        return {**cached, "cached": True}
    # wall and CPU seconds of the unit on its worker (CPU: independent of other load)
    unit["unit_wall_time"] = time.perf_counter() - t0
    unit["unit_cpu_time"] = time.process_time() - c0
    policy = unit.get("policy")
    if policy and Path(policy).is_dir():
        unit["policy_files"] = {p.name: p.read_bytes() for p in sorted(Path(policy).iterdir())}
    return unit


def _rl_writer(out: Path) -> Callable[[dict[str, Any], dict[str, Any]], None]:
    """``on_done`` of the rl job: write the unit (and its agent's files) under ``out``."""

    def write(spec: dict[str, Any], unit: dict[str, Any]) -> None:
        name = spec["name"]
        if unit.pop("cached", False):
            print(f"[cached] {name} ({unit.get('worker')})")
            return
        files = unit.pop("policy_files", None)
        if files:
            folder = out / "policies" / name
            for fname, data in files.items():
                with atomic_path(folder / fname) as tmp:
                    tmp.write_bytes(data)
            unit["policy"] = str(folder)
        # the checksum covers what the client added (worker, times, policy folder)
        write_json(out / "units" / f"{name}.json", with_digest(to_jsonable(unit)), indent=1)
        ret = (unit.get("final") or {}).get("mean_return")
        ret = float("nan") if ret is None else ret
        wall = unit.get("unit_wall_time", 0.0)
        print(f"[done] {name} on {unit['worker']}: return {ret:.1f}, {wall:.0f} s")

    return write


def run_rl_units(
    args: argparse.Namespace,
    budget: Budget,
    tasks: Iterable[str],
    methods: Iterable[str],
    *,
    runner: Runner | None = None,
    scheduler: Any = None,
    retries: int = 2,
) -> str:
    """Run (or resume) the rl job's units; returns the backend name for ``results.json``.

    ``scheduler=None`` (default: ``getattr(args, "scheduler", None)``) runs them with ``runner``
    (or a new :class:`Runner`) in this process, as today, and adds ``"worker": "local"`` to the
    units that do not have a worker yet; otherwise on the cluster (module docstring).
    """
    scheduler = getattr(args, "scheduler", None) if scheduler is None else scheduler
    tasks, methods = tuple(tasks), tuple(methods)
    if scheduler is None:
        runner = runner or Runner(args, budget)

        def local(spec: dict[str, Any]) -> dict[str, Any]:
            k = (spec["task"], spec["method"], spec["seed"], spec["n_real"])
            unit = getattr(runner, spec["kind"])(*k)
            if "worker" not in unit:
                unit = runner.store(spec["name"], {**unit, "worker": LOCAL_WORKER})
            return unit

        specs = [
            {"name": unit_name(k.task, k.method, k.seed, k.n_real), **vars(k)}
            for k in planned_units(budget, tasks, methods)
        ]
        run_units(specs, local)
        return backend_name(None)
    for d in ("units", "policies"):
        (Path(args.out) / d).mkdir(parents=True, exist_ok=True)
    client = connect(scheduler)
    try:
        job = uuid.uuid4().hex  # this run's scratch folder on the workers
        specs = [{**s, "job": job} for s in rl_unit_specs(args, budget, tasks, methods)]
        n_workers = len(client.scheduler_info()["workers"])
        print(f"{len(specs)} units on {backend_name(client)} ({n_workers} workers)")
        writer = _rl_writer(Path(args.out))
        try:
            run_units(specs, run_rl_unit, scheduler=client, on_done=writer, retries=retries)
        finally:
            client.run(_remove_scratch, job)
        return backend_name(client)
    finally:
        if client is not scheduler:  # ours: close it
            client.close()
