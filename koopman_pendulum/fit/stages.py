"""The stages of the fit job: load the data (a log or a Minari dataset), select a model."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from koopman_pendulum.fit.config import MINARI_PREFIX, FitConfig
from koopman_pendulum.fit.episodes import Spill
from koopman_pendulum.fit.log import LogError, iter_chunks
from koopman_pendulum.fit.prepare import (
    FitData,
    LogLayout,
    episodes_from_chunks,
    split_and_window,
    split_store,
)

__all__ = [
    "SCHEDULER_TIMEOUT_S",
    "connect_scheduler",
    "fit_memory_plan",
    "largest_columns",
    "layout_from_args",
    "load_data",
    "model_priors",
    "select_model",
    "store_threshold",
    "sweep_options",
]

#: Seconds to wait for the scheduler: a cluster answers within a second on a network, and a
#: wrong address should fail at once, not after distributed's default 30 s.
SCHEDULER_TIMEOUT_S = 10


def layout_from_args(args: argparse.Namespace) -> LogLayout:
    """The :class:`LogLayout` of the command line (checked; a LogError on bad combinations)."""
    if not args.states or not args.inputs:
        raise LogError("a log needs --states and --inputs (e.g. --states x,theta --inputs u)")
    layout = LogLayout(
        time=args.time,
        episode=args.episode,
        states=list(args.states),
        inputs=list(args.inputs),
        angles=list(args.angles),
        estimate_velocities=bool(args.estimate_velocities),
        dt=args.dt,
        counts_per_meter=args.counts_per_meter,
        counts_per_rev=args.counts_per_rev,
        angle_unit=_angle_unit(args),
    )
    layout.check()
    return layout


def _angle_unit(args: argparse.Namespace) -> str:
    """``--angle-unit``; without it, counts when ``--counts-per-rev`` is given, else rad."""
    if getattr(args, "angle_unit", None):
        return str(args.angle_unit)
    return "counts" if args.counts_per_rev is not None else "rad"


def _load_log(
    args: argparse.Namespace, cfg: FitConfig, scratch: contextlib.ExitStack | None
) -> FitData:
    layout = layout_from_args(args)
    path = Path(args.log)
    text = [layout.episode] if layout.episode else []
    chunks = iter_chunks(path, layout.columns(), text=text)
    spill = None if scratch is None else Spill(store_threshold(args, layout, cfg), scratch)
    rollouts, dt, summary = episodes_from_chunks(chunks, layout, cfg, spill)
    if isinstance(rollouts, list):
        train, val, test, how = split_and_window(rollouts, dt, args.window, cfg)
        summary["held"] = "in memory"
    else:
        train, val, test, how = split_store(rollouts, args.window, cfg)
        summary["held"] = "temporary store (files read a window at a time)"
    summary = {
        "source": str(path),
        "columns": {
            "time": layout.time,
            "episode": layout.episode,
            "states": layout.states,
            "inputs": layout.inputs,
            "angles": layout.angles,
        },
        "units": {
            "counts_per_meter": layout.counts_per_meter,
            "counts_per_rev": layout.counts_per_rev,
        },
        "angle_unit": layout.angle_unit,
        "velocities": "offline Kalman filter (pendulum_env.estimation.kalman_velocity)"
        if layout.estimate_velocities
        else "from the log",
        **summary,
        "split": how,
    }
    return FitData(
        train, val, test, dt, layout.state_names(), layout.inputs, layout.angle_indices(), summary
    )


def _load_minari(args: argparse.Namespace, cfg: FitConfig) -> FitData:
    dataset_id = args.log[len(MINARI_PREFIX) :]
    try:
        import minari
    except ImportError:
        raise LogError(
            "reading a Minari dataset needs minari, which is not installed; install the data "
            "extra: pip install 'koopman-pendulum[data]'"
        ) from None
    if (
        args.estimate_velocities
        or args.counts_per_meter
        or args.counts_per_rev
        or getattr(args, "angle_unit", None)
    ):
        raise LogError(
            "--estimate-velocities, --angle-unit and --counts-per-* apply to logs, not to "
            "Minari datasets"
        )
    from koopman_models.data import as_trajectories

    try:
        dataset = minari.load_dataset(dataset_id)
    except Exception as exc:  # minari raises FileNotFoundError, ValueError, ... for a bad id
        raise LogError(f"minari:{dataset_id}: cannot load the dataset ({exc})") from None
    try:
        trajs = as_trajectories(dataset, dt=args.dt)
    except ValueError as exc:
        raise LogError(f"minari:{dataset_id}: {exc}") from None
    metadata = dataset.storage.metadata
    n = trajs[0].n_states
    names = list(metadata.get("state_names") or [f"obs{i}" for i in range(n)])
    if len(names) != n:
        names = [f"obs{i}" for i in range(n)]
    if args.angles:
        unknown = [a for a in args.angles if a not in names]
        if unknown:
            raise LogError(f"--angles {','.join(unknown)}: the dataset's states are {names}")
        angles = [names.index(a) for a in args.angles]
    else:
        angles = [int(i) for i in metadata.get("angle_states", [])]
    rollouts = [(t.states, t.inputs) for t in trajs]
    n_pairs = sum(t.n_steps for t in trajs)
    if n_pairs < cfg.min_total_samples:
        raise LogError(
            f"too few samples: {n_pairs} snapshot pairs in all, at least "
            f"{cfg.min_total_samples} needed"
        )
    dt = trajs[0].dt
    train, val, test, how = split_and_window(rollouts, dt, args.window, cfg)
    summary = {
        "source": f"minari:{dataset_id}",
        "env_spec": getattr(dataset.spec.env_spec, "id", None),
        "episodes": len(trajs),
        "rollouts": len(trajs),
        "dt": dt,
        "dt_source": "--dt" if args.dt is not None else "dataset metadata",
        "duration_s": n_pairs * dt,
        "snapshot_pairs": n_pairs,
        "split": how,
    }
    inputs = [f"act{i}" for i in range(trajs[0].n_inputs)]
    return FitData(train, val, test, dt, names, inputs, angles, summary)


def load_data(
    args: argparse.Namespace, cfg: FitConfig, scratch: contextlib.ExitStack | None = None
) -> FitData:
    """The checked, split data of ``args.log``; every problem is a :class:`LogError`.

    ``scratch``: the job's ``ExitStack``. With it, a log of more rows than
    :func:`store_threshold` keeps its readings and rollouts in temporary files (removed when
    ``scratch`` closes) and the sets are views of a store (memory per episode, not per row;
    :mod:`koopman_pendulum.fit.episodes`); without it, or for a shorter log or a Minari
    dataset, everything is held in memory.
    """
    if args.log.startswith(MINARI_PREFIX):
        return _load_minari(args, cfg)
    return _load_log(args, cfg, scratch)


def sweep_options(
    args: argparse.Namespace, state_names: list[str], r: int, angles: list[int], cfg: FitConfig
) -> dict[str, Any]:
    """The keywords of :func:`koopman_models.selection.sweep.sweep_plan` of the command line,
    for data of the states ``state_names``, ``r`` inputs and the angle states ``angles``."""
    options = {
        "model_kw": model_priors(args, state_names, angles, r) or None,
        "families": list(args.families),
        "p": list(args.p),
        "q": list(args.q),
        "trig": list(angles) or None,
        "stabilize": list(cfg.stabilize),
        "n_jobs": args.n_jobs,
    }
    if getattr(args, "trig_mode", None):  # the recommended variant of that mode
        options.update(trig_mode=args.trig_mode, inputs="bilinear", predictor="relifted")
    return options


def _fit_mode(args: argparse.Namespace) -> str:
    """``--fit-mode``; blocked with ``--scheduler``."""
    return "blocked" if getattr(args, "scheduler", None) else getattr(args, "fit_mode", "auto")


def largest_columns(plan: Any, r: int) -> int:
    """Columns of the largest candidate's lifted regressors (observables, inputs and for a
    bilinear fit the products ``u_i ψ_j``)."""
    columns = 0
    for cand in plan.candidates:
        d = int(cand.n_initial)
        bilinear = cand.config.get("inputs") == "bilinear"
        columns = max(columns, d + r + (r * (d - 1) if bilinear else 0))
    return columns


def store_threshold(args: argparse.Namespace, layout: LogLayout, cfg: FitConfig) -> int | None:
    """Rows of a log above which its rollouts go to a temporary store (None: never).

    ``cfg.store_above_rows`` when set; never with ``--fit-mode memory``; else the pairs whose
    largest candidate's lifted regressors fill ``cfg.in_memory_lifted_bytes`` (× 2 with
    ``--mirror``): a log of no more rows has fewer training pairs and is fitted in memory
    anyway. A grid that cannot be built gives None here (:func:`select_model` reports it).
    """
    from koopman_models.selection.sweep import sweep_plan

    if _fit_mode(args) == "memory":
        return None
    if cfg.store_above_rows is not None:
        return int(cfg.store_above_rows)
    n, r = len(layout.state_names()), len(layout.inputs)
    try:
        options = sweep_options(args, layout.state_names(), r, layout.angle_indices(), cfg)
        plan = sweep_plan(n, **options)
    except LogError:  # a bad --linear: refused before the log is read
        raise
    except ValueError:
        return None
    per_pair = 8 * largest_columns(plan, r) * (2 if args.mirror else 1)
    return int(cfg.in_memory_lifted_bytes // max(per_pair, 1))


def fit_memory_plan(
    data: FitData, plan: Any, r: int, copies: int, cfg: FitConfig, mode: str = "auto"
) -> dict:
    """In memory or blocked (``--fit-mode``); ``"auto"``: blocked when the largest candidate's
    lifted regressors (pairs × columns × 8 bytes; ``copies`` 2 with mirror images) exceed
    ``cfg.in_memory_lifted_bytes``.
    """
    from koopman_models.fit.blocked import default_block_rows

    pairs = data.train.total_steps if data.stored else sum(len(u) for _, u, _ in data.train)
    n_pairs = copies * pairs
    columns = largest_columns(plan, r)
    lifted = 8 * n_pairs * columns
    blocked = mode == "blocked" or (mode == "auto" and lifted > cfg.in_memory_lifted_bytes)
    return {
        "mode": "blocked" if blocked else "in memory",
        "block_rows": default_block_rows(columns) if blocked else None,
        "lifted_bytes": int(lifted),
        "in_memory_limit_bytes": int(cfg.in_memory_lifted_bytes),
    }


def connect_scheduler(address: str) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address`` (Dask imported only here).

    Raises
    ------
    LogError
        If the ``distributed`` extra is not installed, or no scheduler answers at ``address``.
    """
    try:
        from distributed import Client
    except ImportError:
        raise LogError(
            "argument --scheduler: a Dask cluster needs the `distributed` extra: "
            "pip install 'koopman-pendulum[distributed]'"
        ) from None
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, ValueError, TimeoutError) as exc:  # unreachable or malformed address
        raise LogError(
            f"argument --scheduler: cannot reach the Dask scheduler {address!r}: {exc}"
        ) from None


def model_priors(
    args: argparse.Namespace, state_names: list[str], angles: list[int], r: int
) -> dict[str, Any]:
    """The models' keywords of ``--mirror`` (``symmetry``) and ``--linear`` (``linear_states``);
    a LogError naming a state that is not one, or an angle that ``--trig-mode replace`` removes."""
    model_kw: dict[str, Any] = {}
    if args.mirror:  # every state and input negated: PQEDMD(symmetry=)
        model_kw["symmetry"] = ((-1.0,) * len(state_names), (-1.0,) * r)
    linear = list(getattr(args, "linear", []) or [])
    unknown = [name for name in linear if name not in state_names]
    if unknown:
        raise LogError(f"--linear {','.join(unknown)}: the states are {state_names}")
    replaced = {state_names[i] for i in angles}
    if getattr(args, "trig_mode", None) == "replace" and set(linear) & replaced:
        raise LogError(
            f"--linear {','.join(sorted(set(linear) & replaced))}: an angle replaced by "
            "its cos and sin (--trig-mode replace) is not a variable of the basis"
        )
    if linear:
        model_kw["linear_states"] = [state_names.index(name) for name in linear]
    return model_kw


def select_model(
    data: FitData, args: argparse.Namespace, cfg: FitConfig
) -> tuple[Any, Any, dict[str, Any]]:
    """Sweep the grid of ``args``; ``(model, sweep result, test score)``.

    Raises
    ------
    LogError
        On an unknown family, or when no candidate passes the stability filter.
    """
    from koopman_models.bases.polynomials import FAMILIES
    from koopman_models.selection.sweep import run_sweep, sweep_plan

    unknown = [f for f in args.families if f not in FAMILIES]
    if unknown:
        raise LogError(f"--families: unknown {unknown}; the families are {list(FAMILIES)}")
    states, inputs, _ = data.train[0]
    n, r = states.shape[1], inputs.shape[1]
    options = sweep_options(args, data.state_names, r, data.angle_indices, cfg)
    plan = sweep_plan(n, **options)
    scheduler = getattr(args, "scheduler", None)
    if scheduler and getattr(args, "fit_mode", "auto") == "memory":
        raise LogError("--scheduler fits blocked; drop --fit-mode memory")
    if scheduler and args.n_jobs != 1:
        raise LogError("--scheduler runs the sweep's fits on the cluster; drop --n-jobs")
    fitting = fit_memory_plan(data, plan, r, 2 if args.mirror else 1, cfg, _fit_mode(args))
    data.summary["fit"] = fitting
    if fitting["block_rows"] is None and data.stored:  # the in-memory fit lifts every pair
        data.load()
        data.summary["held"] = "in memory (read from the temporary store)"
    client = connect_scheduler(scheduler) if scheduler else None
    try:
        if fitting["block_rows"] is not None:
            fit_kw = {"block_rows": fitting["block_rows"]}
            if client is not None:
                fit_kw["client"] = client
                fitting["scheduler"] = str(scheduler)
            plan = sweep_plan(n, **options, fit_kw=fit_kw)
        result = run_sweep(plan, data.train, data.validation, progress=False)
    finally:
        if client is not None:
            client.close()
    if result.best is None:
        statuses = sorted({r["status"] for r in result.table})
        raise LogError(
            f"no model of the sweep passed the stability filter (statuses: {statuses}); "
            "try more data, another --window or a wider grid (--p, --q, --families)"
        )
    return result.best, result, result.best.score(data.test)
