r"""Hyperparameters of the stable-baselines3 agents, per task and algorithm, in one place.

:data:`HYPERPARAMS` maps ``(task, algorithm)`` to the keyword arguments of the SB3 constructor plus
three entries that are not SB3 keywords:

``n_envs``
    Number of copies of the env stepped together (a ``DummyVecEnv``: the env step costs a few
    µs, so sub-processes would only add overhead).
``normalize``
    ``VecNormalize`` keywords (``norm_obs`` only; rewards are left raw so returns stay
    comparable across methods), or ``None`` for no running normalization.
``features``
    The observation map applied before the network (:data:`FEATURES`): ``"wrapped"`` gives
    ``[x, v, wrap(θ), ω]``, ``"trig"`` gives ``[x, v, cos θ, sin θ, ω]``. The env's θ is continuous
    (a rod that turns over keeps counting), which a network cannot generalise over, so every agent
    sees one of these; the balance task never leaves ``|θ| < 0.5`` and needs no more than wrapping.

Sources (rl-baselines3-zoo, ``hyperparams/ppo.yml`` and ``hyperparams/sac.yml``)
-------------------------------------------------------------------------------
* PPO balance starts from the zoo's ``InvertedPendulum-v3`` (MuJoCo cart-pole balance:
  ``normalize: true``, ``n_steps 32``, ``batch_size 64``, ``gae_lambda 0.9``, ``n_epochs 5``,
  ``learning_rate 2.2e-4``, ``clip_range 0.4``, ``max_grad_norm 0.3``, ``vf_coef 0.2``).
  Changed: 4 envs × 128 steps per update instead of 1 × 32 (the same kind of short on-policy
  batches, but 16× fewer optimizer calls per env step, which dominates wall time on 2 cores), and
  ``gamma 0.99`` instead of 0.999 (our reward is 1 per step alive; a 1 s horizon is enough to
  see a fall coming, and the lower γ reduces the value variance over 1000-step episodes).
* PPO swing-up starts from the zoo's tuned ``Pendulum-v1`` (``n_envs 4``, ``n_steps 1024``,
  ``gae_lambda 0.95``, ``gamma 0.9``, ``n_epochs 10``, ``learning_rate 1e-3``, ``clip_range 0.2``,
  ``use_sde`` with ``sde_sample_freq 4``). Changed: ``gamma 0.99`` and ``n_steps 256``, measured
  on the real env over 100k steps (seed 0): with the zoo's values rescaled to our sampling time
  (γ = 0.9^(0.01/0.05) ≈ 0.98, the same discount per second, ``n_steps 1024``: 24 updates) the
  policy never left hanging (final return 0); with these (a 1 s horizon, 98 updates) it pumps
  energy (return 235-249 from 30k steps). ``sde_sample_freq 20`` (the zoo's 0.2 s of correlated
  exploration at our 0.01 s step), and observation normalization (the zoo's
  ``InvertedPendulumSwingupBulletEnv`` entry uses ``normalize: true``; our state scales span
  0.05 m to 10 rad/s).
* SAC (both tasks) follows the zoo's tuned ``InvertedPendulumSwingupBulletEnv-v0`` entry (a
  cart-pole swing-up; it inherits the zoo's tuned PyBullet SAC defaults: ``learning_rate 7.3e-4``,
  ``batch_size 256``, ``gamma 0.98``, ``tau 0.02``, ``train_freq 8``, ``gradient_steps 8``,
  ``learning_starts 10000``, ``use_sde`` with ``log_std_init -3``, ``net_arch [400, 300]``).
  Changed: ``net_arch [64, 64]`` and ``batch_size 128`` (the policies here are 4/5-in, 1-out; the
  smaller nets run ~2.5× more steps per second on the shared 2-core machine),
  ``learning_starts 1000`` (one balance episode of random actions: the budgets here are 10-30k
  steps), buffer capped at 2e5 (more than any run collects), and ``gamma 0.99`` for swing-up (a
  swing-up takes 2-3 s, so a 1 s horizon rather than 0.5 s). The gSDE exploration matters at
  100 Hz: measured on balance over 15k steps, the zoo's Pendulum-v1 entry (``learning_rate 1e-3``
  and SB3 defaults otherwise, independent Gaussian noise per step) never balanced (best checkpoint
  770/1000, γ = 0.98), this one reached 1000/1000 at 7.5k steps. No observation normalization, as
  in the zoo's SAC entries.
* SAC balance: ``gamma 0.995`` instead of 0.98. SAC with the zoo's γ learns to hold the rod
  upright within 5 k steps but lets the cart drift: measured over 30 k steps (seeds 0-1,
  evaluation every 1.5 k on 5 episodes), in most checkpoints short of 1000, 60-100 % of its
  evaluation episodes end at the track end with the rod upright all along
  (``koopman-pendulum rl`` writes this as ``balance_failures.png``). The drift takes seconds,
  and a termination 3 s ahead weighs 0.98^300 ≈ 0.002 in the value (a 0.5 s horizon) against
  0.995^300 ≈ 0.22. First checkpoint at 1000: γ = 0.98 never (best 912) and 18 k; γ = 0.99
  27 k (seed 0); γ = 0.995 16.5 k and 19.5 k. The drift still costs some checkpoints after
  that (the return falls back to 450-600).

The budgets (how many steps each agent trains) are not here but in ``scripts/rl_compare.py``,
which sizes the experiment.
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = [
    "ALGORITHMS",
    "FEATURES",
    "HYPERPARAMS",
    "NON_SB3_KEYS",
    "TASKS",
    "check_algorithm",
    "check_task",
    "get_hyperparams",
]

#: Tasks with RL hyperparameters (names of :func:`pendulum_env.tasks.make_task`).
TASKS: tuple[str, ...] = ("balance", "swingup")
#: Algorithms of :mod:`agents.rl.agent` (lower-case SB3 class names).
ALGORITHMS: tuple[str, ...] = ("ppo", "sac")
#: Observation maps (see the module docstring and :func:`agents.rl.agent.observation_features`).
FEATURES: tuple[str, ...] = ("wrapped", "trig")

#: SAC, both tasks (the zoo's ``InvertedPendulumSwingupBulletEnv-v0`` entry, changes in the module
#: docstring); the swing-up entry differs in two keys.
_SAC: dict[str, Any] = {
    "n_envs": 1,
    "normalize": None,
    "features": "wrapped",
    "policy": "MlpPolicy",
    "learning_rate": 7.3e-4,
    "buffer_size": 200_000,
    "batch_size": 128,
    "learning_starts": 1000,
    "gamma": 0.98,
    "tau": 0.02,
    "train_freq": 8,
    "gradient_steps": 8,
    "ent_coef": "auto",
    "use_sde": True,
    "policy_kwargs": {"net_arch": [64, 64], "log_std_init": -3.0},
}

HYPERPARAMS: dict[tuple[str, str], dict[str, Any]] = {
    ("balance", "ppo"): {
        "n_envs": 4,
        "normalize": {"norm_obs": True, "norm_reward": False},
        "features": "wrapped",
        "policy": "MlpPolicy",
        "n_steps": 128,
        "batch_size": 64,
        "gamma": 0.99,
        "gae_lambda": 0.9,
        "n_epochs": 5,
        "learning_rate": 2.2e-4,
        "ent_coef": 0.0,
        "clip_range": 0.4,
        "max_grad_norm": 0.3,
        "vf_coef": 0.2,
    },
    ("swingup", "ppo"): {
        "n_envs": 4,
        "normalize": {"norm_obs": True, "norm_reward": False},
        "features": "trig",
        "policy": "MlpPolicy",
        "n_steps": 256,
        "batch_size": 64,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "n_epochs": 10,
        "learning_rate": 1e-3,
        "ent_coef": 0.0,
        "clip_range": 0.2,
        "use_sde": True,
        "sde_sample_freq": 20,
    },
    # Balance: a 2 s horizon (module docstring: the cart drifts off the track over seconds).
    ("balance", "sac"): {**copy.deepcopy(_SAC), "gamma": 0.995},
    # Swing-up: the trig observation map and a 1 s horizon (module docstring).
    ("swingup", "sac"): {**copy.deepcopy(_SAC), "features": "trig", "gamma": 0.99},
}

#: Keys of a :data:`HYPERPARAMS` entry that are not SB3 constructor keywords.
NON_SB3_KEYS: tuple[str, ...] = ("n_envs", "normalize", "features")


def check_task(task: str) -> str:
    """Return ``task`` if it has RL hyperparameters, else raise a ``ValueError``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} for the RL agents; expected one of {TASKS}")
    return task


def check_algorithm(algorithm: str) -> str:
    """Return the lower-cased ``algorithm`` if known, else raise a ``ValueError``."""
    name = str(algorithm).lower()
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {ALGORITHMS}")
    return name


def get_hyperparams(task: str, algorithm: str, **overrides: Any) -> dict[str, Any]:
    """A deep copy of the hyperparameters of ``(task, algorithm)`` with ``overrides`` applied.

    Parameters
    ----------
    task : {"balance", "swingup"}
    algorithm : {"ppo", "sac"}
        Case-insensitive.
    **overrides
        Entries replacing (or adding to) the defaults, e.g. ``n_envs=1`` or ``learning_starts=100``.

    Returns
    -------
    dict
        SB3 keywords plus ``n_envs``, ``normalize`` and ``features``.

    Raises
    ------
    ValueError
        Unknown task, algorithm or features name.
    """
    params = copy.deepcopy(HYPERPARAMS[(check_task(task), check_algorithm(algorithm))])
    params.update(copy.deepcopy(overrides))
    if params["features"] not in FEATURES:
        raise ValueError(f"unknown features {params['features']!r}; expected one of {FEATURES}")
    return params
