r"""Real-env evaluation for the RL comparison: the env path of the closed-loop evaluation.

Every agent (SB3 :class:`agents.rl.agent.RLAgent`, :class:`agents.lqr.LinearizedLQR`,
:class:`agents.lqr.KoopmanLQR`, :class:`agents.swingup.EnergySwingUp`: any
:class:`agents.policy.Policy`) is judged the same way: :func:`evaluate_agent` runs
:func:`stable_baselines3.common.evaluation.evaluate_policy` on the *real* env (a ``DummyVecEnv``
of ``Monitor``-wrapped registered envs, one episode per copy, seeded so that every method sees the
same start states), optionally seen through ``EncoderNoise`` + ``KalmanVelocityEstimator``
(``stress=True``). The plant path of the same evaluation, batched over starts, is
:func:`agents.evaluation.simulate`.

Success (from the true state ``info["state"]``)
    A :class:`agents.success.SuccessCriterion` judges each episode, and an env's termination is a
    failure too. Defaults per task (:data:`agents.success.TASK_CRITERIA`): ``balance``,
    :data:`agents.success.BALANCE_HELD` (the episode reaches the time limit, 10 s, within the
    balance env's 0.5 rad band and the track); ``swingup``, :data:`agents.success.SWINGUP_CAUGHT`
    (on the track, and within 0.2 rad of upright over the last 1 s).

:class:`RealEnvEvalCallback` evaluates at checkpoints while an agent trains (in either env) and
records ``(training steps, real steps, return, success rate)``: for training on the real env the
real steps are the training steps; for training on the surrogate they are the constant cost of the
model's data.

The Koopman route (data budget, model selection, open-loop check) is :mod:`agents.model_data`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.policy import Policy
from agents.rl.hyperparams import check_task
from agents.success import SWINGUP_CAUGHT, TASK_CRITERIA, SuccessCriterion
from pendulum_env.dynamics import wrap_angle

__all__ = [
    "UPRIGHT_BAND",
    "EvaluationResult",
    "RealEnvEvalCallback",
    "evaluate_agent",
    "make_eval_env",
]


#: Half-width of the band around upright that :class:`EvaluationResult` counts time in [rad]
#: (the swing-up's success band).
UPRIGHT_BAND: float = SWINGUP_CAUGHT.settle_angle


def make_eval_env(
    task: str,
    n_envs: int,
    seed: int,
    *,
    stress: bool = False,
    surrogate_model: Any = None,
    surrogate_mode: str = "lifted",
    surrogate_kwargs: dict[str, Any] | None = None,
) -> Any:
    """``DummyVecEnv`` of ``n_envs`` real envs of ``task`` (``Monitor`` outermost), seeded.

    With ``stress=True`` each env is ``KalmanVelocityEstimator(EncoderNoise(env))`` (defaults of
    the wrappers): the agent sees estimated states, ``info["state"]`` stays the true one.
    With ``surrogate_model`` (a ``PQEDMD`` or a saved path) the envs are the Koopman surrogate
    of the task stepping that model as :func:`agents.rl.agent.make_train_env` builds it for training
    (``surrogate_mode`` "lifted" or "relift", further keywords ``surrogate_kwargs`` such as
    ``data_margin``): the same starts, reward and termination, on the model's state.
    """
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import pendulum_env
    from agents.rl.agent import env_spec

    env_id, kwargs = env_spec(task, surrogate_model, surrogate_mode, surrogate_kwargs)

    def factory() -> gym.Env:
        env = gym.make(env_id, **kwargs)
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
    #: Per episode, what a failure looks like: the smallest |wrap(θ)| reached [rad] (0 =
    #: upright), the fraction of steps within :data:`UPRIGHT_BAND` of upright, the largest |x| [m].
    closest_to_upright: list[float] = field(default_factory=list)
    upright_fraction: list[float] = field(default_factory=list)
    max_abs_x: list[float] = field(default_factory=list)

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
            "closest_to_upright": [float(v) for v in self.closest_to_upright],
            "upright_fraction": [float(v) for v in self.upright_fraction],
            "max_abs_x": [float(v) for v in self.max_abs_x],
            "wall_time": self.wall_time,
        }

    def failure_summary(self) -> dict[str, float]:
        """Means over the episodes: the fraction that ended at the track, the fraction of time
        within :data:`UPRIGHT_BAND` of upright, the closest approach to upright [rad]."""
        n = max(1, len(self.terminations))
        return {
            "track_terminations": sum(t == "track" for t in self.terminations) / n,
            "upright_fraction": _mean(self.upright_fraction),
            "closest_to_upright": _mean(self.closest_to_upright),
        }


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


class _EpisodeJudge:
    """``evaluate_policy`` callback: records each env's true states and judges every episode
    with a :class:`~agents.success.SuccessCriterion` when it ends (termination = failure)."""

    def __init__(self, criterion: SuccessCriterion, n_envs: int, dt: float) -> None:
        self.criterion = criterion
        self.dt = float(dt)
        self.episodes: list[list[Any]] = [[] for _ in range(n_envs)]
        self.successes: list[bool] = []
        self.terminations: list[str] = []
        self.closest: list[float] = []
        self.upright: list[float] = []
        self.max_abs_x: list[float] = []

    def __call__(self, local: dict[str, Any], _globals: dict[str, Any]) -> None:
        i, info = local["i"], local["info"]
        self.episodes[i].append(info.get("state", np.full(4, np.nan)))
        if local["done"]:
            # Monitor reports the episode; terminated = done without the time-limit flag.
            terminated = not info.get("TimeLimit.truncated", False)
            states = np.asarray(self.episodes[i], float)
            reason = self.criterion.episode_reason(states, self.dt)
            self.successes.append(not terminated and reason == "")
            self.terminations.append(str(info.get("termination", "")) if terminated else "")
            angle = np.abs(wrap_angle(states[:, 2]))
            self.closest.append(float(np.min(angle)))
            self.upright.append(float(np.mean(angle < UPRIGHT_BAND)))
            self.max_abs_x.append(float(np.max(np.abs(states[:, 0]))))
            self.episodes[i] = []


def evaluate_agent(
    policy: Policy,
    task: str,
    n_episodes: int = 5,
    seed: int = 10_000,
    *,
    stress: bool = False,
    deterministic: bool = True,
    criterion: SuccessCriterion | None = None,
    surrogate_model: Any = None,
    surrogate_mode: str = "lifted",
    surrogate_kwargs: dict[str, Any] | None = None,
) -> EvaluationResult:
    """Evaluate any :class:`~agents.policy.Policy` on the real env of ``task`` (or on its
    Koopman surrogate: ``surrogate_model``, ``surrogate_mode`` of :func:`make_eval_env`).

    Parameters
    ----------
    policy : Policy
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
    criterion : SuccessCriterion, optional
        Success rule (default :data:`agents.success.TASK_CRITERIA` of ``task``).
    surrogate_model, surrogate_mode, surrogate_kwargs : optional
        Evaluate on the Koopman surrogate stepping this model instead (:func:`make_eval_env`).

    Returns
    -------
    EvaluationResult
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    check_task(task)
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    t0 = time.perf_counter()
    env = make_eval_env(
        task,
        int(n_episodes),
        seed,
        stress=stress,
        surrogate_model=surrogate_model,
        surrogate_mode=surrogate_mode,
        surrogate_kwargs=surrogate_kwargs,
    )
    dt = float(env.envs[0].unwrapped.dt)
    tracker = _EpisodeJudge(criterion or TASK_CRITERIA[task], int(n_episodes), dt)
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
        closest_to_upright=tracker.closest,
        upright_fraction=tracker.upright,
        max_abs_x=tracker.max_abs_x,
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
    on_checkpoint : callable, optional
        Called with the callback after each evaluation during training (not the first, not the
        last), e.g. to save a training checkpoint (:func:`agents.rl.checkpoint.save_checkpoint`).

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
        agent: Policy,
        task: str,
        eval_freq: int,
        n_episodes: int = 5,
        seed: int = 10_000,
        real_steps: Callable[[int], int] | None = None,
        stress: bool = False,
        on_checkpoint: Callable[[RealEnvEvalCallback], None] | None = None,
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
        self.on_checkpoint = on_checkpoint
        self.records: list[dict[str, Any]] = []
        self._next = 0
        self._t0 = time.perf_counter()
        self._eval_time = 0.0
        self._restored = False

    def restore(self, records: list[dict[str, Any]], eval_time: float) -> None:
        """Go on from a resumed run's curve: its ``records`` (the last one at the resumed
        step, so it is not evaluated again) and ``eval_time``; ``wall_time`` goes on from the
        last record's."""
        self.records = [dict(r) for r in records]
        self._restored = True
        self._eval_time = float(eval_time)
        last = self.records[-1]["wall_time"] if self.records else 0.0
        self._t0 = time.perf_counter() - float(last)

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
            **res.failure_summary(),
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
        t = int(self.num_timesteps)
        # a restored run keeps the checkpoint grid of the run it continues (0, f, 2f, ...)
        self._next = (
            (t // self.eval_freq + 1) * self.eval_freq if self._restored else t + self.eval_freq
        )

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
            self._next += self.eval_freq
            if self.on_checkpoint is not None:
                self.on_checkpoint(self)
        return True

    def _on_training_end(self) -> None:
        self._evaluate()
