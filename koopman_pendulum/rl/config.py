"""Configuration of ``koopman-pendulum rl``: tasks, methods, budgets ``FULL`` / ``QUICK``.

Standard library only: :mod:`koopman_pendulum.rl.options` (the CLI's parser) takes the tasks and
methods from here.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

__all__ = [
    "ALGORITHMS",
    "EVAL_EPISODE_COST",
    "FULL",
    "KOOPMAN_METHODS",
    "MAX_ABS_RETURN",
    "METHODS",
    "QUICK",
    "REFERENCE_METHODS",
    "RL_METHODS",
    "SEEDLESS_METHODS",
    "SURROGATE_DATA_MARGIN",
    "SURROGATE_METHODS",
    "SWING_METHODS",
    "TASKS",
    "TASK_METHODS",
    "THROUGHPUT",
    "Budget",
    "UnitKey",
    "algorithm_and_mode",
    "budget_for",
    "method_budgets",
    "planned_units",
]

TASKS = ("balance", "swingup")
ALGORITHMS = ("ppo", "sac")
#: Methods per task, in table order.
RL_METHODS = (
    "ppo",
    "sac",
    "koopman_ppo",
    "koopman_sac",
    "koopman_relift_ppo",
    "koopman_relift_sac",
)
#: The agents trained on the surrogate of the learned swing-up's final model (swing-up only;
#: :func:`agents.learn_swingup` with at most N real steps, its data along its own swings). The
#: excitation models of the other Koopman methods never see a swing through: on them the energy
#: swing-up, which swings the plant up (754), earns -3 to 112, on these (seeds 0-4) 290-751.
#: Measured (5 seeds, 200 k SAC steps, 2.5-3.0 k real steps): SAC finals on the plant 816, 677,
#: 814, 771, 817 (IQM 800.5; SAC on the plant, 200 k real steps: 801.4); PPO 84-474.
SWING_METHODS = ("koopman_swing_ppo", "koopman_swing_sac")
TASK_METHODS: dict[str, tuple[str, ...]] = {
    "balance": (*RL_METHODS, "lqr", "koopman_lqr", "koopman_mpc"),
    "swingup": (
        *RL_METHODS,
        *SWING_METHODS,
        "energy_swingup",
        "energy_koopman_lqr",
        "koopman_mpc",
    ),
}
METHODS = tuple(dict.fromkeys(m for ms in TASK_METHODS.values() for m in ms))
#: The classical reference per task: the hand-designed controller from the known physics, with
#: no data (its return is the level "as good as the textbook controller").
REFERENCE_METHODS: dict[str, str] = {"balance": "lqr", "swingup": "energy_swingup"}
#: Methods that use a Koopman model (one result per data budget N).
KOOPMAN_METHODS = (
    "koopman_ppo",
    "koopman_sac",
    "koopman_relift_ppo",
    "koopman_relift_sac",
    *SWING_METHODS,
    "koopman_lqr",
    "energy_koopman_lqr",
    # balance: the constrained Koopman MPC on the model of budget N; swing-up: the data-driven
    # swing-up (agents.learn_swingup) with N real steps at most, excitation included
    "koopman_mpc",
)
#: Koopman RL method -> (algorithm, surrogate mode of :func:`agents.rl.agent.make_train_env`).
SURROGATE_METHODS: dict[str, tuple[str, str]] = {
    **{
        f"koopman_{mode}{algo}": (algo, "relift" if mode else "lifted")
        for algo in ("ppo", "sac")
        for mode in ("", "relift_")
    },
    # the learned swing-up's model is bilinear and re-lifted (agents.swingup_learning)
    **{m: (m.rsplit("_", 1)[1], "relift") for m in SWING_METHODS},
}


def algorithm_and_mode(method: str) -> tuple[str, str | None]:
    """``(SB3 algorithm, surrogate mode)`` of an RL method: ``"koopman_relift_sac"`` ->
    ``("sac", "relift")``, ``"ppo"`` -> ``("ppo", None)`` (trained on the real env)."""
    return SURROGATE_METHODS.get(method, (method, None))


#: Data margin of the surrogate's HALT (``KoopmanSurrogateEnv(data_margin=)``: an episode ends
#: where the state leaves the model's data box widened by this fraction) per surrogate mode;
#: ``--surrogate-data-margin`` overrides it. Measured (balance, PPO, 5 seeds x N 1000 / 5000):
#: on the re-lifted surrogate without it the final policies balanced the plant on 2 of 10 units,
#: all the others leaving the track the surrogate's clipped cart never reaches; with 0.25 (the
#: relift margin) on 10 of 10. The lifted surrogate's episodes end by divergence (62-75 steps).
SURROGATE_DATA_MARGIN: dict[str, float | None] = {"lifted": None, "relift": 0.25}
#: Methods whose result does not depend on the seed (deterministic design, seeded eval starts).
SEEDLESS_METHODS = ("lqr", "energy_swingup")

#: Bound of any episode return [-]: evaluation episodes last at most 1000 steps (10 s) and every
#: task's reward is within [-1, 1] per step; a cached return beyond it is not a result.
MAX_ABS_RETURN = 1000.0

#: Nominal throughput on the shared 2-core machine, measured (1 torch thread; env steps per
#: second of training, evaluation excluded), used only for the budget printed at start.
THROUGHPUT = {"ppo": 2800.0, "sac": 170.0}
#: Nominal cost of one evaluation episode (1000 steps, batched) [s].
EVAL_EPISODE_COST = 0.15


@dataclass(frozen=True)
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
                runs = (algo in methods) + sum(
                    len(method_budgets(self, task, m))
                    for m, (a, _) in SURROGATE_METHODS.items()
                    if a == algo and m in methods and m in TASK_METHODS[task]
                )
                total += runs * (self.timesteps[task][algo] / THROUGHPUT[algo] + n_eval)
            out[task] = total * len(self.seeds)
        return out


#: The full comparison: 5 seeds (IQM and intervals need them) and 20 checkpoints (the resolution of
#: the steps to 95 % is a twentieth of the budget). Budgets: balance PPO 200 k (the ceiling set for
#: the comparison; at 100 k it ended at 599 ± 401 over 2 seeds), SAC 30 k (it balanced at 7.5 k in
#: 15 k, see agents/rl/hyperparams.py); swing-up PPO 500 k (the ceiling) and SAC 200 k. Measured at
#: SAC 100 k (5 seeds, final returns 807, 778, 588, 697, 767) the returns were still rising on four
#: seeds (mean of the last five checkpoints above the five before by 109-194; seed 2 by 9) and two
#: seeds had not swung up; at 20 k no agent caught the rod. At 200 k every seed swings up and holds
#: (finals 801, 781, 798, 814, 805) and has levelled off (the best return of the last quarter is
#: within -7 to +4 of the best before it). Every RL unit saves a training checkpoint at each
#: evaluation (``<out>/checkpoints``); an interrupted one goes on from it.
FULL = Budget(
    seeds=(0, 1, 2, 3, 4),
    timesteps={
        "balance": {"ppo": 200_000, "sac": 30_000},
        "swingup": {"ppo": 500_000, "sac": 200_000},
    },
    n_real={"balance": (1000, 5000), "swingup": (4000, 20000)},
    eval_points=20,
)
QUICK = Budget(
    seeds=(0,),
    timesteps={"balance": {"ppo": 2048, "sac": 1000}, "swingup": {"ppo": 4096, "sac": 1000}},
    n_real={"balance": (1000,), "swingup": (1000,)},
    eval_points=2,
    eval_episodes=2,
    sweep_kw={"p": (2,), "q": (1.0,)},
)


@dataclass(frozen=True)
class UnitKey:
    """One unit of the job: ``kind`` is the :class:`~koopman_pendulum.rl.units.Runner` method
    that runs it (``"rl"`` or ``"classical"``); ``seed`` is None for seedless methods and
    ``n_real`` for methods without a model."""

    kind: str
    task: str
    method: str
    seed: int | None
    n_real: int | None


def planned_units(budget: Budget, tasks: Iterable[str], methods: Iterable[str]) -> list[UnitKey]:
    """The job's units in its order (task, then method in table order, seed, N)."""
    methods = tuple(methods)
    keys = []
    for task in tasks:
        for method in TASK_METHODS[task]:
            if method not in methods:
                continue
            if method in SEEDLESS_METHODS:
                keys.append(UnitKey("classical", task, method, None, None))
                continue
            for seed in budget.seeds:
                if method in ALGORITHMS:
                    keys.append(UnitKey("rl", task, method, seed, None))
                    continue
                kind = "rl" if method in SURROGATE_METHODS else "classical"
                keys += [
                    UnitKey(kind, task, method, seed, n)
                    for n in method_budgets(budget, task, method)
                ]
    return keys


def method_budgets(budget: Budget, task: str, method: str) -> tuple[int, ...]:
    """The data budgets N a Koopman method runs at: every N of the task, except for the agents
    on the learned swing-up's model, at the smallest only. The learned swing-up stops at its
    first success (2458-2959 real steps on seeds 0-4), so a larger N gives the same model and
    the same training runs again (measured here: 5 x 24 min of SAC, 5 x 7 min of PPO, one core)."""
    ns = budget.n_real[task]
    return ns[:1] if method in SWING_METHODS else ns


def budget_for(args: argparse.Namespace) -> Budget:
    """:data:`QUICK` or :data:`FULL` with the command-line overrides applied."""
    base = QUICK if args.quick else FULL
    if not (math.isfinite(args.steps_scale) and args.steps_scale > 0):
        raise ValueError(f"--steps-scale must be a finite number > 0, got {args.steps_scale}")
    changes: dict[str, Any] = {
        "timesteps": {
            t: {a: max(256, round(n * args.steps_scale)) for a, n in d.items()}
            for t, d in base.timesteps.items()
        }
    }
    if args.seeds:
        changes["seeds"] = tuple(args.seeds)
    if args.n_real:
        changes["n_real"] = {t: tuple(args.n_real) for t in TASKS}
    # ``is not None``: an explicit value is never replaced by the default (0 is refused above, by
    # the option types, rather than silently becoming the default).
    for name in ("eval_episodes", "eval_points"):
        value = getattr(args, name)
        if value is not None:
            if int(value) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
            changes[name] = int(value)
    return replace(base, **changes)
