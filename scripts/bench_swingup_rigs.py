"""The learned swing-up (:func:`agents.learn_swingup`) on randomized rigs and the nominal rig,
clean and through encoders + Kalman: success, real steps, recovery from rest, the hold's effort
and the control-step time.

    python scripts/bench_swingup_rigs.py --rigs 20 --out results/bench_swingup_rigs
    python scripts/bench_swingup_rigs.py --rigs 0 --nominal-seeds 5      # the README's table
    python scripts/bench_swingup_rigs.py --rigs 20 --scheduler tcp://host:8786

Rigs are drawn from :data:`RIG_RANGES` (pole length 0.2-1.0 m, pole mass 0.05-0.3 kg, cart mass
0.5-2.5 kg, cart friction 0-10 N·s/m, force gain 5-15 N, track half-length 0.4-1.0 m) by the
draw seed; a rig is kept only when :class:`agents.EnergySwingUp` with its true parameters swings
it up and holds it (the rig is feasible), and the number dropped is reported. Each kept rig is a
unit per condition (``clean``: the env's true state; ``encoder``:
``KalmanVelocityEstimator(EncoderNoise(env))``), run with the learning seed ``--seed``.

Per unit: success, total real steps, steps before the successful episode, the successful
episode's steps, recovery from rest over the default 30 start angles
(:func:`agents.rest_recovery.recovery_sweep`; ``--recovery-stride k`` keeps every k-th to save
time), the hold (the last ``hold_time`` of the successful episode: RMS command and mean |x|,
final |x|; and over its last 2 s, after the catch), the swing before it (command energy
``Σ u² dt`` and largest |x|), the control-step CPU time of the last episode (median and p99,
:func:`agents.step_timing.step_time_stats`) and the QP steps that fell back on invalid data.

Units are cached in ``<out>/units/<name>.json`` (written atomically, with their spec): a rerun
skips a unit whose cached spec matches, so an interrupted benchmark resumes; a failed unit is
not cached. ``<out>/summary.json``, ``<out>/summary.md`` (the tables) and ``<out>/rigs.png``
are rewritten at the end. Units run in ``--workers`` local processes, or on a Dask cluster with
``--scheduler``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

ENV_ID = "pendulum_env/CartPendulumSwingUp-v0"
#: Ranges of the randomized rigs: gym.make keyword -> (low, high), uniform.
RIG_RANGES = {
    "pole_length": (0.2, 1.0),
    "pole_mass": (0.05, 0.3),
    "cart_mass": (0.5, 2.5),
    "cart_friction": (0.0, 10.0),
    "force_gain": (5.0, 15.0),
    "track_limit": (0.4, 1.0),
}
#: Budgets of the issue's targets: env steps clean / through encoders.
BUDGETS = {"clean": 5000, "encoder": 8000}
HOLD_TIME = 5.0  # s, the hold of learn_swingup and recovery_sweep
SETTLED_TIME = 2.0  # s, the end of the hold, after the catch's transient


def draw_rig(rng: np.random.Generator) -> dict[str, float]:
    """One rig's ``gym.make`` keywords, rounded to 3 decimals (readable, reproducible)."""
    return {k: round(float(rng.uniform(lo, hi)), 3) for k, (lo, hi) in RIG_RANGES.items()}


def energy_feasible(rig: dict[str, float], seed: int = 0) -> bool:
    """:class:`agents.EnergySwingUp` with the rig's true parameters swings up and holds the rod
    for :data:`HOLD_TIME` inside the track within 20 s."""
    import gymnasium as gym

    import pendulum_env  # noqa: F401
    from agents.swingup import EnergySwingUp
    from agents.swingup_learning import HoldMonitor, run_episode

    env = gym.make(ENV_ID, max_episode_steps=2000, **rig)
    try:
        policy = EnergySwingUp(env.unwrapped.params)
        dt = float(env.unwrapped.dt)
        monitor = HoldMonitor(0.2, round(HOLD_TIME / dt), rig.get("track_limit", 0.5), 0)
        state: list[Any] = [None]

        def act(obs: np.ndarray, k: int) -> float:
            u, state[0] = policy.predict(obs, state[0], episode_start=np.array([k == 0]))
            return float(u[0])

        run_episode(env, act, seed=seed, max_steps=2000, stop=monitor)
        return monitor.success
    finally:
        env.close()


def feasible_rigs(n: int, seed: int, max_draws: int) -> tuple[list[dict[str, float]], int]:
    """The first ``n`` feasible rigs of the draw seed and how many draws were dropped."""
    rng = np.random.default_rng(seed)
    kept: list[dict[str, float]] = []
    dropped = 0
    while len(kept) < n:
        if len(kept) + dropped >= max_draws:
            raise RuntimeError(f"only {len(kept)} feasible rigs in {max_draws} draws")
        rig = draw_rig(rng)
        if energy_feasible(rig):
            kept.append(rig)
        else:
            dropped += 1
    return kept, dropped


def _make_env(rig: dict[str, float], encoder: bool, max_episode_steps: int | None = None) -> Any:
    from koopman_pendulum.swingup.stages import make_env

    return make_env(encoder=encoder, env_kwargs=rig, max_episode_steps=max_episode_steps)


def episode_effort(result: Any) -> dict[str, float]:
    """The successful episode's hold (its last :data:`HOLD_TIME`, the catch's transient
    included; ``settled_*``: its last :data:`SETTLED_TIME`) and swing (before it)."""
    ep, dt = result.final_episode, result.dt
    if not result.success or ep is None:
        return {}
    n_hold = round(HOLD_TIME / dt)
    u, x = ep.inputs, ep.true_states[1:, 0]
    hold_u, hold_x = u[-n_hold:], x[-n_hold:]
    swing_u, swing_x = u[:-n_hold], x[:-n_hold]
    settled = round(SETTLED_TIME / dt)
    return {
        "hold_rms_u": float(np.sqrt(np.mean(hold_u**2))),
        "settled_rms_u": float(np.sqrt(np.mean(hold_u[-settled:] ** 2))),
        "settled_mean_abs_x": float(np.mean(np.abs(hold_x[-settled:]))),
        "hold_mean_abs_x": float(np.mean(np.abs(hold_x))),
        "hold_final_abs_x": float(abs(hold_x[-1])),
        "swing_energy_u": float(np.sum(swing_u**2) * dt),
        "swing_max_abs_x": float(np.max(np.abs(swing_x))) if swing_x.size else 0.0,
    }


def run_unit(spec: dict[str, Any]) -> dict[str, Any]:
    """Learn, then sweep recovery from rest: the unit's JSON (module docstring)."""
    import time

    from agents.rest_recovery import default_recovery_angles, recovery_sweep
    from agents.step_timing import step_time_stats
    from agents.swingup_learning import learn_swingup

    rig, encoder = spec["rig"], spec["condition"] == "encoder"
    t0 = time.perf_counter()
    env = _make_env(rig, encoder)
    try:
        res = learn_swingup(
            env, seed=spec["seed"], max_real_steps=spec["budget"], **spec["learn_options"]
        )
    finally:
        env.close()
    unit: dict[str, Any] = {
        "spec": spec,
        "success": bool(res.success),
        "real_steps": int(res.real_steps),
        "learning_steps": int(res.learning_steps),
        "episode_steps": int(res.final_episode.n_steps) if res.success else None,
        "iterations": len(res.history),
        "stopped": [h["stopped"] for h in res.history],
        "invalid_qp_steps": int(sum(h["invalid_qp_steps"] for h in res.history)),
        **episode_effort(res),
    }
    cpu = res.history[-1]["p99_step_cpu_time"] if res.history else math.nan
    times = res.final_episode.step_times if res.final_episode is not None else []
    unit["step_cpu_p99"] = cpu
    unit["step_cpu_median"] = res.history[-1]["median_step_cpu_time"] if res.history else None
    unit["step_wall"] = step_time_stats(times) if len(times) else None
    angles = default_recovery_angles()[:: spec["recovery_stride"]]
    limit = spec["recovery_time"]
    renv = _make_env(rig, encoder, max_episode_steps=round(limit / res.dt))
    try:
        rec = recovery_sweep(res.controller, renv, angles, time_limit=limit, seed=spec["seed"])
    finally:
        renv.close()
    unit["recovery"] = int(rec.n_success)
    unit["recovery_of"] = int(angles.size)
    unit["recovery_reasons"] = rec.reasons
    unit["wall_time"] = time.perf_counter() - t0
    return unit


def unit_specs(args: argparse.Namespace, rigs: list[dict[str, float]]) -> list[dict[str, Any]]:
    """One spec per (variant, condition, rig) and per (variant, condition, nominal seed)."""
    specs = []
    for variant, options in args.variants:
        common = {"recovery_stride": args.recovery_stride, "recovery_time": args.recovery_time,
                  "variant": variant, "learn_options": options}  # fmt: skip
        tag = "" if variant == "default" else f"-{variant}"
        # Rig-major order: a benchmark stopped early has both conditions of the rigs it ran.
        for i, rig in enumerate(rigs):
            for cond in args.conditions:
                specs.append({"name": f"rig{i:02d}-{cond}{tag}", "rig": rig, "condition": cond,
                              "seed": args.seed, "budget": BUDGETS[cond], **common})  # fmt: skip
        for s in range(args.nominal_seeds):
            for cond in args.conditions:
                specs.append({"name": f"nominal-s{s}-{cond}{tag}", "rig": {}, "condition": cond,
                              "seed": s, "budget": BUDGETS[cond], **common})  # fmt: skip
    return specs


def variant(text: str) -> tuple[str, dict[str, Any]]:
    """``NAME=JSON`` (keywords of learn_swingup) as ``(NAME, dict)``."""
    name, sep, options = text.partition("=")
    try:
        value = json.loads(options) if sep else {}
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"variant {text!r}: {exc}") from None
    if not name or not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"variant {text!r} is not NAME=JSON-object")
    return name, value


def cached(out: Path, spec: dict[str, Any]) -> dict[str, Any] | None:
    """The unit of ``spec`` from its JSON if its spec matches (resume), else ``None``."""
    path = out / "units" / f"{spec['name']}.json"
    try:
        unit = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return unit if unit.get("spec") == spec else None


def run_all(specs: list[dict[str, Any]], out: Path, workers: int, scheduler: str | None) -> None:
    """Run the units not cached yet, writing each as it finishes."""
    from koopman_pendulum.reporting import write_json

    todo = [s for s in specs if cached(out, s) is None]
    print(f"{len(specs) - len(todo)} of {len(specs)} units cached, {len(todo)} to run", flush=True)

    def done(spec: dict[str, Any], unit: dict[str, Any]) -> None:
        write_json(out / "units" / f"{spec['name']}.json", unit)
        print(f"{spec['name']}: success {unit['success']}, steps {unit['real_steps']}, "
              f"recovery {unit['recovery']}/{unit['recovery_of']}, "
              f"{unit['wall_time']:.0f} s", flush=True)  # fmt: skip

    if scheduler is not None:
        from koopman_pendulum.rl.distributed import run_units

        run_units(todo, run_unit, scheduler=scheduler, on_done=done)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_unit, s): s for s in todo}
        for f in as_completed(futures):
            try:
                done(futures[f], f.result())
            except Exception as exc:  # a failed unit is reported, never cached
                print(f"{futures[f]['name']}: FAILED {exc!r}", flush=True)


def _median(values: list[float]) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else None


def summarise(units: list[dict[str, Any]]) -> dict[str, Any]:
    """Per group (randomized / nominal, condition): counts, medians, ranges."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for u in units:
        kind = "nominal" if u["spec"]["name"].startswith("nominal") else "randomized"
        key = f"{kind}-{u['spec']['condition']}-{u['spec']['variant']}"
        groups.setdefault(key, []).append(u)
    out = {}
    for name, us in sorted(groups.items()):
        ok = [u for u in us if u["success"]]
        out[name] = {
            "units": len(us),
            "success": len(ok),
            "median_real_steps": _median([u["real_steps"] for u in ok]),
            "median_learning_steps": _median([u["learning_steps"] for u in ok]),
            "recovery": sum(u["recovery"] for u in us),
            "recovery_of": sum(u["recovery_of"] for u in us),
            "median_hold_rms_u": _median([u.get("hold_rms_u") for u in ok]),
            "max_hold_final_abs_x_over_track": max(
                (u["hold_final_abs_x"] / u["spec"]["rig"].get("track_limit", 0.5) for u in ok),
                default=None,
            ),
            "median_step_cpu_median": _median([u["step_cpu_median"] for u in us]),
            "max_step_cpu_p99": max((u["step_cpu_p99"] for u in us), default=None),
            "invalid_qp_steps": sum(u["invalid_qp_steps"] for u in us),
        }
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def table(units: list[dict[str, Any]]) -> str:
    """Markdown table, one row per unit."""
    cols = ["name", "l [m]", "M [kg]", "G [N]", "track [m]", "success", "steps", "learning",
            "recovery", "hold RMS u", "hold mean|x| [m]", "swing Σu²dt", "swing max|x| [m]",
            "step med [ms]", "step p99 [ms]", "invalid QP"]  # fmt: skip
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for u in units:
        rig, ms = u["spec"]["rig"], 1e3
        row = [u["spec"]["name"], rig.get("pole_length", 0.365), rig.get("cart_mass", 1.12),
               rig.get("force_gain", 7.5), rig.get("track_limit", 0.5), u["success"],
               u["real_steps"], u["learning_steps"], f"{u['recovery']}/{u['recovery_of']}",
               u.get("hold_rms_u"), u.get("hold_mean_abs_x"), u.get("swing_energy_u"),
               u.get("swing_max_abs_x"), (u["step_cpu_median"] or 0) * ms,
               (u["step_cpu_p99"] or 0) * ms, u["invalid_qp_steps"]]  # fmt: skip
        lines.append("| " + " | ".join(_fmt(v) for v in row) + " |")
    return "\n".join(lines)


def figure(units: list[dict[str, Any]], path: Path) -> None:
    """Real steps against pole length, per condition; failures at the budget."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from koopman_pendulum.reporting import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for cond, marker in (("clean", "o"), ("encoder", "s")):
        us = [u for u in units if u["spec"]["condition"] == cond]
        for ok, color in ((True, "tab:blue"), (False, "tab:red")):
            sel = [u for u in us if u["success"] == ok]
            lengths = [u["spec"]["rig"].get("pole_length", 0.365) for u in sel]
            axes[0].scatter(lengths, [u["real_steps"] for u in sel], marker=marker, c=color,
                            label=f"{cond}, {'success' if ok else 'failed'}")  # fmt: skip
            axes[1].scatter(lengths, [u["recovery"] / u["recovery_of"] for u in sel],
                            marker=marker, c=color)  # fmt: skip
    axes[0].set(xlabel="pole length [m]", ylabel="real env steps", title="steps to success")
    axes[1].set(xlabel="pole length [m]", ylabel="fraction of start angles",
                title="recovery from rest (final controller)")  # fmt: skip
    axes[0].legend(fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rigs", type=int, default=20, help="feasible randomized rigs")
    p.add_argument("--nominal-seeds", type=int, default=0, help="also the nominal rig, seeds")
    p.add_argument("--draw-seed", type=int, default=0, help="seed of the rig draws")
    p.add_argument("--seed", type=int, default=0, help="learning seed of the randomized rigs")
    p.add_argument("--conditions", type=lambda s: s.split(","), default=["clean", "encoder"])
    p.add_argument("--recovery-stride", type=int, default=1, help="every k-th of the 30 angles")
    p.add_argument("--recovery-time", type=float, default=20.0, help="s per recovery run")
    p.add_argument(
        "--variants",
        type=variant,
        nargs="+",
        default=[("default", {})],
        help="NAME=JSON keywords of learn_swingup, e.g. raw='{\"smooth_estimates\": false}'",
    )
    p.add_argument("--workers", type=int, default=1, help="local processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")
    p.add_argument("--out", type=Path, default=Path("results/bench_swingup_rigs"))
    args = p.parse_args(argv)
    bad = [c for c in args.conditions if c not in BUDGETS]
    if bad or args.rigs < 0 or args.nominal_seeds < 0 or args.recovery_stride < 1:
        p.error(f"invalid settings: conditions {bad or 'ok'}, rigs/seeds >= 0, stride >= 1")
    from koopman_pendulum.reporting import write_json, write_text

    rigs_path = args.out / "rigs.json"
    drawn = json.loads(rigs_path.read_text()) if rigs_path.exists() else None
    if drawn is None or drawn["draw_seed"] != args.draw_seed or len(drawn["rigs"]) < args.rigs:
        rigs, dropped = feasible_rigs(args.rigs, args.draw_seed, max_draws=20 * args.rigs + 10)
        drawn = {"draw_seed": args.draw_seed, "rigs": rigs, "dropped": dropped}
        write_json(rigs_path, drawn)
    rigs = drawn["rigs"][: args.rigs]
    print(f"{len(rigs)} feasible rigs kept, {drawn['dropped']} draws dropped (infeasible for "
          "EnergySwingUp with the true parameters)", flush=True)  # fmt: skip
    specs = unit_specs(args, rigs)
    run_all(specs, args.out, args.workers, args.scheduler)
    units = [u for u in (cached(args.out, s) for s in specs) if u is not None]
    summary = {"rigs_kept": len(rigs), "rigs_dropped": drawn["dropped"], **summarise(units)}
    write_json(args.out / "summary.json", {"summary": summary, "units": units})
    text = table(units) + "\n\n" + json.dumps(summary, indent=1) + "\n"
    write_text(args.out / "summary.md", text)
    if units:
        figure(units, args.out / "rigs.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
