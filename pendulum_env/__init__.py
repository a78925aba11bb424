"""Cart-pendulum Gymnasium environments modelled on the paper's rig.

Importing the package registers three ids (each with a ``vector_entry_point``):

=========================================== ================ ===================
id                                          task             max_episode_steps
=========================================== ================ ===================
``pendulum_env/CartPendulum-v0``            identification   500 (5 s)
``pendulum_env/CartPendulumBalance-v0``     balance          1000 (10 s)
``pendulum_env/CartPendulumSwingUp-v0``     swingup          1000 (10 s)
=========================================== ================ ===================

``gym.make("pendulum_env:pendulum_env/CartPendulum-v0")`` imports this package itself;
``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` builds a
:class:`CartPendulumVectorEnv`. The wrappers (``SinusoidalExcitation``, ``EncoderNoise``,
``KalmanVelocityEstimator``) are importable from here too; they are loaded on first access, so a
problem in :mod:`pendulum_env.wrappers` cannot break the environments.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from pendulum_env.dynamics import CartPendulumParams
from pendulum_env.env import CartPendulumEnv
from pendulum_env.tasks import TASKS
from pendulum_env.vector import CartPendulumVectorEnv

__all__ = [
    "ENV_IDS",
    "SURROGATE_ENV_ID",
    "CartPendulumEnv",
    "CartPendulumParams",
    "CartPendulumVectorEnv",
    "EncoderNoise",
    "KalmanVelocityEstimator",
    "KoopmanSurrogateEnv",
    "SinusoidalExcitation",
]

#: Registered ids -> (task, max_episode_steps); the lengths are the tasks' own (one definition,
#: shared with the surrogate env, which truncates itself at the same length).
ENV_IDS: dict[str, tuple[str, int]] = {
    env_id: (task, TASKS[task].default_max_episode_steps)
    for env_id, task in (
        ("pendulum_env/CartPendulum-v0", "identification"),
        ("pendulum_env/CartPendulumBalance-v0", "balance"),
        ("pendulum_env/CartPendulumSwingUp-v0", "swingup"),
    )
}

#: Id of the surrogate env (keywords ``model``, an object or a path, and ``task``).
SURROGATE_ENV_ID = "pendulum_env/CartPendulumSurrogate-v0"


def _register() -> None:
    for env_id, (task, steps) in ENV_IDS.items():
        if env_id in gym.registry:  # re-import (e.g. importlib.reload) must not warn or fail
            continue
        gym.register(
            id=env_id,
            entry_point="pendulum_env.env:CartPendulumEnv",
            vector_entry_point="pendulum_env.vector:CartPendulumVectorEnv",
            max_episode_steps=steps,
            kwargs={"task": task},
        )
    if SURROGATE_ENV_ID not in gym.registry:
        # A string entry point: koopman_models is imported only when the env is made. No
        # TimeLimit: the env truncates at its task's length, which the registry cannot know.
        gym.register(
            id=SURROGATE_ENV_ID,
            entry_point="pendulum_env.surrogate:KoopmanSurrogateEnv",
            kwargs={"task": "balance"},
        )


_register()

_LAZY = {
    "SinusoidalExcitation": "pendulum_env.wrappers",
    "EncoderNoise": "pendulum_env.wrappers",
    "KalmanVelocityEstimator": "pendulum_env.wrappers",
    "KoopmanSurrogateEnv": "pendulum_env.surrogate",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pendulum_env' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
