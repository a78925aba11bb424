"""The units of work of the RL comparison, each cached as one JSON file in ``units/``.

A unit is one (task, method, seed, N): an RL training run, a classical controller's evaluation,
or either on the Koopman model of budget N (fitted once per (task, seed, N), cached in
``models/``). A rerun with the same signature reads the cached unit instead of recomputing it,
if it is valid (:mod:`koopman_pendulum.rl.cache`: schema, finite numbers in range, checksum);
invalid files are recomputed with a warning naming them, and units or models that hold an error
are never reused. Every file is written atomically, so Ctrl-C keeps the finished units. An RL
unit in progress saves a training checkpoint at each evaluation (``checkpoints/<unit>/``,
:mod:`agents.rl.checkpoint`); run again with the same signature it goes on from the last one
(``"resumed_at"`` in the unit), and the checkpoint is removed once the unit is stored.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from agents.rl.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    load_state,
    remove_checkpoints,
    save_checkpoint,
)
from koopman_pendulum.reporting import atomic_path, to_jsonable, write_json
from koopman_pendulum.rl.cache import (
    cached_unit,
    read_json,
    unit_name,
    warn,
    with_digest,
)
from koopman_pendulum.rl.config import (
    SURROGATE_DATA_MARGIN,
    SWING_METHODS,
    Budget,
    algorithm_and_mode,
)
from koopman_pendulum.terminal import show_progress

__all__ = ["Runner", "agent_overrides", "classical_policy", "model_stem", "unit_name"]

#: Keys and types of a model's metadata file ``models/<task>_seed<s>_N<n>.json``.
MODEL_INFO_KEYS: dict[str, type | tuple[type, ...]] = {
    "signature": dict,
    "real_steps": int,
    "val_mean_abs": (int, float),
}


class Runner:
    """Runs and caches the units of the experiment."""

    def __init__(self, args: argparse.Namespace, budget: Budget) -> None:
        self.args = args
        self.b = budget
        self.out: Path = args.out
        self.units = self.out / "units"
        self.models = self.out / "models"
        self.policies = self.out / "policies"
        #: training checkpoints of the RL units in progress (removed when a unit is finished)
        self.checkpoints = self.out / "checkpoints"
        for d in (self.units, self.models, self.policies):
            d.mkdir(parents=True, exist_ok=True)
        #: SB3's bar is rich's (stdout) around tqdm (stderr): drawn only when both are TTYs
        self.progress = show_progress(not args.no_progress, sys.stdout, sys.stderr)

    # -- cache ----------------------------------------------------------------------------------
    def cached(self, name: str, signature: dict[str, Any]) -> dict[str, Any] | None:
        """The valid cached unit ``name`` run with ``signature``, else ``None``.

        An invalid file gives a :class:`~koopman_pendulum.rl.cache.CacheWarning` naming it; a
        unit that holds an error is retried (a message says so); another signature is simply
        recomputed (the budget changed).
        """
        if self.args.force:
            return None
        path = self.units / f"{name}.json"
        state, unit, detail = cached_unit(path, name, to_jsonable(signature))
        if state == "damaged":
            warn(path, detail)
        elif state == "error":
            print(f"[retry] {name} (cached error: {detail[:120]})")
        return unit if state == "done" else None

    def store(self, name: str, unit: dict[str, Any]) -> dict[str, Any]:
        """Write ``units/<name>.json`` (with its checksum) and return the unit as written."""
        unit = with_digest(to_jsonable(unit))
        write_json(self.units / f"{name}.json", unit, indent=1)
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
    def model(
        self, task: str, seed: int, n_real: int, *, learned: bool = False
    ) -> tuple[Any, dict[str, Any]]:
        """The model of (task, seed, N), fitted once and cached in ``models/``: selected by a
        sweep on N real steps of excitation data, or (``learned``, swing-up) the final model of
        :func:`agents.learn_swingup` with at most N real steps (:func:`learned_swingup`)."""
        from agents.model_data import collect_model_data, fit_koopman_model

        if learned and task != "swingup":
            raise ValueError(f"the learned swing-up's model is a swing-up model, not {task!r}")
        stem = model_stem(self.models, task, seed, n_real, learned=learned)
        sig = self.model_signature(learned)
        cached = self.cached_model(stem, sig)
        if cached is not None:
            return cached
        t0 = time.perf_counter()
        if learned:  # its failure (no controller) raises, and is not cached
            model, info, _ = learned_swingup(seed, n_real)
            return self.save_model(stem, model, {"signature": sig, **info}, t0)
        data = collect_model_data(task, n_real, seed)
        info = {
            "signature": sig,
            "real_steps": data.real_steps,
            "sources": data.sources,
            "n_train_rollouts": len(data.train),
            "n_validation_windows": len(data.validation),
        }
        # A failed fit is not cached (the unit reports it; the next run tries again).
        model, row = fit_koopman_model(data, self.b.sweep_kw)
        info.update(row)
        return self.save_model(stem, model, info, t0)

    def model_signature(self, learned: bool) -> dict[str, Any]:
        """What a cached model must have been made with: the sweep's keywords, or its source."""
        source = {"source": "learn_swingup"} if learned else {"sweep_kw": self.b.sweep_kw}
        return to_jsonable(source)

    @staticmethod
    def save_model(
        stem: Path, model: Any, info: dict[str, Any], t0: float
    ) -> tuple[Any, dict[str, Any]]:
        """Write ``stem.npz`` and ``stem.json`` (``info`` with the time since ``t0``) atomically."""
        info = {**info, "fit_wall_time": time.perf_counter() - t0}
        with atomic_path(stem.with_suffix(".npz")) as tmp:
            model.save(tmp)
        write_json(stem.with_suffix(".json"), info, indent=1)
        return model, info

    def keep_learned_model(
        self, seed: int, n_real: int, model: Any, info: dict[str, Any], t0: float
    ) -> None:
        """Cache the learned swing-up's model as :meth:`model` (``learned=True``) would, unless a
        valid one is there (``--force``: rewritten): the swing methods then reuse it instead of
        running :func:`learned_swingup` again (deterministic, so it would give the same model)."""
        stem = model_stem(self.models, "swingup", seed, n_real, learned=True)
        sig = self.model_signature(learned=True)
        if self.cached_model(stem, sig) is not None:
            return
        self.save_model(stem, model, {"signature": sig, **info}, t0)

    def cached_model(self, stem: Path, sig: dict[str, Any]) -> tuple[Any, dict[str, Any]] | None:
        """``(model, info)`` from ``stem.npz`` / ``stem.json`` when both are valid for ``sig``;
        ``None`` (refit) without them or with ``--force``.

        A damaged metadata or model file gives a warning naming it (and ``None``: refit).
        """
        from koopman_models.io.loading import load_model

        meta, npz = stem.with_suffix(".json"), stem.with_suffix(".npz")
        if self.args.force or not meta.is_file():
            return None
        info, problem = read_json(meta)
        if problem is None:
            if not isinstance(info, dict):
                problem = "not model metadata"
            else:
                bad = [k for k, t in MODEL_INFO_KEYS.items() if not isinstance(info.get(k), t)]
                problem = f"not model metadata (bad or missing {', '.join(bad)})" if bad else None
        if problem:
            warn(meta, problem)
            return None
        if info["signature"] != sig or info.get("error"):
            return None
        try:
            model = load_model(npz)
        except (OSError, ValueError) as exc:
            warn(npz, f"cannot load the cached model ({exc})")
            return None
        if (model.n_states_, model.n_inputs_) != (4, 1):
            warn(npz, f"a model of {model.n_states_} states / {model.n_inputs_} inputs, not 4 / 1")
            return None
        return model, info

    # -- units ----------------------------------------------------------------------------------
    def rl_signature(self, task: str, method: str, n_real: int | None) -> dict[str, Any]:
        """What an RL unit's result depends on: a cached unit or checkpoint of another
        signature is not reused."""
        from agents.rl.hyperparams import get_hyperparams

        algo, mode = algorithm_and_mode(method)
        steps = self.b.timesteps[task][algo]
        sig = {
            "hyperparams": get_hyperparams(task, algo, **agent_overrides(algo, steps)),
            "timesteps": steps,
            "eval_points": self.b.eval_points,
            "eval_episodes": self.b.eval_episodes,
            "stress": bool(self.args.stress),
            "sweep_kw": self.b.sweep_kw if n_real is not None else None,
        }
        margin = getattr(self.args, "surrogate_data_margin", None)
        if margin is None and mode is not None:
            margin = SURROGATE_DATA_MARGIN[mode]
        if n_real is not None and margin not in (None, "off"):  # absent when off
            sig["surrogate_env"] = {"data_margin": float(margin)}
        return sig

    def classical_signature(self, n_real: int | None) -> dict[str, Any]:
        """What a classical (or MPC) unit's result depends on."""
        return {
            "eval_episodes": self.b.eval_episodes,
            "stress": bool(self.args.stress),
            "sweep_kw": self.b.sweep_kw if n_real is not None else None,
        }

    def rl(self, task: str, method: str, seed: int, n_real: int | None) -> dict[str, Any]:
        """PPO/SAC on the real env (``n_real`` None) or on the surrogate of budget ``n_real``."""
        from agents.rl.agent import make_agent, tensorboard_available
        from agents.rl.evaluation import RealEnvEvalCallback

        algo, mode = algorithm_and_mode(method)
        name = unit_name(task, method, seed, n_real)
        steps = self.b.timesteps[task][algo]
        overrides = agent_overrides(algo, steps)
        sig = self.rl_signature(task, method, n_real)
        surrogate_kwargs = dict(sig["surrogate_env"]) if "surrogate_env" in sig else None
        what = f": {steps} {'surrogate' if n_real else 'real'} training steps"
        unit, done = self.begin(name, sig, (task, method, seed, n_real), what)
        if done:
            return unit
        t0 = time.perf_counter()
        model = None
        if n_real is not None:
            try:
                model, info = self.model(task, seed, n_real, learned=method in SWING_METHODS)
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
            surrogate_kwargs=surrogate_kwargs,
            tensorboard_log=tb,
            **overrides,
        )
        real_cost = None if model is None else int(unit["model"]["real_steps"])
        ckpt_root = self.checkpoints / name
        resumed = self.resume(agent, ckpt_root, sig)
        before = resumed.get("wall_time", 0.0) if resumed else 0.0  # earlier segments' time
        resumed_at = [*resumed["resumed_at"], agent.num_timesteps] if resumed else []

        def checkpoint(cb: Any) -> None:
            state = {"signature": to_jsonable(sig), "records": cb.records}
            state.update(eval_time=cb.eval_time, resumed_at=resumed_at)
            state["wall_time"] = before + time.perf_counter() - t0
            save_checkpoint(agent, ckpt_root, to_jsonable(state))

        callback = RealEnvEvalCallback(
            agent,
            task,
            eval_freq=max(1, steps // self.b.eval_points),
            n_episodes=self.b.eval_episodes,
            seed=self.b.eval_seed,
            real_steps=None if real_cost is None else (lambda t: real_cost),
            on_checkpoint=checkpoint,
        )
        if resumed:
            callback.restore(resumed["records"], resumed["eval_time"])
        agent.learn(
            steps - agent.num_timesteps,
            callback=callback,
            progress_bar=self.progress,
            tb_log_name=name,
        )
        train_time = before + time.perf_counter() - t0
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
        if resumed_at:
            unit["resumed_at"] = resumed_at
        self.extra_evaluations(unit, agent, task, model)
        print(
            f"  final real-env return {final['mean_return']:.1f} ± {final['std_return']:.1f} "
            f"(std across {self.b.eval_episodes} episodes), "
            f"success {final['success_rate']:.0%}, {unit['real_steps']} real steps, "
            f"{train_time:.0f} s"
        )
        unit = self.store(name, unit)
        remove_checkpoints(ckpt_root)
        return unit

    def resume(self, agent: Any, root: Path, sig: dict[str, Any]) -> dict[str, Any] | None:
        """The state of an interrupted run of this unit restored into ``agent`` (its payload:
        ``records``, ``eval_time``, ``wall_time``, ``resumed_at``), or ``None`` to start afresh.

        A checkpoint of another signature (the budget changed), one that cannot be loaded
        (with a warning naming it) and any with ``--force`` are removed.
        """
        folder = latest_checkpoint(root)
        if folder is None:
            return None
        state = None
        if not self.args.force:
            try:
                state = load_state(folder)
                if state.get("signature") != to_jsonable(sig):
                    state = None
                else:
                    load_checkpoint(agent, folder)
            except (OSError, ValueError) as exc:
                warn(folder, f"cannot resume from this checkpoint ({exc}); starting afresh")
                state = None
        if state is None:
            remove_checkpoints(root)
            return None
        print(f"  [resume] from step {agent.num_timesteps} ({len(state['records'])} checkpoints)")
        return state

    def extra_evaluations(self, unit: dict[str, Any], policy: Any, task: str, model: Any) -> None:
        """Add to ``unit`` the open-loop error of ``model`` under ``policy`` (when there is a
        model) and the stress evaluation (with ``--stress``)."""
        from agents.model_data import open_loop_error
        from agents.rl.evaluation import evaluate_agent

        if model is not None:
            unit["open_loop"] = open_loop_error(model, policy, task, seed=self.b.eval_seed)
        if self.args.stress:
            unit["stress"] = evaluate_agent(
                policy, task, self.b.eval_episodes, self.b.eval_seed, stress=True
            ).to_dict()

    def classical(
        self, task: str, method: str, seed: int | None, n_real: int | None
    ) -> dict[str, Any]:
        """LQR / energy swing-up (no data) or Koopman LQR on the model of (seed, N)."""
        from agents.rl.evaluation import evaluate_agent

        name = unit_name(task, method, seed, n_real)
        sig = self.classical_signature(n_real)
        unit, done = self.begin(name, sig, (task, method, seed, n_real))
        if done:
            return unit
        t0 = time.perf_counter()
        model = None
        try:
            if method == "koopman_mpc" and task == "swingup":
                model, info, policy = learned_swingup(seed, n_real)
                unit["model"] = info
                self.keep_learned_model(seed, n_real, model, info, t0)
            else:
                if n_real is not None:
                    model, info = self.model(task, seed, n_real)
                    unit["model"] = info
                policy = classical_policy(method, model)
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
        self.extra_evaluations(unit, policy, task, model)
        print(
            f"  return {res.mean_return:.1f} ± {res.std_return:.1f} (std across "
            f"{self.b.eval_episodes} episodes), success {res.success_rate:.0%}"
        )
        return self.store(name, unit)


def model_stem(folder: Path, task: str, seed: int, n_real: int, *, learned: bool = False) -> Path:
    """``<folder>/<task>_seed<s>_N<n>`` (``_learned`` for the learned swing-up's model): the
    model files ``.npz`` and ``.json`` of :meth:`Runner.model`."""
    return Path(folder) / f"{task}_seed{seed}_N{n_real}{'_learned' if learned else ''}"


def agent_overrides(algo: str, steps: int) -> dict[str, Any]:
    """Hyperparameters that depend on the budget: SAC starts learning after at most a quarter of
    it (keeps some learning in tiny budgets)."""
    return {"learning_starts": min(1000, steps // 4)} if algo == "sac" else {}


def learned_swingup(seed: int, max_real_steps: int) -> tuple[Any, dict[str, Any], Any]:
    """``(model, info, controller)`` of :func:`agents.learn_swingup` on the real swing-up env.

    ``info["real_steps"]`` counts every env step of the learning loop (excitation included), the
    data budget of the unit; the controller is then judged like every other method.
    """
    import gymnasium as gym

    import pendulum_env  # noqa: F401 (registers the ids)
    from agents.swingup_learning import learn_swingup

    env = gym.make("pendulum_env/CartPendulumSwingUp-v0")
    try:
        result = learn_swingup(env, max_real_steps=int(max_real_steps), seed=int(seed))
    finally:
        env.close()
    if result.controller is None:
        raise ValueError(f"learn_swingup produced no controller within {max_real_steps} steps")
    last = result.history[-1] if result.history else {}
    selected = last.get("model") or {}
    info = {
        "real_steps": int(result.real_steps),
        "success_while_learning": bool(result.success),
        "iterations": len(result.history),
        "family": selected.get("family"),
        "p": selected.get("p"),
        "q": selected.get("q"),
        "n_final": None if result.model is None else int(result.model.n_observables_),
        "val_mean_abs": last.get("val_error"),
    }
    return result.model, info, result.controller


def classical_policy(method: str, model: Any) -> Any:
    """The controller of a classical method (``model``: the Koopman model, if any)."""
    from agents.constrained_mpc import ConstrainedKoopmanMPC
    from agents.lqr import KoopmanLQR, LinearizedLQR
    from agents.swingup import EnergySwingUp
    from pendulum_env.constants import TRACK_LIMIT

    if method == "lqr":
        return LinearizedLQR()
    if method == "koopman_lqr":
        return KoopmanLQR(model)
    if method == "energy_swingup":
        return EnergySwingUp()
    if method == "energy_koopman_lqr":
        return EnergySwingUp(balance=KoopmanLQR(model))
    if method == "koopman_mpc":  # balance: the constrained MPC on the model of budget N
        return ConstrainedKoopmanMPC(model, track_limit=TRACK_LIMIT)
    raise ValueError(f"unknown classical method {method!r}")
