r"""Real-env evaluation for the RL comparison, and the Koopman route's data budget.

Every agent (SB3 :class:`agents.rl.RLAgent`, :class:`agents.lqr.LinearizedLQR`,
:class:`agents.lqr.KoopmanLQR`, :class:`agents.swingup.EnergySwingUp`) is judged the same way:
:func:`evaluate_agent` runs :func:`stable_baselines3.common.evaluation.evaluate_policy` on the
*real* env (a ``DummyVecEnv`` of ``Monitor``-wrapped registered envs, one episode per copy, seeded
so that every method sees the same start states), optionally seen through ``EncoderNoise`` +
``KalmanVelocityEstimator`` (``stress=True``).

Success (from the true state ``info["state"]``)
    ``balance``: the episode reaches the time limit (10 s) without termination (the rod stays
    within the angle band, the cart on the track). ``swingup``: no termination (track), and over
    the last :data:`SETTLE_STEPS` steps (1 s) the rod stays within :data:`SWINGUP_SETTLE_ANGLE`
    of upright. The band is wider than the 0.1 rad of :mod:`agents.evaluation` because a swing-up
    counts as caught and held, not as a precision balance; the returns carry the precision.

:class:`RealEnvEvalCallback` evaluates at checkpoints while an agent trains (in either env) and
records ``(training steps, real steps, return, success rate)``: for training on the real env the
real steps are the training steps; for training on the surrogate they are the constant cost of the
model's data.

Koopman route
    :func:`collect_model_data` spends exactly (up to a rollout's minimum length) ``n_real_steps``
    real env steps on excitation data, :func:`fit_koopman_model` selects a model with
    :func:`koopman_models.basis_sweep.sweep` on a validation split of those data, and
    :func:`open_loop_error` measures how well the model predicts the *real* closed loop of a
    policy, to explain a surrogate-trained agent's failure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.hyperparams import check_task

__all__ = [
    "CONTROL_SWEEP",
    "SETTLE_STEPS",
    "SWINGUP_SETTLE_ANGLE",
    "VALIDATION_WINDOW",
    "EvaluationResult",
    "ModelData",
    "RealEnvEvalCallback",
    "collect_model_data",
    "evaluate_agent",
    "fit_koopman_model",
    "make_eval_env",
    "open_loop_error",
]

#: Steps (1 s at dt = 0.01 s) at the end of a swing-up episode that must be upright for success.
SETTLE_STEPS = 100
#: Angle band [rad] around upright for the swing-up success.
SWINGUP_SETTLE_ANGLE = 0.2

#: Sweep settings for control models (as ``scripts/design_lqr.py`` selects its models). The
#: upright is open-loop unstable (λ ≈ 1.055 per step), so the sweep's default stability filter
#: (spectral radius ≤ 1.001, 10× extended rollouts) would reject every faithful model of it:
#: radii up to 1.2 are accepted and the rollout test covers the validation horizon only. Trig
#: embedding of θ, one family (a p-q set spans the same functions in every family; they differ in
#: conditioning only).
CONTROL_SWEEP: dict[str, Any] = {
    "families": ("legendre",),
    "p": (2, 3),
    "q": (1.0, 1.3),
    "trig": (2,),
    "radius_tol": 0.2,
    "long_horizon": 1,
    "divergence_factor": 10.0,
}
#: Validation rollouts are cut into windows of this many steps (0.25 s) for the selection: whole
#: open-loop rollouts of an unstable plant measure only the growth of the unstable mode, while a
#: feedback policy needs the short-horizon prediction.
VALIDATION_WINDOW = 25


def _wrapped(a: np.ndarray) -> np.ndarray:
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def make_eval_env(task: str, n_envs: int, seed: int, *, stress: bool = False) -> Any:
    """``DummyVecEnv`` of ``n_envs`` real envs of ``task`` (``Monitor`` outermost), seeded.

    With ``stress=True`` each env is ``KalmanVelocityEstimator(EncoderNoise(env))`` (defaults of
    the wrappers): the agent sees estimated states, ``info["state"]`` stays the true one.
    """
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import pendulum_env
    from agents.rl import real_env_id

    env_id = real_env_id(task)

    def factory() -> gym.Env:
        env = gym.make(env_id)
        if stress:
            env = pendulum_env.KalmanVelocityEstimator(pendulum_env.EncoderNoise(env))
        return Monitor(env)

    venv = DummyVecEnv([factory for _ in range(int(n_envs))])
    venv.seed(int(seed))
    return venv


@dataclass
class EvaluationResult:
    """Outcome of :func:`evaluate_agent` (per-episode lists and their summary)."""

    returns: list[float]
    lengths: list[int]
    successes: list[bool]
    wall_time: float
    terminations: list[str] = field(default_factory=list)

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes))

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "success_rate": self.success_rate,
            "returns": [float(r) for r in self.returns],
            "lengths": [int(n) for n in self.lengths],
            "successes": [bool(s) for s in self.successes],
            "terminations": list(self.terminations),
            "wall_time": self.wall_time,
        }


class _SuccessTracker:
    """``evaluate_policy`` callback: per env, the run of upright steps and the episode outcome."""

    def __init__(self, task: str, n_envs: int) -> None:
        self.task = task
        self.run = np.zeros(n_envs, dtype=int)
        self.successes: list[bool] = []
        self.terminations: list[str] = []

    def __call__(self, local: dict[str, Any], _globals: dict[str, Any]) -> None:
        i, info = local["i"], local["info"]
        state = np.asarray(info.get("state", np.full(4, np.nan)), dtype=float)
        upright = (
            bool(np.isfinite(state).all()) and abs(float(_wrapped(state[2]))) < SWINGUP_SETTLE_ANGLE
        )
        self.run[i] = self.run[i] + 1 if upright else 0
        if local["done"]:
            # Monitor reports the episode; terminated = done without the time-limit flag.
            terminated = not info.get("TimeLimit.truncated", False)
            ok = not terminated
            if self.task == "swingup":
                ok = ok and self.run[i] >= SETTLE_STEPS
            self.successes.append(bool(ok))
            self.terminations.append(str(info.get("termination", "")) if terminated else "")
            self.run[i] = 0


def evaluate_agent(
    policy: Any,
    task: str,
    n_episodes: int = 5,
    seed: int = 10_000,
    *,
    stress: bool = False,
    deterministic: bool = True,
) -> EvaluationResult:
    """Evaluate any agent with an SB3-style ``predict`` on the real env of ``task``.

    Parameters
    ----------
    policy : object
        Anything with ``predict(obs (N, 4), state, episode_start, deterministic)``.
    task : {"balance", "swingup"}
    n_episodes : int
        Episodes, run side by side (one per env copy).
    seed : int
        Seed of the copies (``seed + i``): the same seed gives every method the same starts.
    stress : bool
        Observe through encoder noise and the Kalman velocity estimator.
    deterministic : bool
        Passed to ``predict``.

    Returns
    -------
    EvaluationResult
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    check_task(task)
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    t0 = time.perf_counter()
    env = make_eval_env(task, int(n_episodes), seed, stress=stress)
    tracker = _SuccessTracker(task, int(n_episodes))
    returns, lengths = evaluate_policy(
        policy,
        env,
        n_eval_episodes=int(n_episodes),
        deterministic=deterministic,
        return_episode_rewards=True,
        callback=tracker,
        warn=False,
    )
    env.close()
    return EvaluationResult(
        returns=[float(r) for r in returns],
        lengths=[int(n) for n in lengths],
        successes=tracker.successes,
        wall_time=time.perf_counter() - t0,
        terminations=tracker.terminations,
    )


def _callback_base() -> type:
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class RealEnvEvalCallback(_callback_base()):  # type: ignore[misc]
    """SB3 callback: evaluate the agent on the real env every ``eval_freq`` training steps.

    Parameters
    ----------
    agent : RLAgent
        The agent being trained (its ``predict`` maps raw states, so the real env is used as is).
    task : {"balance", "swingup"}
    eval_freq : int
        Training steps (all env copies together) between evaluations; one also runs before the
        first step and one at the end.
    n_episodes, seed : int
        As in :func:`evaluate_agent` (the same seed at every checkpoint).
    real_steps : callable, optional
        Training steps -> real env steps used so far; default identity (training on the real env).
        For a surrogate, ``lambda t: n_data`` (the data's cost).
    stress : bool
        Also evaluate through encoder noise + Kalman filter at each checkpoint.

    Attributes
    ----------
    records : list of dict
        ``{"train_steps", "real_steps", "mean_return", "std_return", "success_rate",
        "train_episode_return", "wall_time"}`` (+ ``stress_mean_return``,
        ``stress_success_rate``); ``train_episode_return`` is the mean return of the last training
        episodes in the env trained in (the surrogate's own view of the agent).
    """

    def __init__(
        self,
        agent: Any,
        task: str,
        eval_freq: int,
        n_episodes: int = 5,
        seed: int = 10_000,
        real_steps: Callable[[int], int] | None = None,
        stress: bool = False,
    ) -> None:
        super().__init__(verbose=0)
        if isinstance(eval_freq, bool) or int(eval_freq) != eval_freq or eval_freq < 1:
            raise ValueError(f"eval_freq must be an integer >= 1, got {eval_freq!r}")
        self.agent = agent
        self.task = check_task(task)
        self.eval_freq = int(eval_freq)
        self.n_episodes = int(n_episodes)
        self.seed = int(seed)
        self.real_steps = real_steps or (lambda t: int(t))
        self.stress = bool(stress)
        self.records: list[dict[str, Any]] = []
        self._next = 0
        self._t0 = time.perf_counter()
        self._eval_time = 0.0

    def _evaluate(self) -> None:
        t = int(self.num_timesteps)
        if self.records and self.records[-1]["train_steps"] == t:
            return
        t_eval = time.perf_counter()
        res = evaluate_agent(self.agent, self.task, self.n_episodes, self.seed)
        rec = {
            "train_steps": t,
            "real_steps": int(self.real_steps(t)),
            "mean_return": res.mean_return,
            "std_return": res.std_return,
            "success_rate": res.success_rate,
            "train_episode_return": self._train_return(),
            "wall_time": time.perf_counter() - self._t0,
        }
        if self.stress:
            st = evaluate_agent(self.agent, self.task, self.n_episodes, self.seed, stress=True)
            rec["stress_mean_return"] = st.mean_return
            rec["stress_success_rate"] = st.success_rate
        self.records.append(rec)
        self._eval_time += time.perf_counter() - t_eval

    def _train_return(self) -> float:
        """Mean return of the last (≤ 100) training episodes in the training env (NaN if none)."""
        buf = getattr(self.model, "ep_info_buffer", None) or []
        return float(np.mean([ep["r"] for ep in buf])) if len(buf) else math.nan

    @property
    def eval_time(self) -> float:
        """Wall seconds spent evaluating (to subtract from the training time)."""
        return self._eval_time

    def _on_training_start(self) -> None:
        self._evaluate()  # the untrained (or resumed) policy: the curve's first point
        self._next = int(self.num_timesteps) + self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
            self._next += self.eval_freq
        return True

    def _on_training_end(self) -> None:
        self._evaluate()


# ------------------------------------------------------------------------------------------------
# the Koopman route: data, model, open-loop check
# ------------------------------------------------------------------------------------------------


@dataclass
class ModelData:
    """Excitation data for a model, with their cost in real env steps.

    Attributes
    ----------
    train, validation : list of (states (T+1, 4), inputs (T, 1), dt)
    real_steps : int
        Env steps spent (transitions of every rollout, validation included, plus, for rollouts
        from hanging, an upper bound of the draws the data collector rejected for leaving the
        track).
    sources : dict of str to int
        Real steps per kind of rollout (``"upright"``, ``"hanging"``, ``"rejected"``).
    """

    train: list[tuple[np.ndarray, np.ndarray, float]]
    validation: list[tuple[np.ndarray, np.ndarray, float]]
    real_steps: int
    sources: dict[str, int]


def _upright_rollouts(n_steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Rollouts around the upright (:mod:`pendulum_env.control_data`) totalling ``n_steps``."""
    from pendulum_env.control_data import collect_upright_rollouts

    out: list[tuple[np.ndarray, np.ndarray, float]] = []
    total, chunk = 0, 0
    while total < n_steps:
        batch = collect_upright_rollouts(
            n_rollouts=20, seed=int(seed) * 1000 + chunk, excitation="mixed"
        )
        chunk += 1
        for states, inputs, dt in batch:
            left = n_steps - total
            if left < 10:  # a shorter rollout carries almost nothing; stop below the budget
                return out
            take = min(len(inputs), left)
            out.append((states[: take + 1], inputs[:take], dt))
            total += take
        if chunk > 10_000:
            raise RuntimeError("could not collect the requested upright data")
    return out


def _split(rollouts: list[Any], fraction: float = 0.2) -> tuple[list[Any], list[Any]]:
    """Last ``fraction`` of the rollouts for validation, in :data:`VALIDATION_WINDOW` windows."""
    n_val = max(1, round(fraction * len(rollouts)))
    if len(rollouts) - n_val < 1:
        raise ValueError(
            f"need at least 2 rollouts for a train/validation split, got {len(rollouts)}"
        )
    w = VALIDATION_WINDOW
    windows = []
    for states, inputs, dt in rollouts[-n_val:]:
        starts = range(0, max(len(inputs) - w, 0) + 1, w)
        windows.extend((states[a : a + w + 1], inputs[a : a + w], dt) for a in starts)
    return rollouts[:-n_val], windows


def collect_model_data(task: str, n_real_steps: int, seed: int) -> ModelData:
    """Spend about ``n_real_steps`` real env steps on data for a control model of ``task``.

    ``balance``: short rollouts from a box around the upright under random / sinusoidal
    excitation (:func:`pendulum_env.control_data.collect_upright_rollouts`, its defaults; every
    other rollout of each kind), cut to the budget. ``swingup``: half of the budget on the paper's
    excitation from hanging at rest (:func:`pendulum_env.datasets.collect_excitation_rollouts`,
    2.45 s rollouts), half on rollouts around the upright, since the swing-up task goes from one to
    the other. 20 % of the rollouts of each kind are the validation split (they cost real steps
    too, and are counted); they are cut into windows of :data:`VALIDATION_WINDOW` steps.

    Raises
    ------
    ValueError
        Unknown task, or a budget below 100 steps (too few for a train/validation split).
    """
    check_task(task)
    if isinstance(n_real_steps, bool) or int(n_real_steps) != n_real_steps or n_real_steps < 100:
        raise ValueError(f"n_real_steps must be an integer >= 100, got {n_real_steps!r}")
    n = int(n_real_steps)
    if task == "balance":
        up = _upright_rollouts(n, seed)
        tr, va = _split(up)
        steps = sum(len(r[1]) for r in up)
        return ModelData(tr, va, steps, {"upright": steps})
    from pendulum_env.datasets import collect_excitation_rollouts

    n_samples = 245
    n_hang = max(2, round(0.5 * n / n_samples))
    hang = collect_excitation_rollouts(n_hang, n_samples, seed=int(seed))
    hang_t = [r.as_tuple() for r in hang]
    rejected = int(sum(r.rejected for r in hang)) * n_samples  # upper bound of their cost
    hang_steps = sum(len(r[1]) for r in hang_t)
    up = _upright_rollouts(max(100, n - hang_steps), seed)
    up_steps = sum(len(r[1]) for r in up)
    htr, hva = _split(hang_t)
    utr, uva = _split(up)
    return ModelData(
        htr + utr,
        hva + uva,
        hang_steps + up_steps + rejected,
        {"hanging": hang_steps, "upright": up_steps, "rejected": rejected},
    )


def fit_koopman_model(
    data: ModelData, sweep_kw: Mapping[str, Any] | None = None
) -> tuple[Any, dict[str, Any]]:
    """Select a model on ``data`` with :func:`koopman_models.basis_sweep.sweep`.

    Parameters
    ----------
    data : ModelData
    sweep_kw : dict, optional
        Overrides of :data:`CONTROL_SWEEP` (e.g. a smaller grid).

    Returns
    -------
    model : PQEDMD
    info : dict
        The winner's table row (basis, validation ε and ε_M, spectral radius) and the sweep time.

    Raises
    ------
    ValueError
        When no candidate passes the sweep's stability filter (the message has every status).
    """
    from koopman_models.basis_sweep import sweep

    kw = {**CONTROL_SWEEP, **dict(sweep_kw or {})}
    kw["trig"] = list(kw["trig"]) if kw.get("trig") is not None else None
    res = sweep(data.train, data.validation, progress=False, **kw)
    if res.best is None:
        statuses = [(r["family"], r["p"], r["q"], r["status"], r.get("error")) for r in res.table]
        raise ValueError(f"no stable Koopman model on these data: {statuses}")
    row = res.best_row
    keys = (
        "family",
        "p",
        "q",
        "n_final",
        "val_mean_abs",
        "val_max_abs",
        "spectral_radius",
        "status",
    )
    info = {k: _plain(row.get(k)) for k in keys}
    info["sweep_time"] = float(res.elapsed)
    info["n_fits"] = int(res.n_fits)
    return res.best, info


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    return value if value is None or isinstance(value, str) else str(value)


def open_loop_error(
    model: Any, policy: Any, task: str, seed: int = 10_000, horizons: Sequence[int] = (50, 100, 200)
) -> dict[str, Any]:
    """How well ``model`` predicts the real closed loop of ``policy``.

    One real episode of ``task`` (start seed ``seed``, as the first episode of
    :func:`evaluate_agent`) is run with ``policy``; the model is then rolled out open loop from
    its first state with the recorded commands, ``x̂ = model.predict(s₀, u)``. Per horizon ``H``
    (0.5, 1, 2 s): ``mean |s − x̂|`` over the first ``H`` steps and the four states, with the angle
    compared modulo 2π (``inf`` when the rollout diverged; shorter episodes use what exists).

    Returns
    -------
    dict
        ``{"H<k>": error, ..., "per_state_H100": [4 errors], "episode_length": T}``.
    """
    import gymnasium as gym

    from agents.rl import real_env_id

    env = gym.make(real_env_id(task))
    obs, info = env.reset(seed=int(seed))
    states, actions = [np.asarray(info["state"], dtype=float)], []
    state, start = None, np.ones(1, dtype=bool)
    for _ in range(max(horizons)):
        a, state = policy.predict(obs[None], state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        u = np.asarray(a, dtype=float).reshape(-1)[:1]
        obs, _, terminated, truncated, info = env.step(u.astype(np.float32))
        actions.append(float(np.clip(u[0], -1.0, 1.0)))
        states.append(np.asarray(info["state"], dtype=float))
        if terminated or truncated:
            break
    env.close()
    s = np.asarray(states)
    with np.errstate(all="ignore"):
        pred = np.asarray(model.predict(s[0], np.asarray(actions)[:, None]), dtype=float)
        diff = np.abs(pred - s)
        diff[:, 2] = np.abs(_wrapped(pred[:, 2] - s[:, 2]))
    out: dict[str, Any] = {"episode_length": len(actions)}
    for h in horizons:
        d = diff[1 : h + 1]
        out[f"H{h}"] = float(d.mean()) if np.isfinite(d).all() else math.inf
    d100 = diff[1:101]
    out["per_state_H100"] = [float(v) if np.isfinite(v) else math.inf for v in d100.mean(axis=0)]
    return out
