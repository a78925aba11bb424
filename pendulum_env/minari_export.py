"""Excitation rollouts recorded as a Minari dataset, for offline-RL users.

:func:`record_excitation_dataset` collects rollouts with
:func:`pendulum_env.datasets.collect_excitation_rollouts` and writes them as a Minari dataset
(``minari.load_dataset(dataset_id)`` reads it back; ``MINARI_DATASETS_PATH`` chooses the folder)
with the registered env's spec, so that ``dataset.recover_environment()`` makes the env. Each
episode holds the rollout's observations (``T + 1`` states, true or Kalman estimates), its
actions (the excitation commands ``u_k``), the env task's rewards of each step, and no
termination. The metadata gets ``"dt"`` [s] (which :func:`koopman_models.as_trajectories`
reads), ``"state_names"`` and ``"angle_states"``.

Needs the ``data`` extra (``pip install 'koopman-pendulum[data]'``); minari is imported only
when this function runs.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pendulum_env.datasets import collect_excitation_rollouts

__all__ = ["STATE_NAMES", "record_excitation_dataset"]

#: Names of the cart-pendulum state ``[x, v, θ, ω]`` stored in the dataset's metadata.
STATE_NAMES = ("x", "v", "theta", "omega")


def _import_minari() -> Any:
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError:
        raise ImportError(
            "recording a Minari dataset needs minari: pip install 'koopman-pendulum[data]'"
        ) from None
    return minari, EpisodeBuffer


def record_excitation_dataset(
    dataset_id: str,
    n_rollouts: int,
    n_samples: int,
    *,
    seed: int,
    env_id: str = "pendulum_env/CartPendulum-v0",
    description: str | None = None,
    **collect_kw: Any,
) -> Any:
    """Collect excitation rollouts and write them as the Minari dataset ``dataset_id``.

    Parameters
    ----------
    dataset_id : str
        Minari id, ``[namespace/]name-v<version>`` (e.g. ``"cartpendulum/excitation-v0"``);
        an existing dataset of that id is an error (minari's).
    n_rollouts, n_samples, seed, env_id, **collect_kw
        As :func:`~pendulum_env.datasets.collect_excitation_rollouts` (``measurement=
        "encoder"`` stores the Kalman estimates as observations).
    description : str, optional

    Returns
    -------
    minari.MinariDataset
    """
    minari, EpisodeBuffer = _import_minari()
    rollouts = collect_excitation_rollouts(
        n_rollouts, n_samples, seed=seed, env_id=env_id, **collect_kw
    )
    env = gym.make(env_id)
    try:
        task = env.unwrapped.task
        obs_dtype = env.observation_space.dtype
        act_dtype = env.action_space.dtype
        buffers = []
        for i, r in enumerate(rollouts):
            x, v, th, w = np.asarray(r.states[1:], dtype=np.float64).T
            rewards = task.reward_at(x, v, th, w, r.inputs[:, 0], np)
            n = len(r.inputs)
            buffers.append(
                EpisodeBuffer(
                    id=i,
                    seed=r.seed,
                    observations=np.asarray(r.states, dtype=obs_dtype),
                    actions=np.asarray(r.inputs, dtype=act_dtype),
                    rewards=list(np.asarray(rewards, dtype=np.float64)),
                    terminations=[False] * n,
                    truncations=[False] * (n - 1) + [True],
                    infos={},
                )
            )
        dataset = minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=gym.spec(env_id),
            eval_env=gym.spec(env_id),
            algorithm_name="sinusoidal excitation u = A sin(ωt + φ) (paper eq. 21)",
            author="koopman-pendulum",
            author_email="n/a",
            code_permalink="pendulum_env/minari_export.py",
            description=description
            or f"{n_rollouts} excitation rollouts of {n_samples} steps of {env_id}, seed {seed}",
        )
        dataset.storage.update_metadata(
            {
                "dt": float(rollouts[0].dt),
                "state_names": list(STATE_NAMES),
                "angle_states": [2],
            }
        )
    finally:
        env.close()
    return dataset
