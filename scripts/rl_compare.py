"""How many real env steps does the Koopman route save, and what does it cost in control quality?

Run as ``koopman-pendulum rl`` or ``python -m scripts.rl_compare``. For the ``balance`` and
``swingup`` tasks and each seed:

``ppo``, ``sac``
    model-free, trained on the real env (PPO on 4 env copies), evaluated on the real env at
    checkpoints: return against real env steps.
``koopman_ppo``, ``koopman_sac``
    for each data budget ``N``: ``N`` real steps of excitation data
    (:func:`agents.rl_evaluation.collect_model_data`), a model selected with ``sweep``, the same
    agent trained on ``pendulum_env/CartPendulumSurrogate-v0`` for the same number of (surrogate)
    steps, evaluated on the real env; next to it, the model's open-loop error along the agent's
    real closed loop.
``koopman_relift_ppo``, ``koopman_relift_sac``
    the same with the surrogate re-lifting its state every step
    (``KoopmanSurrogateEnv(relift=True)``, ``x̂⁺ = C (A Ψ(x̂) + B u)``): the lifted surrogate
    carries unstable modes the input cannot reach (see :mod:`agents.rl`), on which not even the
    LQR that balances the real plant can balance it.
classical
    ``lqr`` (linearized LQR) and ``koopman_lqr`` (LQR on the model of budget ``N``) for balance;
    ``energy_swingup`` (energy pumping + linearized LQR catch) and ``energy_koopman_lqr`` (the
    same pumping, Koopman LQR catch) for swing-up.

Every evaluation runs :func:`agents.rl_evaluation.evaluate_agent` (SB3 ``evaluate_policy``) on the
same seeded real-env starts. ``--stress`` adds a final evaluation through ``EncoderNoise`` +
``KalmanVelocityEstimator``.

Outputs in ``--out``: ``<task>.png`` (return vs real env steps, mean ± std over seeds, classical
controllers as horizontal lines), ``results.md`` (table), ``results.json`` (everything),
``units/*.json`` (one cached result per (task, method, seed, N): a rerun skips what exists, so
the run can be resumed or run in parts with ``--task`` / ``--method`` / ``--seeds`` / ``--n-real``;
``--force`` recomputes), ``policies/`` (saved agents), ``models/`` (the selected Koopman models),
``tb/`` (TensorBoard logs, only if ``tensorboard`` is installed).

Heavy imports stay inside the functions so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

TASKS = ("balance", "swingup")
ALGORITHMS = ("ppo", "sac")
#: Methods per task, in table order.
_RL = ("ppo", "sac", "koopman_ppo", "koopman_sac", "koopman_relift_ppo", "koopman_relift_sac")
TASK_METHODS: dict[str, tuple[str, ...]] = {
    "balance": (*_RL, "lqr", "koopman_lqr"),
    "swingup": (*_RL, "energy_swingup", "energy_koopman_lqr"),
}
METHODS = tuple(dict.fromkeys(m for ms in TASK_METHODS.values() for m in ms))
#: Methods that use a Koopman model (one result per data budget N).
KOOPMAN_METHODS = (
    "koopman_ppo",
    "koopman_sac",
    "koopman_relift_ppo",
    "koopman_relift_sac",
    "koopman_lqr",
    "energy_koopman_lqr",
)
#: Koopman RL method -> (algorithm, surrogate mode of :func:`agents.rl.make_train_env`).
SURROGATE_METHODS: dict[str, tuple[str, str]] = {
    f"koopman_{mode}{algo}": (algo, "relift" if mode else "lifted")
    for algo in ("ppo", "sac")
    for mode in ("", "relift_")
}
#: Methods whose result does not depend on the seed (deterministic design, seeded eval starts).
SEEDLESS_METHODS = ("lqr", "energy_swingup")

#: Nominal throughput on the shared 2-core machine, measured (1 torch thread; env steps per
#: second of training, evaluation excluded), used only for the budget printed at start.
THROUGHPUT = {"ppo": 2800.0, "sac": 170.0}
#: Nominal cost of one evaluation episode (1000 steps, batched) [s].
EVAL_EPISODE_COST = 0.15


@dataclass
class Budget:
    """Size of the experiment (see :data:`FULL` and :data:`QUICK`)."""

    seeds: tuple[int, ...]
    #: training steps per (task, algorithm), the same on the real env and on the surrogate
    timesteps: dict[str, dict[str, int]]
    #: Koopman data budgets N per task [real env steps]
    n_real: dict[str, tuple[int, ...]]
    eval_points: int = 10
    eval_episodes: int = 5
    eval_seed: int = 10_000
    sweep_kw: dict[str, Any] = field(default_factory=dict)

    def estimate(self, tasks: tuple[str, ...], methods: tuple[str, ...]) -> dict[str, float]:
        """Nominal wall seconds per task (training + checkpoint evaluations)."""
        out = {}
        for task in tasks:
            total = 0.0
            n_eval = (self.eval_points + 1) * self.eval_episodes * EVAL_EPISODE_COST
            for algo in ALGORITHMS:
                koop = sum(m in methods for m, (a, _) in SURROGATE_METHODS.items() if a == algo)
                runs = (algo in methods) + len(self.n_real[task]) * koop
                total += runs * (self.timesteps[task][algo] / THROUGHPUT[algo] + n_eval)
            out[task] = total * len(self.seeds)
        return out


FULL = Budget(
    seeds=(0, 1),
    timesteps={
        "balance": {"ppo": 100_000, "sac": 10_000},
        "swingup": {"ppo": 100_000, "sac": 20_000},
    },
    n_real={"balance": (1000, 5000), "swingup": (4000, 20000)},
    eval_points=10,
)
QUICK = Budget(
    seeds=(0,),
    timesteps={"balance": {"ppo": 2048, "sac": 1000}, "swingup": {"ppo": 4096, "sac": 1000}},
    n_real={"balance": (1000,), "swingup": (1000,)},
    eval_points=2,
    eval_episodes=2,
    sweep_kw={"p": (2,), "q": (1.0,)},
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/rl"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="a few thousand steps, one seed")
    parser.add_argument("--task", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument(
        "--method", nargs="+", choices=METHODS, default=list(METHODS), help="methods to run"
    )
    parser.add_argument("--seeds", nargs="+", type=int, help="seeds (default: 0 1; quick: 0)")
    parser.add_argument("--n-real", nargs="+", type=int, help="Koopman data budgets N (all tasks)")
    parser.add_argument(
        "--steps-scale", type=float, default=1.0, help="multiply every training budget"
    )
    parser.add_argument("--eval-episodes", type=int, help="episodes per evaluation")
    parser.add_argument("--eval-points", type=int, help="checkpoint evaluations per training run")
    parser.add_argument("--stress", action="store_true", help="also evaluate with encoder noise")
    parser.add_argument("--force", action="store_true", help="recompute cached results")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads")


def _budget(args: argparse.Namespace) -> Budget:
    base = QUICK if args.quick else FULL
    b = Budget(**{k: v for k, v in asdict(base).items()})
    if args.seeds:
        b.seeds = tuple(args.seeds)
    if args.n_real:
        b.n_real = {t: tuple(args.n_real) for t in TASKS}
    if args.steps_scale <= 0:
        raise ValueError(f"--steps-scale must be > 0, got {args.steps_scale}")
    b.timesteps = {
        t: {a: max(256, round(n * args.steps_scale)) for a, n in d.items()}
        for t, d in b.timesteps.items()
    }
    if args.eval_episodes:
        b.eval_episodes = int(args.eval_episodes)
    if args.eval_points:
        b.eval_points = int(args.eval_points)
    return b


# ------------------------------------------------------------------------------------------------
# units of work (each cached as one JSON file)
# ------------------------------------------------------------------------------------------------


def _unit_name(task: str, method: str, seed: int | None, n_real: int | None) -> str:
    name = f"{task}__{method}__" + ("seedless" if seed is None else f"seed{seed}")
    return name + (f"__N{n_real}" if n_real is not None else "")


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


class Runner:
    """Runs and caches the units of the experiment."""

    def __init__(self, args: argparse.Namespace, budget: Budget) -> None:
        self.args = args
        self.b = budget
        self.out: Path = args.out
        self.units = self.out / "units"
        self.models = self.out / "models"
        self.policies = self.out / "policies"
        for d in (self.units, self.models, self.policies):
            d.mkdir(parents=True, exist_ok=True)
        self.progress = not args.no_progress

    # -- cache ----------------------------------------------------------------------------------
    def cached(self, name: str, signature: dict[str, Any]) -> dict[str, Any] | None:
        path = self.units / f"{name}.json"
        if self.args.force or not path.is_file():
            return None
        unit = json.loads(path.read_text(encoding="utf-8"))
        return unit if unit.get("signature") == _clean(signature) else None

    def store(self, name: str, unit: dict[str, Any]) -> dict[str, Any]:
        unit = _clean(unit)
        (self.units / f"{name}.json").write_text(json.dumps(unit, indent=1), encoding="utf-8")
        return unit

    def begin(
        self, name: str, sig: dict[str, Any], key: tuple[str, str, int, int | None], what: str = ""
    ) -> tuple[dict[str, Any], bool]:
        """``(cached unit, True)`` when this unit ran with ``sig`` before, else a new unit's
        header ``({task, method, seed, n_real, signature}, False)``."""
        hit = self.cached(name, sig)
        if hit is not None:
            print(f"[cached] {name}")
            return hit, True
        print(f"[run] {name}{what}")
        task, method, seed, n_real = key
        unit = {"task": task, "method": method, "seed": seed, "n_real": n_real, "signature": sig}
        return unit, False

    # -- Koopman models -------------------------------------------------------------------------
    def model(self, task: str, seed: int, n_real: int) -> tuple[Any, dict[str, Any]]:
        """The selected model of (task, seed, N), fitted once and cached in ``models/``."""
        from agents.rl_evaluation import collect_model_data, fit_koopman_model
        from koopman_models.edmd import PQEDMD

        stem = self.models / f"{task}_seed{seed}_N{n_real}"
        meta = stem.with_suffix(".json")
        sig = _clean({"sweep_kw": self.b.sweep_kw})
        if meta.is_file() and not self.args.force:
            info = json.loads(meta.read_text(encoding="utf-8"))
            if info.get("signature") == sig:
                if info.get("error"):
                    raise ValueError(info["error"])
                return PQEDMD.load(stem.with_suffix(".npz")), info
        t0 = time.perf_counter()
        data = collect_model_data(task, n_real, seed)
        info: dict[str, Any] = {
            "signature": sig,
            "real_steps": data.real_steps,
            "sources": data.sources,
            "n_train_rollouts": len(data.train),
            "n_validation_windows": len(data.validation),
        }
        try:
            model, row = fit_koopman_model(data, self.b.sweep_kw)
        except ValueError as exc:
            info["error"] = str(exc)
            meta.write_text(json.dumps(_clean(info), indent=1), encoding="utf-8")
            raise
        info.update(row)
        info["fit_wall_time"] = time.perf_counter() - t0
        model.save(stem.with_suffix(".npz"))
        meta.write_text(json.dumps(_clean(info), indent=1), encoding="utf-8")
        return model, info

    # -- units ----------------------------------------------------------------------------------
    def rl(self, task: str, method: str, seed: int, n_real: int | None) -> dict[str, Any]:
        """PPO/SAC on the real env (``n_real`` None) or on the surrogate of budget ``n_real``."""
        from agents.hyperparams import get_hyperparams
        from agents.rl import make_agent, tensorboard_available
        from agents.rl_evaluation import RealEnvEvalCallback, evaluate_agent, open_loop_error

        algo, mode = SURROGATE_METHODS.get(method, (method, None))
        name = _unit_name(task, method, seed, n_real)
        steps = self.b.timesteps[task][algo]
        overrides: dict[str, Any] = {}
        if algo == "sac":  # keep some learning in tiny budgets
            overrides["learning_starts"] = min(1000, steps // 4)
        sig = {
            "hyperparams": get_hyperparams(task, algo, **overrides),
            "timesteps": steps,
            "eval_points": self.b.eval_points,
            "eval_episodes": self.b.eval_episodes,
            "stress": bool(self.args.stress),
            "sweep_kw": self.b.sweep_kw if n_real is not None else None,
        }
        what = f": {steps} {'surrogate' if n_real else 'real'} training steps"
        unit, done = self.begin(name, sig, (task, method, seed, n_real), what)
        if done:
            return unit
        t0 = time.perf_counter()
        model = None
        if n_real is not None:
            try:
                model, info = self.model(task, seed, n_real)
            except ValueError as exc:
                unit.update(error=f"no model: {exc}", real_steps=n_real, wall_time=0.0)
                print(f"  {unit['error']}")
                return self.store(name, unit)
            unit["model"] = info
        tb = self.out / "tb" if tensorboard_available() else None
        agent = make_agent(
            algo,
            task,
            seed=seed,
            surrogate_model=model,
            surrogate_mode=mode or "lifted",
            tensorboard_log=tb,
            **overrides,
        )
        real_cost = None if model is None else int(unit["model"]["real_steps"])
        callback = RealEnvEvalCallback(
            agent,
            task,
            eval_freq=max(1, steps // self.b.eval_points),
            n_episodes=self.b.eval_episodes,
            seed=self.b.eval_seed,
            real_steps=None if real_cost is None else (lambda t: real_cost),
        )
        agent.learn(steps, callback=callback, progress_bar=self.progress, tb_log_name=name)
        train_time = time.perf_counter() - t0
        final = callback.records[-1]
        unit.update(
            curve=callback.records,
            final={k: final[k] for k in ("mean_return", "std_return", "success_rate")},
            train_steps=agent.num_timesteps,
            real_steps=agent.num_timesteps if real_cost is None else real_cost,
            wall_time=train_time,
            eval_time=callback.eval_time,
            policy=str(agent.save(self.policies / name)),
        )
        if model is not None:
            unit["open_loop"] = open_loop_error(model, agent, task, seed=self.b.eval_seed)
        if self.args.stress:
            unit["stress"] = evaluate_agent(
                agent, task, self.b.eval_episodes, self.b.eval_seed, stress=True
            ).to_dict()
        print(
            f"  final real-env return {final['mean_return']:.1f} ± {final['std_return']:.1f}, "
            f"success {final['success_rate']:.0%}, {unit['real_steps']} real steps, "
            f"{train_time:.0f} s"
        )
        return self.store(name, unit)

    def classical(
        self, task: str, method: str, seed: int | None, n_real: int | None
    ) -> dict[str, Any]:
        """LQR / energy swing-up (no data) or Koopman LQR on the model of (seed, N)."""
        from agents.rl_evaluation import evaluate_agent, open_loop_error

        name = _unit_name(task, method, seed, n_real)
        sig = {
            "eval_episodes": self.b.eval_episodes,
            "stress": bool(self.args.stress),
            "sweep_kw": self.b.sweep_kw if n_real is not None else None,
        }
        unit, done = self.begin(name, sig, (task, method, seed, n_real))
        if done:
            return unit
        t0 = time.perf_counter()
        model = None
        try:
            if n_real is not None:
                model, info = self.model(task, seed, n_real)
                unit["model"] = info
            policy = _classical_policy(method, model)
        except ValueError as exc:
            unit.update(error=str(exc), real_steps=n_real or 0, wall_time=time.perf_counter() - t0)
            print(f"  failed: {exc}")
            return self.store(name, unit)
        res = evaluate_agent(policy, task, self.b.eval_episodes, self.b.eval_seed)
        unit.update(
            final={
                "mean_return": res.mean_return,
                "std_return": res.std_return,
                "success_rate": res.success_rate,
            },
            evaluation=res.to_dict(),
            real_steps=0 if model is None else int(unit["model"]["real_steps"]),
            wall_time=time.perf_counter() - t0,
            controller=repr(policy),
        )
        if model is not None:
            unit["open_loop"] = open_loop_error(model, policy, task, seed=self.b.eval_seed)
        if self.args.stress:
            unit["stress"] = evaluate_agent(
                policy, task, self.b.eval_episodes, self.b.eval_seed, stress=True
            ).to_dict()
        print(f"  return {res.mean_return:.1f}, success {res.success_rate:.0%}")
        return self.store(name, unit)


def _classical_policy(method: str, model: Any) -> Any:
    from agents.lqr import KoopmanLQR, LinearizedLQR
    from agents.swingup import EnergySwingUp

    if method == "lqr":
        return LinearizedLQR()
    if method == "koopman_lqr":
        return KoopmanLQR(model)
    if method == "energy_swingup":
        return EnergySwingUp()
    if method == "energy_koopman_lqr":
        return EnergySwingUp(balance=KoopmanLQR(model))
    raise ValueError(f"unknown classical method {method!r}")


# ------------------------------------------------------------------------------------------------
# aggregation and outputs
# ------------------------------------------------------------------------------------------------


def _mean_std(values: list[float]) -> tuple[float, float]:
    import numpy as np

    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std())


def summarize(units: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (task, method, N), aggregated over seeds."""
    groups: dict[tuple[str, str, Any], list[dict[str, Any]]] = {}
    for u in units:
        groups.setdefault((u["task"], u["method"], u.get("n_real")), []).append(u)
    rows = []
    for (task, method, n_real), us in groups.items():
        ok = [u for u in us if "final" in u]
        ret = _mean_std([u["final"]["mean_return"] for u in ok])
        succ = _mean_std([u["final"]["success_rate"] for u in ok])
        row = {
            "task": task,
            "method": method,
            "n_real": n_real,
            "seeds": sorted(u["seed"] for u in us if u["seed"] is not None),
            "real_steps": _mean_std([u.get("real_steps") for u in us])[0],
            "return_mean": ret[0],
            "return_std": ret[1],
            "success_rate": succ[0],
            "best_checkpoint_return": _mean_std(
                [max(r["mean_return"] for r in u["curve"]) for u in ok if u.get("curve")]
            )[0],
            "wall_time": _mean_std([u.get("wall_time") for u in us])[0],
            "errors": [u["error"] for u in us if u.get("error")],
        }
        models = [u["model"] for u in us if u.get("model")]
        if models:
            row["model_val_error"] = _mean_std([m.get("val_mean_abs") for m in models])[0]
            row["model_basis"] = sorted(
                {
                    f"{m.get('family')} p={m.get('p')} q={m.get('q')} d={m.get('n_final')}"
                    for m in models
                }
            )
        loops = [u["open_loop"] for u in us if u.get("open_loop")]
        if loops:
            row["open_loop_H50"] = _mean_std([o.get("H50") for o in loops])[0]
            row["open_loop_H100"] = _mean_std([o.get("H100") for o in loops])[0]
        stress = [u["stress"] for u in us if u.get("stress")]
        if stress:
            row["stress_return"] = _mean_std([s["mean_return"] for s in stress])[0]
            row["stress_success_rate"] = _mean_std([s["success_rate"] for s in stress])[0]
        rows.append(row)
    order = {m: i for i, m in enumerate(METHODS)}
    rows.sort(key=lambda r: (TASKS.index(r["task"]), order[r["method"]], r["n_real"] or 0))
    return rows


def _fmt(v: Any, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def markdown(rows: list[dict[str, Any]], budget: Budget) -> str:
    """The results table (one per task) as markdown."""
    lines = [
        "# RL vs Koopman surrogate vs LQR on the cart-pendulum",
        "",
        f"Seeds {list(budget.seeds)}; {budget.eval_episodes} real-env evaluation episodes per "
        f"checkpoint (seed {budget.eval_seed}); return = sum of rewards over the 10 s episode "
        "(balance: 1 per step alive, max 1000; swing-up: ½(1+cos θ) − ¼(x/0.5)² per step). "
        "Return and success: final policy; best checkpoint: the best real-env evaluation "
        "during training (optimistic, it selects on the evaluation). "
        "Real steps: env steps on the real plant (training for model-free, excitation data for "
        "Koopman, none for LQR / energy swing-up). Wall time: per seed, training + checkpoint "
        "evaluations. Model ε: validation open-loop error of the selected model (0.25 s windows); "
        "open-loop H50/H100: mean |s − ŝ| of the model along the agent's real closed loop over "
        "0.5 s / 1 s (– = diverged).",
        "",
    ]
    head = (
        "| method | N | real steps | return (mean ± std) | success | best checkpoint | "
        "wall time [s] | model | model ε | open-loop H50 | H100 | stress return | stress success | "
        "notes |"
    )
    for task in TASKS:
        trows = [r for r in rows if r["task"] == task]
        if not trows:
            continue
        lines += [f"## {task}", "", head, "|" + "---|" * 14]
        for r in trows:
            notes = "; ".join(sorted(set(r["errors"])))[:200].replace("|", "/")
            success, stress = r["success_rate"], r.get("stress_success_rate")
            cells = [
                r["method"],
                str(r["n_real"] or ""),
                _fmt(r["real_steps"], ".0f"),
                f"{_fmt(r['return_mean'])} ± {_fmt(r['return_std'])}",
                _fmt(None if success != success else 100 * success, ".0f") + "%",
                _fmt(r["best_checkpoint_return"]),
                _fmt(r["wall_time"], ".0f"),
                ", ".join(r.get("model_basis", [])),
                _fmt(r.get("model_val_error"), ".3g"),
                _fmt(r.get("open_loop_H50"), ".3g"),
                _fmt(r.get("open_loop_H100"), ".3g"),
                _fmt(r.get("stress_return")),
                _fmt(None if stress is None else 100 * stress, ".0f"),
                notes,
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(task: str, units: list[dict[str, Any]], rows: list[dict[str, Any]], path: Path) -> Path:
    """Return against real env steps for every method of ``task`` (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 5))
    colors = {m: f"C{i}" for i, m in enumerate(METHODS)}
    for algo in ALGORITHMS:  # model-free learning curves, mean ± std over seeds on the eval grid
        curves = [
            u["curve"]
            for u in units
            if u["task"] == task and u["method"] == algo and u.get("curve")
        ]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        x = np.array([[c[i]["real_steps"] for i in range(n)] for c in curves]).mean(axis=0)
        y = np.array([[c[i]["mean_return"] for i in range(n)] for c in curves])
        ax.plot(x, y.mean(axis=0), "-o", ms=3, color=colors[algo], label=f"{algo.upper()} (real)")
        ax.fill_between(
            x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), color=colors[algo], alpha=0.2
        )
    for r in rows:
        if r["task"] != task or not math.isfinite(r["return_mean"]):
            continue
        m = r["method"]
        if m in SEEDLESS_METHODS:
            ax.axhline(r["return_mean"], color=colors[m], ls="--", label=m.replace("_", " "))
    for m in KOOPMAN_METHODS:
        pts = [
            r
            for r in rows
            if r["task"] == task and r["method"] == m and math.isfinite(r["return_mean"])
        ]
        if pts:
            ax.errorbar(
                [r["real_steps"] for r in pts],
                [r["return_mean"] for r in pts],
                yerr=[r["return_std"] for r in pts],
                fmt="s-." if m in SURROGATE_METHODS else "D:",
                color=colors[m],
                capsize=3,
                label=m.replace("_", " ") + " (vs data N)",
            )
    ax.set_xscale("symlog", linthresh=100)
    ax.set_xlabel("real env steps (training for model-free, excitation data for Koopman)")
    ax.set_ylabel("real-env return (mean over episodes; band/bars: std over seeds)")
    ax.set_title(f"{task}: return on the real env vs real env steps")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    import os

    # The sweep's fits are small; extra BLAS threads only oversubscribe the 2 cores (effective
    # when numpy is not loaded yet; the sweep passes it to its workers in any case).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(max(1, int(args.torch_threads)))
    budget = _budget(args)
    tasks = tuple(t for t in TASKS if t in args.task)
    methods = tuple(args.method)
    args.out.mkdir(parents=True, exist_ok=True)

    est = budget.estimate(tasks, methods)
    print(f"RL comparison ({'quick' if args.quick else 'full'}) -> {args.out}")
    print(
        f"seeds: {list(budget.seeds)}; evaluation seed {budget.eval_seed}, "
        f"{budget.eval_episodes} episodes x {budget.eval_points} checkpoints"
    )
    for task in tasks:
        ts = budget.timesteps[task]
        print(
            f"  {task}: PPO {ts['ppo']} / SAC {ts['sac']} training steps per run; Koopman data "
            f"N = {list(budget.n_real[task])}; methods "
            f"{[m for m in TASK_METHODS[task] if m in methods]}"
        )
    per_task = ", ".join(f"{t} {s / 60:.1f}" for t, s in est.items())
    print(f"budget: ~{sum(est.values()) / 60:.1f} min nominal ({per_task}); cached units skipped")

    runner = Runner(args, budget)
    t_start = time.perf_counter()
    for task in tasks:
        for method in TASK_METHODS[task]:
            if method not in methods:
                continue
            if method in SEEDLESS_METHODS:
                runner.classical(task, method, None, None)
                continue
            for seed in budget.seeds:
                if method in ALGORITHMS:
                    runner.rl(task, method, seed, None)
                elif method in SURROGATE_METHODS:
                    for n in budget.n_real[task]:
                        runner.rl(task, method, seed, n)
                else:
                    for n in budget.n_real[task]:
                        runner.classical(task, method, seed, n)

    # Aggregate everything cached in the folder that matches this budget's seeds and N.
    units = []
    for path in sorted(runner.units.glob("*.json")):
        u = json.loads(path.read_text(encoding="utf-8"))
        if u["task"] not in tasks or u["method"] not in methods:
            continue
        if u["seed"] is not None and u["seed"] not in budget.seeds:
            continue
        if u.get("n_real") is not None and u["n_real"] not in budget.n_real[u["task"]]:
            continue
        units.append(u)
    rows = summarize(units)
    figures = [str(plot(t, units, rows, args.out / f"{t}.png")) for t in tasks]
    md = markdown(rows, budget)
    (args.out / "results.md").write_text(md, encoding="utf-8")
    payload = {
        "budget": asdict(budget),
        "tasks": list(tasks),
        "methods": list(methods),
        "summary": rows,
        "units": units,
        "figures": figures,
        "wall_time": time.perf_counter() - t_start,
    }
    (args.out / "results.json").write_text(json.dumps(_clean(payload), indent=1), encoding="utf-8")
    print(md)
    print(f"total wall time {time.perf_counter() - t_start:.0f} s; outputs in {args.out}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
