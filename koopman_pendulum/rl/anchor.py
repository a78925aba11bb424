"""Sanity anchor: the project's SB3 agents on MuJoCo ``InvertedPendulum-v5``.

Before PPO and SAC are compared on the cart-pendulum, they are shown to learn a standard task:
:func:`steps_to_threshold` builds the agent with :func:`agents.rl.agent.make_agent` and the
*balance*
hyperparameters of :mod:`agents.rl.hyperparams` (the project's cart-pole balance entry; only the env
is swapped, through ``make_agent``'s ``env_factory``), trains it on ``InvertedPendulum-v5``, and
evaluates the deterministic policy every ``eval_freq`` env steps on ``eval_episodes`` seeded
episodes (the same starts at every checkpoint). It stops at the first checkpoint whose mean
return reaches ``threshold`` (950 of a maximum 1000) and reports the env steps used.

The observation map of the balance hyperparameters (``features``) is not applied: MuJoCo's
observation is ``[x, θ, ẋ, θ̇]`` (θ stays within ±0.2 rad there), and the ``"wrapped"`` map would
wrap index 2, a velocity in this ordering. ``VecNormalize`` (PPO) is kept, and the evaluation env
uses the training statistics (frozen), as SB3's ``EvalCallback`` does.

Needs the ``bench`` extra (``gymnasium[mujoco]``).

Measured (``scripts/bench_rl_anchor.py``, seeds 0-4, evaluation every 1000 steps on 5 seeded
episodes, deterministic policy; env steps to a mean return ≥ 950; shared 2-core machine)::

    variant          seed 0  seed 1  seed 2  seed 3  seed 4  median  ≤ target
    sac (project)    15000   19000   12000   13000   16000   15000   5/5 (≤ 25 k)
    ppo (project)    37000   25000   37000   > 50 k  31000   37000   2/5 (≤ 35 k)
    ppo gamma=0.999  30000   29000   21000   26000   44000   29000   4/5
    ppo zoo          27000   13000   48000   16000   28000   27000   4/5

SAC passes as is. PPO with the balance entry misses the target (seed 3 peaks at 659 in 50 k
steps); its one departure from the zoo that matters is γ: 0.999 (the zoo's) passes with the
entry's 4 × 128 batches (~1100 steps/s), the zoo's 1 × 32 batches add little and run ~8× slower.
γ is per step, and the step differs: InvertedPendulum-v5 steps 0.04 s, our cart-pendulum 0.01 s,
so the anchor's γ = 0.999 is a 40 s horizon there (longer than the 1000-step episode), and the
balance entry's γ = 0.99 a 1 s horizon here. On our balance task γ = 0.999 did not help PPO
(seeds 0-2, 200 k steps, evaluation every 10 k on 5 episodes: first checkpoint at 1000 at 50 k,
60 k and 30 k steps, against 30 k, 40 k and 50 k with 0.99; both end at 1000), so the balance
entry stays; the anchor's PPO needs the zoo's γ for its env (``--variant gamma``), and the
agents' code learns the standard task with it.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

__all__ = [
    "ANCHOR_ENV_ID",
    "DEFAULT_MAX_STEPS",
    "THRESHOLD",
    "VARIANTS",
    "make_anchor_env",
    "steps_to_threshold",
]

ANCHOR_ENV_ID = "InvertedPendulum-v5"
#: Evaluation return that counts as solved (the env's maximum is 1000).
THRESHOLD = 950.0
#: Default training cap per algorithm [env steps], above the anchor's targets (a return of 950
#: within SAC 25 k, PPO 35 k steps).
DEFAULT_MAX_STEPS: dict[str, int] = {"sac": 30_000, "ppo": 50_000}
#: Hyperparameter variants, as overrides of the balance entry per algorithm. ``"project"``: the
#: balance entry as is. ``"zoo"``: PPO with rl-zoo3's ``InvertedPendulum-v3`` values where the
#: balance entry departs from them (1 env × 32 steps per update instead of 4 × 128, γ = 0.999
#: instead of 0.99; ``ent_coef`` and ``vf_coef`` unrounded); SAC's balance entry is already the
#: zoo's (a PyBullet cart-pole entry; the zoo has no SAC entry for InvertedPendulum).
#: ``"gamma"``: only the zoo's γ = 0.999 (the balance entry's 4 × 128 batches kept), to tell
#: which of the two changes matters.
VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "project": {"ppo": {}, "sac": {}},
    "zoo": {
        "ppo": {
            "n_envs": 1,
            "n_steps": 32,
            "gamma": 0.999,
            "ent_coef": 1.37976e-07,
            "vf_coef": 0.19816,
        },
        "sac": {},
    },
    "gamma": {"ppo": {"gamma": 0.999}, "sac": {}},
}


def make_anchor_env(
    task: str = "balance",
    *,
    n_envs: int = 1,
    normalize: dict[str, Any] | None = None,
    seed: int | None = None,
    surrogate_model: Any = None,
    **ignored: Any,
) -> Any:
    """``env_factory`` for :func:`agents.rl.agent.make_agent`: ``DummyVecEnv`` of
    ``Monitor``-wrapped
    ``InvertedPendulum-v5`` copies (seeded ``seed, seed + 1, …``), in ``VecNormalize`` if asked.

    ``task``, ``features`` and ``surrogate_mode`` are accepted for the factory's signature and
    ignored (see the module docstring); any other keyword is a ``TypeError``.
    """
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    from agents.rl.agent import vectorize_envs

    del task
    unknown = sorted(set(ignored) - {"features", "surrogate_mode"})
    if unknown:
        raise TypeError(f"make_anchor_env got unexpected keyword arguments {unknown}")
    if surrogate_model is not None:
        raise ValueError("the anchor trains on InvertedPendulum-v5 only, not on a surrogate")
    return vectorize_envs(
        lambda: Monitor(gym.make(ANCHOR_ENV_ID)), n_envs, seed=seed, normalize=normalize
    )


def _eval_env(n_episodes: int, normalized: bool) -> Any:
    from stable_baselines3.common.vec_env import VecNormalize

    env = make_anchor_env(n_envs=n_episodes)
    if normalized:
        env = VecNormalize(env, training=False, norm_reward=False)
    return env


def _threshold_callback(
    eval_env: Any, eval_freq: int, n_episodes: int, eval_seed: int, threshold: float
) -> Any:
    """SB3 callback: evaluate every ``eval_freq`` steps, stop training at ``threshold``."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import sync_envs_normalization

    class ThresholdEval(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.curve: list[dict[str, float]] = []
            self.solved_at: int | None = None
            self._next = eval_freq

        def evaluate(self) -> None:
            sync_envs_normalization(self.training_env, eval_env)
            eval_env.seed(eval_seed)  # the same starts at every checkpoint
            returns, _ = evaluate_policy(
                self.model,
                eval_env,
                n_eval_episodes=n_episodes,
                deterministic=True,
                return_episode_rewards=True,
                warn=False,
            )
            mean = float(np.mean(returns))
            self.curve.append(
                {"steps": int(self.num_timesteps), "mean_return": mean, "min": float(min(returns))}
            )
            if mean >= threshold and self.solved_at is None:
                self.solved_at = int(self.num_timesteps)

        def _on_step(self) -> bool:
            if self.num_timesteps >= self._next:
                self._next += eval_freq
                self.evaluate()
            return self.solved_at is None

    return ThresholdEval()


def steps_to_threshold(
    algorithm: str,
    seed: int,
    *,
    max_steps: int | None = None,
    eval_freq: int = 1000,
    eval_episodes: int = 5,
    eval_seed: int = 10_000,
    threshold: float = THRESHOLD,
    **overrides: Any,
) -> dict[str, Any]:
    """Train ``algorithm`` (balance hyperparameters, ``overrides`` applied) on the anchor env.

    Parameters
    ----------
    algorithm : {"ppo", "sac"}
    seed : int
        Seed of the agent and its training envs.
    max_steps : int, optional
        Training cap [env steps] (default :data:`DEFAULT_MAX_STEPS`).
    eval_freq : int
        Env steps between evaluations (deterministic policy).
    eval_episodes : int
        Episodes per evaluation, run side by side, seeded ``eval_seed + i``.
    threshold : float
        Mean evaluation return that stops training.
    **overrides
        Hyperparameters replacing the balance entry's
        (:func:`agents.rl.hyperparams.get_hyperparams`).

    Returns
    -------
    dict
        ``{"algorithm", "seed", "steps_to_threshold" (None if never reached), "train_steps",
        "curve": [{"steps", "mean_return", "min"}], "wall_time" [s], "steps_per_s",
        "hyperparams"}``.
    """
    from agents.rl.agent import make_agent
    from agents.rl.hyperparams import check_algorithm, get_hyperparams

    algo = check_algorithm(algorithm)
    cap = int(max_steps or DEFAULT_MAX_STEPS[algo])
    if eval_freq < 1 or cap < 1:
        raise ValueError(f"eval_freq and max_steps must be >= 1, got {eval_freq}, {cap}")
    params = get_hyperparams("balance", algo, **overrides)
    t0 = time.perf_counter()
    agent = make_agent(algo, "balance", seed=seed, env_factory=make_anchor_env, **overrides)
    eval_env = _eval_env(eval_episodes, params["normalize"] is not None)
    callback = _threshold_callback(eval_env, eval_freq, eval_episodes, eval_seed, threshold)
    agent.model.learn(cap, callback=callback)
    if callback.solved_at is None and (not callback.curve or callback.curve[-1]["steps"] < cap):
        callback.evaluate()  # the final policy
    wall = time.perf_counter() - t0
    eval_env.close()
    return {
        "algorithm": algo,
        "seed": int(seed),
        "steps_to_threshold": callback.solved_at,
        "threshold": float(threshold),
        "train_steps": agent.num_timesteps,
        "max_steps": cap,
        "curve": callback.curve,
        "best_return": max((c["mean_return"] for c in callback.curve), default=math.nan),
        "wall_time": wall,
        "steps_per_s": agent.num_timesteps / wall if wall > 0 else math.nan,
        "hyperparams": params,
    }
