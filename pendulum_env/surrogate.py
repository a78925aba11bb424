r"""A Gymnasium env that steps a learned Koopman predictor instead of the physics.

:class:`KoopmanSurrogateEnv` is the one place where :mod:`pendulum_env` uses :mod:`koopman_models`.
The lifted state ``z`` evolves as ``z ← A z + B u`` and the env observes ``x̂ = C z`` (for a model
with ``trig_mode="replace"``, ``C z`` gives the embedded variables and the angle is recovered by
``atan2``, kept continuous like the real env's θ). Everything the agent sees besides the dynamics
is the real task's: the same observation and action spaces, and reward, termination and start
distribution from the same :class:`pendulum_env.tasks.Task` object (one definition for both envs).

Re-lifting (``relift=True``)
    By default the lifted state runs freely (the model's open-loop prediction, equal to
    ``PQEDMD.predict``). With ``relift=True`` each step starts from the re-lifted observation,
    ``z ← Ψ(x̂)``, so the env is the one-step predictor ``x̂⁺ = C (A Ψ(x̂) + B u)`` iterated: the
    lifted modes that are functions of the state (products, spurious modes) then stay consistent
    with it, as they do for a controller that re-lifts its measurement.

Episode end
    As the real env: the task's termination (track, angle band) on ``x̂``, and truncation after
    the task's episode length (``max_episode_steps``, by default
    ``task.default_max_episode_steps``, the length the real env is registered with; the env
    truncates itself, since one registered id serves every task). In addition, the *divergence
    guard*:
    a lifted state that becomes non-finite or exceeds ``max_lifted_norm`` in the max-norm, or an
    observation that leaves the observation box, ends the episode (``terminated=True``) with
    ``info["diverged"] = True`` and ``info["termination"] = "diverged"``; the last valid
    observation is returned so that it is always inside the space.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from koopman_models.loading import load_model
from pendulum_env.dynamics import CartPendulumParams, wrap_angle
from pendulum_env.env_setup import (
    ActionBox,
    TaskViews,
    check_render_mode,
    command_from_action,
    draw_start,
    metadata_for_dt,
    resolve_task,
    warn_step_after_termination,
)
from pendulum_env.tasks import REASONS, Task
from pendulum_env.validation import check_integer

__all__ = ["DEFAULT_MAX_LIFTED_NORM", "KoopmanSurrogateEnv"]

#: Max-norm of the lifted state beyond which the rollout counts as diverged. The observables are
#: scaled to O(1) on the training data (``|ψ| ≲ 10`` there for degrees up to 5), so 1e6 is far
#: outside anything meaningful while still far below float overflow.
DEFAULT_MAX_LIFTED_NORM = 1.0e6


class KoopmanSurrogateEnv(TaskViews, gym.Env[NDArray[np.float64], NDArray[np.float32]]):
    """Cart-pendulum task on a learned linear predictor ``z⁺ = A z + B u``, ``x̂ = C z``.

    Parameters
    ----------
    model : PQEDMD or str or Path
        A fitted model of the 4-state pendulum with one input, or the path of a saved one.
    task : str or Task
        The task (``"balance"`` by default, or ``"identification"``, ``"swingup"``, or a Task).
    track_limit, angle_limit : float, optional
        As in :class:`pendulum_env.env.CartPendulumEnv`.
    max_lifted_norm : float
        Divergence guard on ``max |z_i|``.
    relift : bool
        Re-lift the observation before each step (module docstring).
    max_episode_steps : int, optional
        Truncation length [steps]; default: the task's, as the real env is registered with.
    params : CartPendulumParams, optional
        Only used to draw the pendulum in ``render()``.
    render_mode : {"rgb_array"}, optional

    Notes
    -----
    ``dt`` is the model's ``dt_``. ``reset`` draws the start exactly as the real task does (same
    generator calls, so the same seed gives the same start state), lifts it, ``z₀ = Ψ(s₀)``, and
    returns ``x̂₀ = C z₀``; ``reset(options={"state": s})`` starts from ``s``. ``step`` clips the
    action to [−1, 1] like the real env. ``info["state"]`` is ``x̂`` (the surrogate's state).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        model: Any,
        task: str | Task = "balance",
        *,
        track_limit: float | None = None,
        angle_limit: float | None = None,
        max_lifted_norm: float = DEFAULT_MAX_LIFTED_NORM,
        relift: bool = False,
        max_episode_steps: int | None = None,
        params: CartPendulumParams | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.model = load_model(model)
        n = int(getattr(self.model, "n_states_", 4))
        if n != 4 or self.model.B.shape[1] != 1:
            raise ValueError(
                f"the surrogate needs a model of the 4-state pendulum with 1 input, got "
                f"{n} states and {self.model.B.shape[1]} inputs"
            )
        self._task = resolve_task(task, track_limit, angle_limit)
        if not (math.isfinite(float(max_lifted_norm)) and float(max_lifted_norm) > 0):
            raise ValueError(f"max_lifted_norm must be finite and > 0, got {max_lifted_norm!r}")
        self.max_lifted_norm = float(max_lifted_norm)
        self.relift = bool(relift)
        steps = (
            self._task.default_max_episode_steps if max_episode_steps is None else max_episode_steps
        )
        self.max_episode_steps = check_integer("max_episode_steps", steps)
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.params = CartPendulumParams() if params is None else params
        self._dt = float(self.model.dt_)
        self.metadata = metadata_for_dt(self.metadata, self._dt)
        self._A = np.asarray(self.model.A, dtype=np.float64)
        self._b = np.asarray(self.model.B, dtype=np.float64)[:, 0]
        self._C = np.asarray(self.model.C, dtype=np.float64)
        emb = getattr(self.model, "embedding_", None)
        self._replace = bool(getattr(self.model, "replaces_angles_", False))
        self._angles = tuple(emb.angle_indices) if self._replace else ()

        high = self._task.observation_high()
        self._high = high
        self.observation_space = spaces.Box(-high, high, shape=(4,), dtype=np.float64)
        self.action_space = ActionBox()
        self._z = np.zeros(self._A.shape[0])
        self._x = np.asarray(self._task.start_center, dtype=np.float64).copy()
        self._steps = 0
        self._terminated = False  # for the warning on a step after termination

    # --- views ----------------------------------------------------------------------------------
    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the recovered state ``x̂``."""
        return self._x.copy()

    @property
    def lifted_state(self) -> NDArray[np.float64]:
        """A copy of the lifted state ``z``."""
        return self._z.copy()

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._steps * self._dt

    # --- recovery -------------------------------------------------------------------------------
    def _recover(
        self, z: NDArray[np.float64], previous: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``x̂ = C z``; in replace mode via the embedding inverse, angles near ``previous``."""
        y = self._C @ z
        if not self._replace:
            return y
        x = np.asarray(self.model.embedding_.inverse(y, unwrap=False), dtype=np.float64)
        for i in self._angles:  # continuous angle, as np.unwrap does along a trajectory
            x[i] = previous[i] + wrap_angle(float(x[i] - previous[i]))
        return x

    # --- gymnasium API --------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Draw the start as the real task does (or take ``options["state"]``) and lift it."""
        super().reset(seed=seed)
        start = draw_start(self._task, options, self._high, self.np_random)
        self._z = np.asarray(self.model.lift(start), dtype=np.float64)
        x = self._recover(self._z, start)
        self._x = np.clip(x, -self._high, self._high) if np.all(np.isfinite(x)) else start
        self._steps = 0
        self._terminated = False
        return self._x.copy(), {"state": self._x.copy()}

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        """``z ← A z + B u``; reward and termination of the task at ``x̂ = C z``."""
        u = command_from_action(action)
        if self._terminated:
            warn_step_after_termination()
        if self.relift:
            self._z = np.asarray(self.model.lift(self._x), dtype=np.float64)
        with np.errstate(all="ignore"):
            z = self._A @ self._z + self._b * u
            x = self._recover(z, self._x) if np.all(np.isfinite(z)) else np.full(4, np.nan)
        diverged = not (
            np.all(np.isfinite(z))
            and float(np.abs(z).max()) <= self.max_lifted_norm
            and np.all(np.isfinite(x))
            and np.all(np.abs(x) <= self._high)
        )
        info: dict[str, Any] = {}
        prev = self._x
        if diverged:
            # The step is not taken: reward of the last valid state, observation inside the space.
            terminated = True
            info["diverged"] = True
            info["termination"] = "diverged"
        else:
            self._z, self._x = z, x
            self._steps += 1
            term, code = self._task.termination(x)
            terminated = bool(term)
            if terminated:
                info["termination"] = REASONS[int(code)]
        reward = float(self._task.reward(prev, u, self._x))
        info["state"] = self._x.copy()
        truncated = not terminated and self._steps >= self.max_episode_steps
        self._terminated = terminated
        return self._x.copy(), reward, terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        """``"rgb_array"``: a frame of the surrogate's state."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from pendulum_env.rendering import render_frame

        return render_frame(self._x.copy(), self.params, self._task.track_limit)
