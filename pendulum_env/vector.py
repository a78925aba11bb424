"""N cart-pendulums stepped as one batched RK4 (a native gymnasium VectorEnv)."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from pendulum_env.batch_kernel import BatchRK4
from pendulum_env.compiled_kernel import CompiledRK4, compiled_kernel_available
from pendulum_env.constants import DT
from pendulum_env.dynamics import CartPendulumParams, motion_constants
from pendulum_env.env import DEFAULT_SUBSTEPS
from pendulum_env.env_setup import (
    SimulatorViews,
    check_timing,
    draw_start,
    render_settings,
    resolve_params,
    resolve_task,
)
from pendulum_env.rk4_kernel import STATE_ROWS, RK4Kernel
from pendulum_env.tasks import ANGLE, BOUNDS, NONE, NONFINITE, REASONS, TRACK, Task
from pendulum_env.validation import check_integer

__all__ = ["CartPendulumVectorEnv"]

_REASON_STRINGS = np.array(REASONS)
KERNELS = ("auto", "numba", "numpy")


class CartPendulumVectorEnv(SimulatorViews, VectorEnv):
    """``num_envs`` independent cart-pendulums with the physics and tasks of CartPendulumEnv.

    Every env follows :class:`pendulum_env.env.CartPendulumEnv` (same equations, same RK4 scheme,
    same task objects); the state of all envs is advanced by one RK4 pass over arrays of length
    ``num_envs``, without per-env Python loops: compiled with numba when it is installed
    (:class:`pendulum_env.compiled_kernel.CompiledRK4`, the ``fast`` extra), else in-place numpy
    (:class:`pendulum_env.batch_kernel.BatchRK4`); both agree with the single env's kernel to
    rounding.

    Actions: an array of shape ``(num_envs, 1)`` (the batched ``action_space``) or
    ``(num_envs,)``; finite values outside [−1, 1] are clipped, NaN/inf or another shape raise
    ``ValueError``. Observations: ``(num_envs, 4)`` float64, the true states (so ``info`` holds no
    ``"state"``); a step that would make an env's state non-finite or leave the observation bounds
    is not taken for that env, which terminates (as in the single env).

    Episode ends: termination as in the single env; truncation after ``max_episode_steps`` steps,
    counted here because gymnasium's ``TimeLimit`` does not wrap vector envs (default: the task's
    registered length, 500 / 1000 / 1000). Autoreset is gymnasium's ``NEXT_STEP`` mode, like
    ``CartPoleVectorEnv``: the step after an env terminated or truncated ignores its action and
    returns the new start state with reward 0 and both flags False.

    ``info["termination"]`` is a ``(num_envs,)`` array of reason strings (``""``, ``"track"``,
    ``"angle"``, ``"nonfinite"``, ``"bounds"``) with the mask ``info["_termination"]`` of the envs
    that terminated on this step.

    Parameters
    ----------
    num_envs : int
        Number of envs, >= 1.
    task, params, cart_mass, pole_mass, gravity, pole_length, cart_friction, force_gain, dt, \
track_limit, substeps, angle_limit
        As in :class:`~pendulum_env.env.CartPendulumEnv`.
    max_episode_steps : int, optional
        Truncation length in steps (default: the task's ``default_max_episode_steps``).
    render_mode : {"rgb_array"}, optional
        ``render()`` then returns one frame per env.
    kernel : {"auto", "numba", "numpy"}
        The RK4 pass: ``"auto"`` (default) is numba's when numba is installed, 2-3× faster at
        1024 envs (docs/benchmarks.md, "Vector env"); ``"numba"`` raises ``ImportError``
        without it.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        task: str | Task = "identification",
        params: CartPendulumParams | None = None,
        *,
        cart_mass: float | None = None,
        pole_mass: float | None = None,
        gravity: float | None = None,
        pole_length: float | None = None,
        cart_friction: float | None = None,
        force_gain: float | None = None,
        dt: float = DT,
        track_limit: float | None = None,
        substeps: int = DEFAULT_SUBSTEPS,
        angle_limit: float | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        kernel: str = "auto",
    ) -> None:
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        self.num_envs = check_integer("num_envs", num_envs)
        self._params = resolve_params(
            params,
            cart_mass=cart_mass,
            pole_mass=pole_mass,
            gravity=gravity,
            pole_length=pole_length,
            cart_friction=cart_friction,
            force_gain=force_gain,
        )
        self._task = resolve_task(task, track_limit, angle_limit)
        self._dt, self._substeps = check_timing(dt, substeps)
        if max_episode_steps is None:
            max_episode_steps = self._task.default_max_episode_steps
        self.max_episode_steps = check_integer("max_episode_steps", max_episode_steps)
        self.render_mode, self.metadata = render_settings(render_mode, self.metadata, self._dt)

        high = self._task.observation_high()
        self._high = high
        self._high_col = high[:, None]
        self.single_observation_space = spaces.Box(-high, high, shape=(4,), dtype=np.float64)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        self._k = motion_constants(self._params)
        self._h = self._dt / self._substeps
        n = self.num_envs
        # The state lives in the kernel as rows [x, θ, v, ω], each contiguous over envs.
        compiled = kernel == "numba" or (kernel == "auto" and compiled_kernel_available())
        self.kernel = "numba" if compiled else "numpy"
        kernel_type = CompiledRK4 if compiled else BatchRK4
        self._rk4: RK4Kernel = kernel_type(self._k, n, self._h, self._substeps)
        self._rk4.set_state(np.asarray(self._task.start_center, dtype=np.float64)[:, None])
        self._high_kernel = np.ascontiguousarray(high[list(STATE_ROWS)])
        self._steps = np.zeros(n, dtype=np.int64)
        self._prev_done = np.zeros(n, dtype=np.bool_)
        # Preallocated per-step buffers, and constants as 0-d arrays (a Python float operand
        # costs numpy about 1 µs more per call).
        self._u = np.empty(n)
        self._one, self._minus_one = np.array(1.0), np.array(-1.0)
        self._one_step = np.array(1, dtype=np.int64)
        self._max_steps = np.array(self.max_episode_steps, dtype=np.int64)

    # --- read-only views ----------------------------------------------------------------------
    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the true states, shape (num_envs, 4)."""
        return self._observation()

    @property
    def time(self) -> NDArray[np.float64]:
        """Simulated time of each env since its last reset [s], shape (num_envs,)."""
        return self._steps * self._dt

    # --- gymnasium API ------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Reset all envs; ``options={"state": ...}`` of shape (4,) or (num_envs, 4) sets starts."""
        super().reset(seed=seed)
        start = draw_start(self._task, options, self._high, self.np_random, self.num_envs)
        self._rk4.set_state(start.T)  # copied into the kernel, never the caller's array
        self._steps[:] = 0
        self._prev_done[:] = False
        return self._observation(), {}

    def _observation(self) -> NDArray[np.float64]:
        """A fresh (num_envs, 4) C-ordered copy of the kernel state, columns [x, v, θ, ω]."""
        obs = np.empty((self.num_envs, 4))
        x, th, v, w = self._rk4.state
        # one column at a time: a (4, n) → (n, 4) transposing copy takes numpy about 3× longer
        obs[:, 0] = x
        obs[:, 1] = v
        obs[:, 2] = th
        obs[:, 3] = w
        return obs

    def _actions(self, actions: ArrayLike) -> NDArray[np.float64]:
        n = self.num_envs
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numeric of shape ({n}, 1) or ({n},)") from None
        if a.shape == (n, 1):
            a = a[:, 0]
        elif a.shape != (n,):
            raise ValueError(f"actions must have shape ({n}, 1) or ({n},), got shape {a.shape}")
        # One reduction finds no NaN/inf in the common case; a non-finite sum (which finite
        # values near the float64 limit can also give) is checked element by element.
        if not math.isfinite(np.add.reduce(a)) and not np.isfinite(a).all():
            what = "NaN" if np.isnan(a).any() else "inf"
            raise ValueError(
                f"actions contain {what} (env indices {np.flatnonzero(~np.isfinite(a))[:10]})"
            )
        u = self._u
        np.minimum(a, self._one, out=u)
        np.maximum(u, self._minus_one, out=u)
        return u

    def step(
        self, actions: ArrayLike
    ) -> tuple[
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        dict[str, Any],
    ]:
        """Step every env by ``dt`` (envs done on the previous step are reset instead)."""
        u = self._actions(actions)
        obs = np.empty((self.num_envs, 4))
        failed = self._rk4.advance(u, self._high_kernel, obs)
        all_valid = failed == 0
        if not all_valid:  # those envs kept their last valid state
            outcome = self._rk4.outcome
            valid, finite = outcome == 0, outcome != 2
        new = self._rk4.state  # rows [x, θ, v, ω]
        x, th, v, w = new
        terminated, code = self._termination(x, th, None if all_valid else (valid, finite))
        reward = np.asarray(self._task.reward_at(x, v, th, w, u, np), dtype=np.float64)
        if reward.shape != (self.num_envs,):
            reward = np.broadcast_to(reward, (self.num_envs,)).copy()
        if all_valid:
            self._steps += self._one_step
        else:
            self._steps += valid
        truncated = self._steps >= self._max_steps

        # NEXT_STEP autoreset: envs that ended on the previous step start anew now.
        done = self._prev_done
        if done.any():
            k_done = int(done.sum())
            starts = self._task.initial_state(self.np_random, k_done)
            self._rk4.set_state(starts.T, done)
            obs[done] = starts
            self._steps[done] = 0
            reward[done] = 0.0
            terminated[done] = False
            truncated[done] = False
            if code is not None:
                code[done] = NONE
        self._prev_done = terminated | truncated
        reasons = (
            np.zeros(self.num_envs, dtype=_REASON_STRINGS.dtype)  # all ""
            if code is None
            else _REASON_STRINGS[code]
        )
        info = {"termination": reasons, "_termination": terminated}
        return obs, reward, terminated, truncated, info

    def _termination(
        self,
        x: NDArray[np.float64],
        th: NDArray[np.float64],
        failed: tuple[NDArray[np.bool_], NDArray[np.bool_]] | None,
    ) -> tuple[NDArray[np.bool_], NDArray[np.int8] | None]:
        """Terminated flags (a fresh array) and codes (None when no env terminated).

        ``failed`` is ``(valid, finite)`` when some env's step was not taken.
        """
        track, angle = self._task.violations(x, th)
        terminated = track if angle is False else track | angle  # a fresh array either way
        if failed is not None:
            valid, finite = failed
            terminated |= ~valid
        if not terminated.any():
            return terminated, None
        code = np.where(track, TRACK, np.where(angle, ANGLE, NONE)).astype(np.int8)
        if failed is not None:
            code[~valid & finite] = BOUNDS
            code[~finite] = NONFINITE
        return terminated, code

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        """One (H, W, 3) uint8 frame per env in ``"rgb_array"`` mode."""
        if self.render_mode is None:
            return None
        from pendulum_env.rendering import render_frame

        return tuple(render_frame(s, self._params, self._task.track_limit) for s in self.state)
