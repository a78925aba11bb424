"""Tasks of the cart-pendulum: start distribution, reward and termination, written once.

A task works on state arrays, never on env objects, so that the single env, the vector env and a
surrogate env that steps a learned model share the same definitions (written once, here).

Two layers:

hooks (:meth:`Task.reward_at`, :meth:`Task.violations`)
    hold the actual formulas, on the state's components ``x, v, θ, ω`` (floats or equally
    shaped arrays), using only arithmetic, comparisons and ``xp.cos`` (``xp`` is :mod:`math` or
    :mod:`numpy`). The single env calls them on Python floats (its fast path, without numpy's
    per-call overhead), the vector env on arrays over envs. A new task overrides these two.
batched methods (:meth:`Task.reward`, :meth:`Task.termination`, :meth:`Task.initial_state`)
    take ``(..., 4)`` state arrays; the surrogate env and analysis code use them.

Termination codes (``int8`` arrays) and the strings the envs put in ``info["termination"]``:

===== ============= ==========================================================================
code  reason        meaning
===== ============= ==========================================================================
0     ``""``        not terminated
1     ``"track"``   ``|x| > track_limit`` (every task)
2     ``"angle"``   ``|wrap(θ)| > angle_limit`` (balance only)
3     ``"nonfinite"`` the state stopped being finite
4     ``"bounds"``  a velocity (or x, θ) left the observation bounds below
===== ============= ==========================================================================
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import HANGING_STATE, TRACK_LIMIT
from pendulum_env.dynamics import wrap_angle
from pendulum_env.validation import check_positive

__all__ = [
    "MAX_ANGLE",
    "MAX_ANGULAR_SPEED",
    "MAX_SPEED",
    "REASONS",
    "BalanceTask",
    "IdentificationTask",
    "SwingUpTask",
    "Task",
    "make_task",
]

#: ``info["termination"]`` strings indexed by termination code.
REASONS: tuple[str, ...] = ("", "track", "angle", "nonfinite", "bounds")
NONE, TRACK, ANGLE, NONFINITE, BOUNDS = range(5)

#: Observation bound on the cart speed [m/s]. With Table 1 parameters the motor's terminal speed is
#: G/μx ≈ 1.1 m/s and the cart cannot exceed ~4 m/s inside ±0.5 m, so this bound is only reached
#: with unusual parameters or start states; the envs then terminate with reason ``"bounds"``.
MAX_SPEED = 20.0
#: Observation bound on the angular speed [rad/s] (falling from upright gives ~11 rad/s at the
#: bottom; 100 rad/s is 16 turns per second).
MAX_ANGULAR_SPEED = 100.0
#: Observation bound on the continuous (unwrapped) angle [rad], about 1600 turns: at the angular
#: speed bound that takes 100 s, ten times the longest registered episode. Finite so the env
#: checkers accept the box; the float spacing of θ there (2e-12 rad) is still negligible.
MAX_ANGLE = 1.0e4

_HANGING = HANGING_STATE


def _check_angle_limit(value: Any) -> float:
    limit = check_positive("angle_limit", value)
    if limit > math.pi:
        raise ValueError(f"angle_limit must be <= π rad, got {value!r}")
    return limit


class Task:
    """Base class: the cart leaving the track terminates; subclasses set start and reward.

    Parameters
    ----------
    track_limit : float
        Half-length of the usable track [m]; ``|x| > track_limit`` terminates.
    """

    name: ClassVar[str] = "task"
    #: Registered episode length (steps) of the task's env id, used by TimeLimit and the vector env.
    default_max_episode_steps: ClassVar[int] = 500
    #: Half-widths [x, v, θ, ω] of the uniform start noise around :attr:`start_center`.
    start_center: ClassVar[tuple[float, float, float, float]] = _HANGING
    start_noise: ClassVar[tuple[float, float, float, float]] = (0.0, 0.0, 0.0, 0.0)

    def __init__(self, track_limit: float = TRACK_LIMIT) -> None:
        self.track_limit = check_positive("track_limit", track_limit)

    # --- the hooks: the formulas, generic over floats/arrays (xp is math or numpy) -----------
    def reward_at(self, x: Any, v: Any, th: Any, w: Any, u: Any, xp: ModuleType) -> Any:
        """Reward of a step that ends at the state ``(x, v, θ, ω)`` with the command ``u``.

        Parameters
        ----------
        x, v, th, w : float or ndarray
            Components of the state after the step: [m], [m/s], [rad] (continuous), [rad/s].
        u : float or ndarray
            The (clipped) normalized command of the step.
        xp : module
            :mod:`math` for floats (the single env), :mod:`numpy` for arrays; only ``xp.cos``
            may be used, besides arithmetic.

        Returns
        -------
        float or ndarray
            A float for floats; for arrays, an array broadcastable to the batch shape.
        """
        raise NotImplementedError

    def violations(self, x: Any, th: Any) -> tuple[Any, Any]:
        """``(track, angle)`` violation flags of a finite state, from ``x`` [m] and ``θ`` [rad].

        Booleans for floats, boolean arrays for arrays; ``angle`` may be a plain ``False`` for a
        task without an angle limit. The single env terminates with reason ``"track"`` before
        ``"angle"``.
        """
        return abs(x) > self.track_limit, False

    # --- batched public API ----------------------------------------------------------------
    def observation_high(self) -> NDArray[np.float64]:
        """Upper bounds of the observation box (the lower ones are their negatives).

        ``x``: twice the track limit, far more than the cart can overshoot the limit within one
        step; ``v``, ``θ``, ``ω``: :data:`MAX_SPEED`, :data:`MAX_ANGLE` (θ is continuous, so only
        a large bound makes sense), :data:`MAX_ANGULAR_SPEED`.
        """
        return np.array([2.0 * self.track_limit, MAX_SPEED, MAX_ANGLE, MAX_ANGULAR_SPEED])

    def initial_state(self, rng: np.random.Generator, n: int | None = None) -> NDArray[np.float64]:
        """Draw start states: shape (4,) when ``n`` is None, else (n, 4)."""
        center = np.asarray(self.start_center)
        noise = np.asarray(self.start_noise)
        size = (4,) if n is None else (int(n), 4)
        if not noise.any():
            return np.broadcast_to(center, size).copy()
        return center + rng.uniform(-noise, noise, size=size)

    def reward(
        self, state: ArrayLike, action: ArrayLike, next_state: ArrayLike
    ) -> NDArray[np.float64]:
        """Reward of the transition ``state --action--> next_state``, batched over leading axes.

        ``action`` has shape (...) or (..., 1); the rewards here depend on the action and the
        next state only (``state`` is accepted for generality).
        """
        s = np.asarray(next_state, dtype=np.float64)
        u = np.asarray(action, dtype=np.float64)
        if u.ndim == s.ndim and u.shape[-1:] == (1,):
            u = u[..., 0]
        r = self.reward_at(s[..., 0], s[..., 1], s[..., 2], s[..., 3], u, np)
        return np.broadcast_to(r, np.broadcast_shapes(s.shape[:-1], u.shape)).astype(np.float64)

    def termination(self, state: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.int8]]:
        """Terminated flags and codes (see :data:`REASONS`) of states ``(..., 4)``.

        Precedence: ``nonfinite`` > ``track`` > ``angle``.
        """
        s = np.asarray(state, dtype=np.float64)
        finite = np.isfinite(s).all(axis=-1)
        with np.errstate(invalid="ignore"):
            track, angle = self.violations(s[..., 0], s[..., 2])
        code = np.where(
            ~finite, NONFINITE, np.where(track, TRACK, np.where(angle, ANGLE, NONE))
        ).astype(np.int8)
        return code != NONE, code

    def __repr__(self) -> str:
        return f"{type(self).__name__}(track_limit={self.track_limit})"


class IdentificationTask(Task):
    """Excitation and identification: start hanging at rest, reward = − quadratic cost to upright.

    ``r = −(qx x² + qv v² + qθ wrap(θ)² + qω ω² + r_u u²)`` at the next state, with weights
    ``state_weights = (qx, qv, qθ, qω)`` and ``action_weight = r_u``. Start: exactly
    ``[0, 0, π, 0]``. Ends only when the cart leaves the track.
    """

    name = "identification"
    default_max_episode_steps = 500
    start_center = _HANGING

    def __init__(
        self,
        track_limit: float = TRACK_LIMIT,
        state_weights: tuple[float, float, float, float] = (1.0, 0.1, 1.0, 0.1),
        action_weight: float = 0.01,
    ) -> None:
        super().__init__(track_limit)
        q = tuple(float(w) for w in state_weights)
        if len(q) != 4 or not all(math.isfinite(w) and w >= 0.0 for w in (*q, action_weight)):
            raise ValueError("state_weights (4 values) and action_weight must be finite and >= 0")
        self.state_weights = q
        self.action_weight = float(action_weight)
        weights = (*q, self.action_weight)
        # Floats for math; 0-d arrays for numpy, which takes ~1 µs longer per Python-float operand.
        self._weights = {math: weights, np: tuple(np.array(c) for c in weights)}

    def reward_at(self, x: Any, v: Any, th: Any, w: Any, u: Any, xp: ModuleType) -> Any:
        qx, qv, qt, qw, ru = self._weights.get(xp, self._weights[math])
        t = wrap_angle(th)
        return -(qx * x * x + qv * v * v + qt * t * t + qw * w * w + ru * u * u)


class BalanceTask(Task):
    """Balance: start near upright, reward 1 per step, end when the rod falls or the cart leaves.

    Start: uniform in ``±(0.05 m, 0.05 m/s, 0.05 rad, 0.05 rad/s)`` around ``[0, 0, 0, 0]``.
    Terminates when ``|wrap(θ)| > angle_limit`` or ``|x| > track_limit``.

    Parameters
    ----------
    track_limit : float
        [m].
    angle_limit : float
        [rad], in (0, π].
    """

    name = "balance"
    default_max_episode_steps = 1000
    start_center = (0.0, 0.0, 0.0, 0.0)
    start_noise = (0.05, 0.05, 0.05, 0.05)

    def __init__(self, track_limit: float = TRACK_LIMIT, angle_limit: float = 0.5) -> None:
        super().__init__(track_limit)
        self.angle_limit = _check_angle_limit(angle_limit)

    def reward_at(self, x: Any, v: Any, th: Any, w: Any, u: Any, xp: ModuleType) -> Any:
        return 1.0 + 0.0 * x  # keeps the batch shape for arrays, a float for floats

    def violations(self, x: Any, th: Any) -> tuple[Any, Any]:
        return abs(x) > self.track_limit, abs(wrap_angle(th)) > self.angle_limit

    def __repr__(self) -> str:
        return f"BalanceTask(track_limit={self.track_limit}, angle_limit={self.angle_limit})"


class SwingUpTask(Task):
    """Swing-up: start hanging with small noise, reward for being upright and centred.

    ``r = ½(1 + cos θ) − ¼ (x / track_limit)²``: 1 upright at the centre, 0 hanging at the centre,
    never below −1 inside the observation bounds. Start: uniform in
    ``±(0.01 m, 0.01 m/s, 0.05 rad, 0.05 rad/s)`` around ``[0, 0, π, 0]``. Ends only when the cart
    leaves the track.
    """

    name = "swingup"
    default_max_episode_steps = 1000
    start_center = _HANGING
    start_noise = (0.01, 0.01, 0.05, 0.05)

    def reward_at(self, x: Any, v: Any, th: Any, w: Any, u: Any, xp: ModuleType) -> Any:
        xn = x / self.track_limit
        return 0.5 * (1.0 + xp.cos(th)) - 0.25 * xn * xn


TASKS: dict[str, type[Task]] = {
    cls.name: cls for cls in (IdentificationTask, BalanceTask, SwingUpTask)
}


def make_task(name: str | Task, **kwargs: Any) -> Task:
    """Build a task by name (``"identification"``, ``"balance"``, ``"swingup"``).

    A :class:`Task` instance is returned unchanged (``kwargs`` must then be empty). Keywords are
    passed to the task's constructor; ``angle_limit`` is accepted (and ignored) for tasks
    without an angle limit, so envs can forward it uniformly, but it must still be a valid
    limit (finite, in (0, π]).
    """
    if isinstance(name, Task):
        if kwargs:
            raise ValueError(f"cannot apply {sorted(kwargs)} to an already built task {name!r}")
        return name
    try:
        cls = TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; expected one of {sorted(TASKS)}") from None
    if cls is not BalanceTask and "angle_limit" in kwargs:
        limit = kwargs.pop("angle_limit")
        try:  # ignored by this task, but a value no task could take is an error
            _check_angle_limit(limit)
        except ValueError as exc:
            raise ValueError(f"{exc} (the {name} task has no angle limit)") from None
    return cls(**kwargs)
