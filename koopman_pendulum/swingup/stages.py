"""Computations of the swingup job: the env, the learning run, the recovery sweep, frames of the
final episode."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from koopman_pendulum.swingup.config import ENV_ID, SwingupConfig

__all__ = ["learn", "make_env", "recovery", "replay_frames"]


def make_env(
    *,
    encoder: bool = False,
    env_kwargs: Mapping[str, float] | None = None,
    render: bool = False,
    max_episode_steps: int | None = None,
) -> Any:
    """The swing-up env (``gym.make(ENV_ID, **env_kwargs)``), through
    ``KalmanVelocityEstimator(EncoderNoise(·))`` with ``encoder``; ``max_episode_steps``
    replaces the task's time limit (1000 steps)."""
    import gymnasium as gym

    import pendulum_env  # noqa: F401  (registers the ids)
    from pendulum_env.wrappers import EncoderNoise, KalmanVelocityEstimator

    kwargs = dict(env_kwargs or {})
    if render:
        kwargs["render_mode"] = "rgb_array"
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = gym.make(ENV_ID, **kwargs)
    return KalmanVelocityEstimator(EncoderNoise(env)) if encoder else env


def learn(
    cfg: SwingupConfig,
    *,
    seed: int,
    encoder: bool = False,
    env_kwargs: Mapping[str, float] | None = None,
    log: Any = None,
) -> Any:
    """:func:`agents.learn_swingup` on :func:`make_env` with the budgets of ``cfg``."""
    from agents.swingup_learning import learn_swingup

    env = make_env(encoder=encoder, env_kwargs=env_kwargs)
    try:
        return learn_swingup(env, seed=seed, log=log, **cfg.learn_options())
    finally:
        env.close()


def recovery(
    cfg: SwingupConfig,
    controller: Any,
    *,
    dt: float,
    seed: int,
    encoder: bool = False,
    env_kwargs: Mapping[str, float] | None = None,
) -> Any:
    """:func:`agents.rest_recovery.recovery_sweep` of ``controller`` from rest at ``x0 = 0`` on the
    env it learned on (same wrappers and rig), runs of ``cfg.recovery_time`` seconds."""
    from agents.rest_recovery import recovery_sweep

    steps = round(cfg.recovery_time / dt)
    env = make_env(encoder=encoder, env_kwargs=env_kwargs, max_episode_steps=steps)
    try:
        return recovery_sweep(
            controller, env, cfg.recovery_thetas, time_limit=cfg.recovery_time, seed=seed
        )
    finally:
        env.close()


def replay_frames(
    states: NDArray[np.float64], *, stride: int, env_kwargs: Mapping[str, float] | None = None
) -> list[NDArray[np.uint8]]:
    """``rgb_array`` frames of recorded true states (every ``stride``-th), drawn by a twin env
    placed at each state with ``reset(options={"state": s})``: no step is taken."""
    env = make_env(env_kwargs=env_kwargs, render=True)
    frames = []
    try:
        for s in np.asarray(states, dtype=float)[::stride]:
            env.reset(options={"state": s})
            frames.append(np.asarray(env.render()))
    finally:
        env.close()
    return frames
