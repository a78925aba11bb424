r"""stable-baselines3 agents (PPO, SAC) for the cart-pendulum, behind the controllers' interface.

An :class:`RLAgent` wraps a trained SB3 model together with what it needs to act on the *raw*
state observation of the real env, ``s = [x, v, θ, ω]``:

1. the observation map of its hyperparameters (``"wrapped"``: ``[x, v, wrap(θ), ω]``; ``"trig"``:
   ``[x, v, cos θ, sin θ, ω]``; see :mod:`agents.rl.hyperparams`), and
2. the frozen ``VecNormalize`` statistics, when the agent was trained with observation
   normalization.

So ``agent.predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
(:class:`agents.policy.StatePolicy`, the :class:`agents.policy.Policy` contract) takes the same
observations as :class:`agents.lqr.LinearizedLQR` and friends, and one evaluation
routine (:func:`stable_baselines3.common.evaluation.evaluate_policy` on the real env) serves every
agent, whatever env it was trained in (real, or :data:`pendulum_env.SURROGATE_ENV_ID`).

Typical use::

    agent = make_agent("sac", "balance", seed=0)            # trains on the real env
    agent.learn(10_000, progress_bar=True)
    agent.save("runs/sac_balance")
    agent = RLAgent.load("runs/sac_balance")
    evaluate_policy(agent, real_vec_env)

    agent = make_agent("ppo", "balance", seed=0, surrogate_model=model)  # trains on the surrogate

Surrogate modes (``surrogate_mode=``)
    ``"lifted"`` (default): the registered :data:`pendulum_env.SURROGATE_ENV_ID`, which steps the
    lifted state ``z ← A z + B u`` and observes ``x̂ = C z``. With products of states (or cos θ,
    sin θ) in the basis, the fitted ``A`` carries modes that are functions of the upright's unstable
    mode (λ², λμ, …, and spurious ones: ρ(A) ≈ 1.16 on the balance models here) that the input
    cannot reach; in the lifted rollout they grow whatever the agent does and leak into ``x̂``, so
    even the LQR that balances the real plant fails on it (measured: 56-96 of 1000 steps), and
    the agents' training returns there stay near 60 whatever they learn.
    ``"relift"``: the same env made with ``relift=True``, re-lifting the recovered state before
    every step, ``x̂⁺ = C (A Ψ(x̂) + B u)``: the one-step predictor used the way
    :class:`agents.lqr.KoopmanLQR` uses the model (re-lifted measurement each step), where those
    modes stay consistent with the state. The LQR then balances the surrogate too.
"""

from __future__ import annotations

import importlib.util
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from agents.policy import StatePolicy
from agents.rl.hyperparams import (
    FEATURES,
    NON_SB3_KEYS,
    check_algorithm,
    check_task,
    get_hyperparams,
)

__all__ = [
    "ALGORITHM_CLASSES",
    "REAL_ENV_IDS",
    "SURROGATE_MODES",
    "FeatureObservation",
    "RLAgent",
    "algorithm_class",
    "env_spec",
    "make_agent",
    "make_train_env",
    "observation_features",
    "real_env_id",
    "tensorboard_available",
    "vecnormalize_of",
    "vectorize_envs",
    "wrapped_angle",
]

#: Registered real-env id of each task.
REAL_ENV_IDS: dict[str, str] = {
    "balance": "pendulum_env/CartPendulumBalance-v0",
    "swingup": "pendulum_env/CartPendulumSwingUp-v0",
}
#: Algorithm name -> "module:class" of stable-baselines3 (imported on use).
ALGORITHM_CLASSES: dict[str, str] = {
    "ppo": "stable_baselines3:PPO",
    "sac": "stable_baselines3:SAC",
}

#: Ways of stepping a Koopman model as a training env (see the module docstring).
SURROGATE_MODES: tuple[str, ...] = ("lifted", "relift")

_AGENT_FILE = "agent.json"
_MODEL_FILE = "model.zip"


def real_env_id(task: str) -> str:
    """Registered id of the real env of ``task`` ("balance" or "swingup")."""
    return REAL_ENV_IDS[check_task(task)]


def algorithm_class(algorithm: str) -> type:
    """The SB3 class of ``algorithm`` ("ppo" or "sac", case-insensitive)."""
    module, name = ALGORITHM_CLASSES[check_algorithm(algorithm)].split(":")
    return getattr(importlib.import_module(module), name)


def tensorboard_available() -> bool:
    """Whether the optional ``tensorboard`` package is importable (SB3 logs to it only then)."""
    return importlib.util.find_spec("tensorboard") is not None


def wrapped_angle(theta: ArrayLike) -> NDArray[np.float64]:
    """Angles [rad] wrapped to [−π, π) as ``mod(θ + π, 2π) − π``, the agents' formula.

    :func:`pendulum_env.dynamics.wrap_angle` differs from it in the last bits (and at ±π);
    the networks were trained on this one, and the open-loop errors of the rl job are measured
    with it, so it stays (one definition) to keep those numbers.
    """
    return np.mod(np.asarray(theta, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi


def observation_features(obs: ArrayLike, kind: str) -> NDArray[np.float32]:
    """Map raw states ``(..., 4)`` to the network input of ``kind`` (see the module docstring).

    Raises
    ------
    ValueError
        Unknown ``kind`` or a last axis other than 4.
    """
    s = np.asarray(obs, dtype=np.float64)
    if s.shape[-1:] != (4,):
        raise ValueError(f"observations must have 4 states on the last axis, got shape {s.shape}")
    th = s[..., 2]
    if kind == "wrapped":
        out = s.copy()
        out[..., 2] = wrapped_angle(th)
    elif kind == "trig":
        out = np.stack([s[..., 0], s[..., 1], np.cos(th), np.sin(th), s[..., 3]], axis=-1)
    else:
        raise ValueError(f"unknown features {kind!r}; expected one of {FEATURES}")
    return out.astype(np.float32)


class FeatureObservation(gym.ObservationWrapper):
    """Observation wrapper applying :func:`observation_features` (used in the training envs)."""

    def __init__(self, env: gym.Env, kind: str) -> None:
        super().__init__(env)
        if kind not in FEATURES:
            raise ValueError(f"unknown features {kind!r}; expected one of {FEATURES}")
        self.kind = kind
        high = np.asarray(env.observation_space.high, dtype=np.float64)
        if kind == "wrapped":
            high = high.copy()
            high[2] = np.pi
        else:
            high = np.array([high[0], high[1], 1.0, 1.0, high[3]])
        high = high.astype(np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

    def observation(self, observation: NDArray[np.float64]) -> NDArray[np.float32]:
        return np.clip(
            observation_features(observation, self.kind),
            self.observation_space.low,
            self.observation_space.high,
        )


def make_train_env(
    task: str,
    *,
    n_envs: int = 1,
    features: str = "wrapped",
    normalize: dict[str, Any] | None = None,
    seed: int | None = None,
    surrogate_model: Any = None,
    surrogate_mode: str = "lifted",
    env_kwargs: dict[str, Any] | None = None,
) -> Any:
    """A ``DummyVecEnv`` of the task (real, or the Koopman surrogate) for SB3 training.

    Parameters
    ----------
    task : {"balance", "swingup"}
    n_envs : int
        Copies stepped together.
    features : {"wrapped", "trig"}
        Observation map (:class:`FeatureObservation`).
    normalize : dict, optional
        ``VecNormalize`` keywords; ``None`` for none.
    seed : int, optional
        Seeds the copies ``seed, seed + 1, …`` (applied at the first reset).
    surrogate_model : PQEDMD or path, optional
        Train on :data:`pendulum_env.SURROGATE_ENV_ID` stepping this model instead of the real env.
    surrogate_mode : {"lifted", "relift"}
        How the surrogate steps the model (module docstring); ``"relift"`` makes it with
        ``relift=True``.
    env_kwargs : dict, optional
        Further keywords of ``gym.make``.

    Returns
    -------
    VecEnv
        ``DummyVecEnv`` of ``Monitor(FeatureObservation(env))``, in a ``VecNormalize`` if asked.
    """
    from stable_baselines3.common.monitor import Monitor

    check_task(task)
    env_id, kwargs = env_spec(task, surrogate_model, surrogate_mode, env_kwargs)

    def factory() -> gym.Env:
        return Monitor(FeatureObservation(gym.make(env_id, **kwargs), features))

    return vectorize_envs(factory, n_envs, seed=seed, normalize=normalize)


def env_spec(
    task: str,
    surrogate_model: Any = None,
    surrogate_mode: str = "lifted",
    env_kwargs: dict[str, Any] | None = None,
) -> tuple[str, dict[str, Any]]:
    """``(id, keywords)`` of ``gym.make`` for the real env of ``task``, or for its Koopman
    surrogate stepping ``surrogate_model`` in ``surrogate_mode`` (``"relift"``: with
    ``relift=True``, ``"lifted"``: ``relift=False``, whatever the model's ``predictor``; the
    surrogate truncates itself at the task's episode length); the one recipe of the training
    and the evaluation envs.

    Raises
    ------
    ValueError
        For an unknown ``surrogate_mode``, or ``relift`` in ``env_kwargs`` (the mode says it).
    """
    import pendulum_env

    if surrogate_mode not in SURROGATE_MODES:
        raise ValueError(
            f"unknown surrogate_mode {surrogate_mode!r}; expected one of {SURROGATE_MODES}"
        )
    kwargs = dict(env_kwargs or {})
    if "relift" in kwargs:
        raise ValueError(f"pass surrogate_mode={surrogate_mode!r} or 'relift', not relift=")
    if surrogate_model is None:
        return real_env_id(task), kwargs
    # Explicit both ways: left unset, the env follows the model's own ``predictor``, so a
    # re-lifted model would be re-lifted in "lifted" mode too.
    kwargs.update(model=surrogate_model, task=task, relift=surrogate_mode == "relift")
    return pendulum_env.SURROGATE_ENV_ID, kwargs


def vectorize_envs(
    factory: Callable[[], gym.Env],
    n_envs: int,
    *,
    seed: int | None = None,
    normalize: dict[str, Any] | None = None,
) -> Any:
    """``n_envs`` envs of ``factory`` in a ``DummyVecEnv``, in a ``VecNormalize`` if asked.

    The tail of every ``env_factory`` of :func:`make_agent` (:func:`make_train_env`, and e.g.
    :func:`koopman_pendulum.rl.anchor.make_anchor_env`): ``seed`` seeds the copies ``seed,
    seed + 1, …`` (applied at the first reset), ``normalize`` holds the ``VecNormalize`` keywords
    (``None``: no normalization).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if isinstance(n_envs, bool) or int(n_envs) != n_envs or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    venv = DummyVecEnv([factory for _ in range(int(n_envs))])
    if seed is not None:
        venv.seed(int(seed))
    if normalize is not None:
        venv = VecNormalize(venv, **normalize)
    return venv


class RLAgent(StatePolicy):
    """A trained (or training) SB3 model that acts on raw cart-pendulum states.

    Parameters
    ----------
    model : stable_baselines3 BaseAlgorithm
    algorithm : {"ppo", "sac"}
    task : {"balance", "swingup"}
    features : {"wrapped", "trig"}
    normalization : dict, optional
        Frozen observation statistics ``{"mean", "var", "clip_obs", "epsilon"}`` (loaded agents);
        while training, the live statistics of the model's ``VecNormalize`` env are used instead.
    trained_on : str
        ``"real"``, ``"surrogate_lifted"`` or ``"surrogate_relift"`` (recorded for reports).

    Attributes
    ----------
    num_timesteps : int
        Training steps so far (env steps of the env it trains in).
    """

    def __init__(
        self,
        model: Any,
        algorithm: str,
        task: str,
        features: str,
        normalization: dict[str, Any] | None = None,
        trained_on: str = "real",
    ) -> None:
        if features not in FEATURES:
            raise ValueError(f"unknown features {features!r}; expected one of {FEATURES}")
        self.model = model
        self.algorithm = check_algorithm(algorithm)
        self.task = check_task(task)
        self.features = features
        self.trained_on = trained_on
        self._normalization = None if normalization is None else _as_stats(normalization)

    # -- the policy interface -------------------------------------------------------------------
    def normalization(self) -> dict[str, Any] | None:
        """Current observation statistics (a copy), or ``None`` without normalization."""
        vn = vecnormalize_of(self.model)
        if vn is not None and vn.norm_obs:
            return {
                "mean": np.array(vn.obs_rms.mean, dtype=np.float64),
                "var": np.array(vn.obs_rms.var, dtype=np.float64),
                "clip_obs": float(vn.clip_obs),
                "epsilon": float(vn.epsilon),
            }
        if self._normalization is None:
            return None
        return {
            k: np.copy(v) if isinstance(v, np.ndarray) else v
            for k, v in self._normalization.items()
        }

    def transform(self, observation: ArrayLike) -> NDArray[np.float32]:
        """Raw states ``(4,)`` or ``(N, 4)`` -> the network's (normalized) input."""
        feats = observation_features(observation, self.features)
        stats = self.normalization()
        if stats is None:
            return feats
        z = (feats - stats["mean"]) / np.sqrt(stats["var"] + stats["epsilon"])
        return np.clip(z, -stats["clip_obs"], stats["clip_obs"]).astype(np.float32)

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        """The SB3 model's action ``(N,)`` on the mapped states (:meth:`transform`); ``state`` is
        its recurrent state (``None`` for the MLP policies here), passed on."""
        action, state = self.model.predict(
            self.transform(states),
            state=state,
            episode_start=episode_start,
            deterministic=deterministic,
        )
        return np.asarray(action).reshape(len(states), -1)[:, 0], state

    # -- training -------------------------------------------------------------------------------
    @property
    def num_timesteps(self) -> int:
        return int(self.model.num_timesteps)

    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        progress_bar: bool = False,
        tb_log_name: str | None = None,
    ) -> RLAgent:
        """Train ``total_timesteps`` more env steps (SB3 ``learn``, same callback and bar)."""
        kwargs: dict[str, Any] = {}
        if tb_log_name is not None:
            kwargs["tb_log_name"] = tb_log_name
        self.model.learn(
            int(total_timesteps),
            callback=callback,
            progress_bar=progress_bar,
            reset_num_timesteps=False,
            **kwargs,
        )
        return self

    # -- persistence ----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Save into the folder ``path``: ``model.zip`` (SB3) and ``agent.json`` (the rest)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        # Each file is written under a temporary name and renamed in place (os.replace is atomic),
        # so an interrupted save never leaves a truncated model behind the final name.
        tmp_model = path / f".{_MODEL_FILE}.{os.getpid()}.tmp.zip"
        try:
            self.model.save(tmp_model)
            os.replace(tmp_model, path / _MODEL_FILE)
        finally:
            tmp_model.unlink(missing_ok=True)
        stats = self.normalization()
        meta = {
            "algorithm": self.algorithm,
            "task": self.task,
            "features": self.features,
            "trained_on": self.trained_on,
            "num_timesteps": self.num_timesteps,
            "normalization": None
            if stats is None
            else {k: np.asarray(v).tolist() for k, v in stats.items()},
        }
        tmp_meta = path / f".{_AGENT_FILE}.{os.getpid()}.tmp"
        try:
            tmp_meta.write_text(json.dumps(meta, indent=2), encoding="utf-8")
            os.replace(tmp_meta, path / _AGENT_FILE)
        finally:
            tmp_meta.unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RLAgent:
        """Load an agent saved by :meth:`save` (for acting; on CPU, without a training env)."""
        path = Path(path)
        meta_file = path / _AGENT_FILE
        if not meta_file.is_file():
            raise ValueError(f"{path} is not a saved RLAgent folder (no {_AGENT_FILE})")
        meta = json.loads(meta_file.read_text(encoding="utf-8"))
        model = algorithm_class(meta["algorithm"]).load(path / _MODEL_FILE, device="cpu")
        return cls(
            model,
            meta["algorithm"],
            meta["task"],
            meta["features"],
            normalization=meta["normalization"],
            trained_on=meta.get("trained_on", "real"),
        )

    def __repr__(self) -> str:
        return (
            f"RLAgent({self.algorithm.upper()}, task={self.task!r}, features={self.features!r}, "
            f"trained_on={self.trained_on!r}, num_timesteps={self.num_timesteps})"
        )


def vecnormalize_of(model: Any) -> Any:
    """The ``VecNormalize`` wrapper of an SB3 model's training env, or ``None``."""
    from stable_baselines3.common.vec_env import VecNormalize

    env = model.get_env()
    while env is not None:
        if isinstance(env, VecNormalize):
            return env
        env = getattr(env, "venv", None)
    return None


def _as_stats(stats: dict[str, Any]) -> dict[str, Any]:
    return {
        "mean": np.asarray(stats["mean"], dtype=np.float64),
        "var": np.asarray(stats["var"], dtype=np.float64),
        "clip_obs": float(stats["clip_obs"]),
        "epsilon": float(stats["epsilon"]),
    }


def make_agent(
    algorithm: str,
    task: str,
    *,
    seed: int = 0,
    surrogate_model: Any = None,
    surrogate_mode: str = "lifted",
    surrogate_kwargs: dict[str, Any] | None = None,
    tensorboard_log: str | Path | None = None,
    verbose: int = 0,
    env_factory: Callable[..., Any] | None = None,
    **overrides: Any,
) -> RLAgent:
    """Build an untrained agent with the hyperparameters of :mod:`agents.rl.hyperparams`.

    Parameters
    ----------
    algorithm : {"ppo", "sac"}
        Case-insensitive.
    task : {"balance", "swingup"}
    seed : int
        Seeds the SB3 model (networks, exploration) and the training envs.
    surrogate_model : PQEDMD or path, optional
        Train on the Koopman surrogate of this model instead of the real env.
    surrogate_mode : {"lifted", "relift"}
        See the module docstring.
    surrogate_kwargs : dict, optional
        Further keywords of the surrogate env (e.g. ``{"data_margin": 0.25}``,
        :class:`pendulum_env.surrogate.KoopmanSurrogateEnv`); only with ``surrogate_model``.
    tensorboard_log : str or Path, optional
        TensorBoard folder; ignored (silently) when ``tensorboard`` is not installed.
    verbose : int
        SB3 verbosity.
    env_factory : callable, optional
        Replaces :func:`make_train_env` (same keywords), e.g. for a wrapped env.
    **overrides
        Hyperparameters replacing the defaults (e.g. ``learning_starts=100``, ``n_envs=1``).

    Returns
    -------
    RLAgent

    Raises
    ------
    ValueError
        Unknown algorithm, task or features.
    """
    params = get_hyperparams(task, algorithm, **overrides)
    if surrogate_kwargs and surrogate_model is None:
        raise ValueError("surrogate_kwargs need a surrogate_model")
    env_kw = {"env_kwargs": dict(surrogate_kwargs)} if surrogate_kwargs else {}
    env = (env_factory or make_train_env)(
        task,
        n_envs=params["n_envs"],
        features=params["features"],
        normalize=params["normalize"],
        seed=seed,
        surrogate_model=surrogate_model,
        surrogate_mode=surrogate_mode,
        **env_kw,
    )
    sb3_kwargs = {k: v for k, v in params.items() if k not in NON_SB3_KEYS}
    policy = sb3_kwargs.pop("policy")
    if tensorboard_log is not None and tensorboard_available():
        sb3_kwargs["tensorboard_log"] = str(tensorboard_log)
    model = algorithm_class(algorithm)(
        policy, env, seed=int(seed), device="cpu", verbose=verbose, **sb3_kwargs
    )
    return RLAgent(
        model,
        algorithm,
        task,
        params["features"],
        trained_on="real" if surrogate_model is None else f"surrogate_{surrogate_mode}",
    )
