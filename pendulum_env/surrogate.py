r"""A Gymnasium env that steps a learned Koopman predictor instead of the physics.

:class:`KoopmanSurrogateEnv` is the one place where :mod:`pendulum_env` uses :mod:`koopman_models`.
The env steps the model exactly as ``PQEDMD.predict`` does, with the model's own step functions
(:func:`koopman_models.predict.rollout.linear_rollout`,
:class:`koopman_models.predict.relift.ReliftedStep`):
the lifted state ``z`` evolves as ``z ← A z + B u + u N z`` (``N = 0`` for a model linear in
``u``) and the env observes ``x̂ = C z`` (for a model with ``trig_mode="replace"``, ``C z`` gives
the embedded variables and the angle is recovered by ``atan2``, kept continuous like the real
env's θ). Everything the agent sees besides the dynamics
is the real task's: the same observation and action spaces, and reward, termination and start
distribution from the same :class:`pendulum_env.tasks.Task` object (one definition for both envs).

Re-lifting (``relift=True``)
    ``relift=None`` (default) follows the model's ``predictor``. Lifted (``relift=False``): the
    lifted state runs freely (the model's open-loop prediction, equal to
    ``model.predict(x0, u, predictor="lifted")``). Re-lifted (``relift=True``): each step starts
    from the re-lifted state, so the env is the model's re-lifted predictor
    ``x̂⁺ = rec(C [(A + u N) Ψ(clip(x̂)) + B u])`` (:mod:`koopman_models.predict.relift`), equal to
    ``model.predict(x0, u, predictor="relifted")``, including the clipping of the scaled
    variables to the model's box widened by ``relift_margin`` (the model's by default; None: no
    clipping): the lifted modes that are functions of the state (products, spurious modes) then
    stay consistent with it, as they do for a controller that re-lifts its measurement, and the
    observations are bounded by construction.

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

Data domain (``data_margin``)
    With ``data_margin=μ`` (default None: off) a state ``x̂`` whose scaled embedded variables
    leave the model's data box widened by ``μ`` × its width on each side (the box the
    re-lifted predictor clips to with ``relift_margin=μ``) also ends the episode, with
    ``info["termination"] = "outside_data"``: the agent is kept where the model was fitted,
    as MOReL's HALT state does (Kidambi et al., NeurIPS 2020). Measured on the balance task:
    PPO trained on the re-lifted surrogate of 1000 or 5000 real steps of upright data balanced
    there for the whole episode on 10 of 10 units, but left the real track on 8 of them: that
    data spans about ±0.25 m of the ±0.5 m track and the re-lifted step clips ``x`` to
    ±0.26-0.35 m, so the surrogate's cart never reaches the track end
    (``scripts/rl_surrogate_gap.py``). With ``data_margin=0.25`` all 10 balance the plant.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from koopman_models.io.loading import load_model
from koopman_models.params import check_relift_margin
from koopman_models.predict.relift import ReliftedStep, StepLifter
from koopman_models.predict.rollout import linear_rollout
from pendulum_env.dynamics import CartPendulumParams, wrap_angle
from pendulum_env.env_setup import (
    ActionBox,
    TaskViews,
    command_from_action,
    draw_start,
    render_settings,
    resolve_task,
    warn_step_after_termination,
)
from pendulum_env.tasks import REASONS, Task
from pendulum_env.validation import check_integer
from pendulum_env.views import copied_view

__all__ = ["DEFAULT_MAX_LIFTED_NORM", "KoopmanSurrogateEnv"]

#: Max-norm of the lifted state beyond which the rollout counts as diverged. The observables are
#: scaled to O(1) on the training data (``|ψ| ≲ 10`` there for degrees up to 5), so 1e6 is far
#: outside anything meaningful while still far below float overflow.
DEFAULT_MAX_LIFTED_NORM = 1.0e6


class KoopmanSurrogateEnv(TaskViews, gym.Env[NDArray[np.float64], NDArray[np.float32]]):
    """Cart-pendulum task on a learned predictor ``z⁺ = A z + B u + u N z``, ``x̂ = C z``.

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
    relift : bool or None
        Step the re-lifted predictor (module docstring); None: as the model's ``predictor``.
    relift_margin : float or None or "model"
        Clipping margin of the re-lifted step (default: the model's ``relift_margin``).
    data_margin : float, optional
        End an episode when ``x̂`` leaves the model's data box widened by this fraction of its
        width (module docstring, "Data domain"); None: never.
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
        relift: bool | None = None,
        relift_margin: float | str | None = "model",
        data_margin: float | None = None,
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
        if relift is None:
            relift = getattr(self.model, "predictor", "lifted") == "relifted"
        self.relift = bool(relift)
        steps = (
            self._task.default_max_episode_steps if max_episode_steps is None else max_episode_steps
        )
        self.max_episode_steps = check_integer("max_episode_steps", steps)
        self.params = CartPendulumParams() if params is None else params
        self._dt = float(self.model.dt_)
        self.render_mode, self.metadata = render_settings(render_mode, self.metadata, self._dt)
        self._A = np.asarray(self.model.A, dtype=np.float64)
        self._B = np.asarray(self.model.B, dtype=np.float64)
        self._N = np.asarray(getattr(self.model, "N", np.zeros((1, *self._A.shape))), float)
        self._C = np.asarray(self.model.C, dtype=np.float64)
        d = self._A.shape[0]
        # One call of the model's rollout per step; output rows [z; C z] (identity rows exact).
        self._zc = np.vstack([np.eye(d), self._C])
        self._relifter: ReliftedStep | None = None
        if self.relift:
            m = self.model
            box = m.relift_box(relift_margin)
            lifter = StepLifter(m.embedding_, m.scaling_, m.basis_, box)
            self._relifter = ReliftedStep(lifter, self._A, self._B, self._N, self._C)
        self._e = np.zeros((0, 1))  # embedded variables of the re-lifted step
        self.data_margin = check_relift_margin(data_margin, name="data_margin")
        self._domain: tuple[StepLifter, NDArray[np.float64]] | None = None
        if self.data_margin is not None:
            m = self.model
            box = m.relift_box(self.data_margin)
            if box is None:
                raise ValueError("data_margin needs a model that records its data range (t_range_)")
            self._domain = (StepLifter(m.embedding_, m.scaling_, m.basis_, None), box)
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
    state = copied_view("_x", "A copy of the recovered state ``x̂``.")
    lifted_state = copied_view("_z", "A copy of the lifted state ``z``.")

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._steps * self._dt

    # --- recovery -------------------------------------------------------------------------------
    def _recover(
        self, z: NDArray[np.float64], previous: NDArray[np.float64], y: Any = None
    ) -> NDArray[np.float64]:
        """``x̂`` from ``y = C z``; in replace mode via the embedding inverse, angles near
        ``previous``."""
        y = self._C @ z if y is None else y
        if not self._replace:
            return np.asarray(y, dtype=np.float64)
        x = np.asarray(self.model.embedding_.inverse(y, unwrap=False), dtype=np.float64)
        return self._continuous(x, previous)

    def _continuous(
        self, x: NDArray[np.float64], previous: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        for i in self._angles:  # continuous angle, as np.unwrap does along a trajectory
            x[i] = previous[i] + wrap_angle(float(x[i] - previous[i]))
        return x

    def _lifted_step(self, u: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(z⁺, x̂⁺)`` of the lifted predictor (the model's rollout, one step)."""
        uu = np.full((1, 1, 1), u)
        out = linear_rollout(self._z[None], uu, self._A, self._B, self._zc, self._N)[0, 1]
        d = self._A.shape[0]
        z = out[:d]
        ok = np.all(np.isfinite(z))
        x = self._recover(z, self._x, out[d:]) if ok else np.full(4, np.nan)
        return z, x

    def _relifted_step(self, u: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Ψ(clip(x̂⁺)), x̂⁺)`` of the model's re-lifted predictor (one step); keeps ``e``."""
        assert self._relifter is not None
        y, e = self._relifter.step(self._e, np.full((1, 1), u))
        self._e_next = e
        x = np.asarray(self._relifter.states(y)[:, 0], dtype=np.float64)
        if self._replace:
            x = self._continuous(x, self._x)
        with np.errstate(all="ignore"):
            z = np.asarray(self._relifter.lifter(e)[:, 0], dtype=np.float64)
        return z, x

    def _inside_data(self, x: NDArray[np.float64]) -> bool:
        """Whether the scaled embedded variables of ``x`` are inside the data-domain box."""
        assert self._domain is not None
        lifter, box = self._domain
        t = lifter.scale[:, 0] * lifter.embedded(x[:, None])[:, 0] + lifter.offset[:, 0]
        return bool(np.all((t >= box[0]) & (t <= box[1])))

    # --- gymnasium API --------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Draw the start as the real task does (or take ``options["state"]``) and lift it."""
        super().reset(seed=seed)
        start = draw_start(self._task, options, self._high, self.np_random)
        if self._relifter is not None:  # x̂_0 = x_0, as predict
            self._e = self._relifter.start(np.asarray(start, dtype=np.float64)[None])
            self._z = np.asarray(self._relifter.lifter(self._e)[:, 0], dtype=np.float64)
            self._x = np.asarray(start, dtype=np.float64).copy()
        else:
            self._z = np.asarray(self.model.lift(start), dtype=np.float64)
            x = self._recover(self._z, start)
            self._x = np.clip(x, -self._high, self._high) if np.all(np.isfinite(x)) else start
        self._steps = 0
        self._terminated = False
        return self._x.copy(), {"state": self._x.copy()}

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        """One step of the model's predictor; reward and termination of the task at ``x̂``."""
        u = command_from_action(action)
        if self._terminated:
            warn_step_after_termination()
        with np.errstate(all="ignore"):
            z, x = self._relifted_step(u) if self._relifter is not None else self._lifted_step(u)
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
            if self._relifter is not None:
                self._e = self._e_next
            self._steps += 1
            term, code = self._task.termination(x)
            terminated = bool(term)
            if terminated:
                info["termination"] = REASONS[int(code)]
            elif self._domain is not None and not self._inside_data(x):
                terminated = True
                info["termination"] = "outside_data"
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
