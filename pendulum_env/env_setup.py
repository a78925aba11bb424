"""What the single, vector and surrogate envs share: argument resolution, action and start checks.

One definition each, so that the three envs accept and refuse the same things with the same
messages:

- :func:`resolve_params`, :func:`resolve_task`, :func:`check_timing`, :func:`render_settings`:
  constructor arguments;
- :class:`ActionBox`, :func:`command_from_action`, :func:`action_error`: the action
  ``u ∈ [−1, 1]`` of one env;
- :func:`start_option`, :func:`check_start_state`: ``reset(options={"state": ...})``;
- :func:`warn_step_after_termination`: gymnasium's warning for a step after the end;
- :class:`TaskViews` / :class:`SimulatorViews`: the read-only properties of every env / of
  the two physics envs; :func:`draw_start`: the start state of a ``reset``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DT
from pendulum_env.dynamics import CartPendulumParams
from pendulum_env.tasks import Task, make_task
from pendulum_env.validation import check_integer
from pendulum_env.views import read_only

__all__ = [
    "ActionBox",
    "SimulatorViews",
    "TaskViews",
    "action_error",
    "check_start_state",
    "check_timing",
    "command_from_action",
    "draw_start",
    "render_settings",
    "resolve_params",
    "resolve_task",
    "start_option",
    "warn_step_after_termination",
]


def resolve_params(
    params: CartPendulumParams | None, **individual: float | None
) -> CartPendulumParams:
    """Combine a ``params`` object with individual keywords (``None`` = not given).

    Raises ``ValueError`` if an individual keyword contradicts ``params``.
    """
    given = {k: v for k, v in individual.items() if v is not None}
    if params is None:
        return CartPendulumParams(**given)
    if not isinstance(params, CartPendulumParams):
        raise TypeError(f"params must be a CartPendulumParams, got {type(params).__name__}")
    clash = {k: v for k, v in given.items() if float(v) != getattr(params, k)}
    if clash:
        raise ValueError(
            f"individual parameters {clash} contradict params={params}; give one or the other"
        )
    return params


def resolve_task(task: str | Task, track_limit: float | None, angle_limit: float | None) -> Task:
    """Build the task from a name or check a given Task object against the limit keywords."""
    if isinstance(task, Task):
        if track_limit is not None and float(track_limit) != task.track_limit:
            raise ValueError(
                f"track_limit={track_limit} contradicts task.track_limit={task.track_limit}"
            )
        if angle_limit is not None and float(angle_limit) != getattr(task, "angle_limit", None):
            raise ValueError(f"angle_limit={angle_limit} does not apply to {task!r}")
        return task
    kwargs: dict[str, float] = {}
    if track_limit is not None:
        kwargs["track_limit"] = track_limit
    if angle_limit is not None:
        kwargs["angle_limit"] = angle_limit
    return make_task(task, **kwargs)


def check_timing(dt: float, substeps: int) -> tuple[float, int]:
    """Validate ``dt`` [s] and ``substeps``; return them as (float, int)."""
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite positive number of seconds, got {dt!r}")
    return dt, check_integer("substeps", substeps)


def render_settings(
    render_mode: str | None, metadata: dict[str, Any], dt: float
) -> tuple[str | None, dict[str, Any]]:
    """An env's ``render_mode`` and ``metadata`` from the class ``metadata``.

    ``render_mode`` must be ``None`` or one of ``metadata["render_modes"]`` (else ``ValueError``);
    the metadata gets ``render_fps`` = 1/dt when ``dt`` [s] is not the default.
    """
    modes = metadata["render_modes"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
    if dt != DT:
        metadata = {**metadata, "render_fps": round(1.0 / dt)}
    return render_mode, metadata


def action_error(action: Any) -> ValueError:
    """The ValueError for an action that is not one finite number of shape (1,) or ()."""
    try:
        if action is None:  # a float cast would turn it into NaN
            raise TypeError
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        return ValueError(f"action must be a number or an array of shape (1,), got {action!r}")
    if a.shape not in ((1,), ()):
        return ValueError(f"action must have shape (1,) (or be a scalar), got shape {a.shape}")
    if np.isnan(a).any():
        return ValueError(f"action contains NaN: {action!r}")
    return ValueError(f"action contains inf: {action!r}")


def command_from_action(action: Any) -> float:
    """The motor command ``u`` of one env's action: a finite number, clipped to [−1, 1].

    Shape ``(1,)`` (the action space's) or a scalar; NaN, inf or another shape raise the
    :func:`action_error`. An ndarray of shape (1,), as ``action_space.sample()`` and agents
    give, takes a fast path (a float read, no array conversion).
    """
    if type(action) is np.ndarray and action.shape == (1,):
        u = float(action[0])
    else:
        try:
            if action is None:  # a float cast would turn it into NaN
                raise TypeError
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise action_error(action) from None
        if a.shape not in ((1,), ()):
            raise action_error(action)
        u = float(a.reshape(()))
    if not -1.0 <= u <= 1.0:  # also catches NaN
        if not math.isfinite(u):
            raise action_error(action)
        u = 1.0 if u > 1.0 else -1.0  # documented clipping
    return u


class ActionBox(spaces.Box):
    """``Box(-1, 1, (1,), float32)`` whose ``sample()`` skips Box's general-case bookkeeping.

    ``Box.sample`` costs ~18 µs, more than a whole env step; this one draws the same numbers from
    the same generator (``uniform(low, high)`` then a float32 cast, as Box does for a bounded float
    box) in ~2 µs.
    """

    def __init__(self) -> None:
        super().__init__(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def sample(self, mask: None = None, probability: None = None) -> NDArray[np.float32]:
        if mask is not None or probability is not None:
            return super().sample(mask, probability)
        return self.np_random.uniform(-1.0, 1.0, size=(1,)).astype(np.float32)


def warn_step_after_termination() -> None:
    """Warn, as gymnasium's env checker does, that ``step()`` follows ``terminated=True``.

    The step is still taken (what it returns is undefined by gymnasium's API); the envs only
    warn, once per call, until the next ``reset()``.
    """
    gym.logger.warn(
        "You are calling 'step()' even though this environment has already returned "
        "terminated = True. You should always call 'reset()' once you receive "
        "'terminated = True' -- any further steps are undefined behavior."
    )


class TaskViews:
    """Read-only views of every env of the package (single, vector, surrogate): each sets
    ``_task`` and ``_dt`` in its constructor."""

    _task: Task
    _dt: float

    task = read_only("_task", "The task: start distribution, reward, termination (shared by all).")
    dt = read_only("_dt", "Time step [s].")

    @property
    def track_limit(self) -> float:
        """Half travel of the track [m]."""
        return self._task.track_limit


class SimulatorViews(TaskViews):
    """The views of a physics env (single or vector), which also sets ``_params`` and
    ``_substeps``."""

    _params: CartPendulumParams
    _substeps: int

    params = read_only("_params", "Physical parameters (frozen).")
    substeps = read_only("_substeps", "RK4 sub-steps per ``dt``.")


def start_option(options: Mapping[str, Any] | None) -> Any:
    """``options["state"]`` of a ``reset`` call, or ``None`` (other keys are ignored).

    Raises ``ValueError`` when ``options`` is neither ``None`` nor a mapping.
    """
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise ValueError(
            f"options must be a dict (e.g. {{'state': [x, v, theta, omega]}}) or None, "
            f"got {type(options).__name__} {options!r}"
        )
    return options.get("state")


def check_start_state(
    state: ArrayLike, high: NDArray[np.float64], num_envs: int | None = None
) -> NDArray[np.float64]:
    """A start state from ``reset(options={"state": ...})``, checked; a new array.

    Parameters
    ----------
    state : array_like, shape (4,) or (num_envs, 4)
        ``[x, v, θ, ω]`` (one state for all envs, or one per env of a vector env).
    high : ndarray, shape (4,)
        Upper bounds of the (symmetric) observation box.
    num_envs : int, optional
        For a vector env: the result then has shape ``(num_envs, 4)``.

    Raises
    ------
    ValueError
        When the state is not numeric, of another shape, not finite or outside the box.
    """
    try:
        s = np.array(state, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"options['state'] must be 4 numbers, got {state!r}") from None
    shapes = [(4,)] if num_envs is None else [(4,), (num_envs, 4)]
    if s.shape not in shapes:
        want = " or ".join(str(shape) for shape in shapes)
        raise ValueError(f"options['state'] must have shape {want}, got shape {s.shape}")
    if not np.isfinite(s).all():
        raise ValueError(f"options['state'] must be finite, got {s}")
    if (np.abs(s) > high).any():
        raise ValueError(f"options['state'] {s} is outside the observation space [{-high}, {high}]")
    if num_envs is not None and s.shape == (4,):
        s = np.broadcast_to(s, (num_envs, 4)).copy()
    return s


def draw_start(
    task: Task,
    options: Mapping[str, Any] | None,
    high: NDArray[np.float64],
    rng: np.random.Generator,
    num_envs: int | None = None,
) -> NDArray[np.float64]:
    """The start of a ``reset``: ``options["state"]`` checked, else drawn from the task.

    Shape ``(4,)``, or ``(num_envs, 4)`` for a vector env.
    """
    requested = start_option(options)
    if requested is not None:
        return check_start_state(requested, high, num_envs)
    return task.initial_state(rng, num_envs)
