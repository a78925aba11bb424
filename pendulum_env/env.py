"""The single cart-pendulum Gymnasium environment."""

from __future__ import annotations

import math
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from pendulum_env.constants import DT
from pendulum_env.dynamics import CartPendulumParams, motion_constants, rk4_components
from pendulum_env.env_setup import (
    ActionBox,
    SimulatorViews,
    check_timing,
    command_from_action,
    draw_start,
    render_settings,
    resolve_params,
    resolve_task,
    warn_step_after_termination,
)
from pendulum_env.tasks import Task

__all__ = ["DEFAULT_SUBSTEPS", "CartPendulumEnv"]

# RK4 sub-steps per dt = 0.01 s: the fewest that meet two criteria, measured (the tests
# in tests/test_dynamics.py repeat both checks with the default):
# - 5 s from hanging at rest under u = A sin(ωt + φ) held over each dt, against solve_ivp (DOP853,
#   rtol = atol = 1e-12, same zero-order hold); max error per state / max |state| over a grid
#   A ∈ {0.3, 0.5, 0.7, 1}, ω ∈ {π, 2π, 3π}, φ ∈ {0, 2, 4}:
#   substeps=1: ≤ 7.9e-7 (worst: ω, at A = 0.3-0.5, ω = π), 2: ≤ 4.9e-8, 3: ≤ 9.8e-9.
# - energy drift max|E(t) − E(0)| / |E(0)| over 10 s, cart_friction = 0, u = 0:
#   small swing (θ0 = π − 0.1):            1: 1.7e-9,  2: 5.3e-11
#   swing from θ0 = 0.3 to −0.3 and back:  1: 5.4e-7,  2: 2.1e-8
#   over the top from hanging, ω0 = 11/12/13 rad/s: 1: 5.2e-7 / 6.8e-7 / 8.6e-7
#   over the top from hanging, ω0 = 14 rad/s: 1: 1.07e-6, 2: 4.5e-8
# So one sub-step meets 1e-6 (by 1.3-2x) for everything up to ~13 rad/s, i.e. all the motion the
# tasks produce at Table 1 parameters, and costs half of two; pass substeps=2 for a 20x margin.
DEFAULT_SUBSTEPS = 1


class CartPendulumEnv(SimulatorViews, gym.Env[NDArray[np.float64], NDArray[np.float32]]):
    r"""Cart-pendulum: a point mass on a rod, hinged on a cart driven by a motor along a track.

    ## Description

    The cart-pendulum rig of the paper (Table 1 parameters): a cart of mass ``M`` on a rail with
    viscous friction ``μx``, pushed by a motor of gain ``G``, carries a rod of length ``l`` with a
    point mass ``m`` at its end. The equations of motion are the Lagrangian ones of the project's
    DESIGN.md (see :mod:`pendulum_env.dynamics`), integrated by a fixed-step RK4 with ``substeps``
    sub-steps per ``dt``, the action held constant over each ``dt``. ``θ = 0`` is upright,
    ``θ = π`` hangs down; the bob sits at ``(x + l sin θ, l cos θ)``, so pushing the cart towards
    +x tips an upright rod towards −θ. Three tasks share the physics:

    | id | task | purpose |
    |----|------|---------|
    | `pendulum_env/CartPendulum-v0` | `"identification"` | excitation and system identification |
    | `pendulum_env/CartPendulumBalance-v0` | `"balance"` | keep the rod upright |
    | `pendulum_env/CartPendulumSwingUp-v0` | `"swingup"` | swing the rod up and hold it |

    ## Action Space

    `Box(-1, 1, (1,), float32)`: the normalized motor command ``u`` (the paper's "voltage"); the
    force on the cart is ``F = G·u − μx·v`` [N]. A finite action outside [−1, 1] is clipped to it;
    an action with NaN or inf raises ``ValueError``. Shape `(1,)` is expected; a scalar (shape
    `()`, e.g. a Python float) is accepted too; any other shape raises ``ValueError``.

    ## Observation Space

    `Box((4,), float64)`, the true state:

    | Num | Observation      | Unit  | Min                 | Max                |
    |-----|------------------|-------|---------------------|--------------------|
    | 0   | cart position x  | m     | −2·track_limit      | 2·track_limit      |
    | 1   | cart velocity v  | m/s   | −20                 | 20                 |
    | 2   | rod angle θ      | rad   | −1e4                | 1e4                |
    | 3   | angular vel. ω   | rad/s | −100                | 100                |

    θ is continuous (not wrapped: a rod that turns over keeps counting), hence only a large bound
    (about 1600 turns); reward and termination use it wrapped to (−π, π]. The episode ends at
    ``|x| > track_limit``, well inside the x bound; the velocity bounds are far above what the rig
    reaches (motor terminal speed G/μx ≈ 1.1 m/s). A step that would leave the box, or make the
    state non-finite, is not taken: the episode terminates and the last valid state is returned,
    so an observation is always inside the space.

    ## Rewards

    | task | reward per step (at the state after the step, u the clipped action) |
    |------|-----------------------------------------------------------------------|
    | identification | ``−(x² + 0.1 v² + wrap(θ)² + 0.1 ω² + 0.01 u²)`` (quadratic cost) |
    | balance | ``+1`` (including the terminating step) |
    | swingup | ``½(1 + cos θ) − ¼ (x / track_limit)²`` (1 upright and centred, 0 hanging) |

    ## Starting State

    | task | start (uniform noise half-widths on [x, v, θ, ω]) |
    |------|---------------------------------------------------|
    | identification | exactly hanging at rest, ``[0, 0, π, 0]`` |
    | balance | ``[0, 0, 0, 0]`` ± (0.05, 0.05, 0.05, 0.05) |
    | swingup | ``[0, 0, π, 0]`` ± (0.01, 0.01, 0.05, 0.05) |

    ``reset(options={"state": [x, v, θ, ω]})`` starts from the given state instead (it must be
    finite and inside the observation space); other option keys are ignored.

    ## Episode End

    | condition | kind | `info["termination"]` | tasks |
    |-----------|------|------------------------|-------|
    | ``|x| > track_limit`` | termination | `"track"` | all |
    | ``|wrap(θ)| > angle_limit`` | termination | `"angle"` | balance |
    | the state would become non-finite | termination | `"nonfinite"` | all |
    | the state would leave the observation bounds | termination | `"bounds"` | all |
    | 500 / 1000 / 1000 steps | truncation (TimeLimit) | – | ident. / balance / swingup |

    Truncation comes only from gymnasium's `TimeLimit`, i.e. `max_episode_steps` at registration
    (overridable with `gym.make(..., max_episode_steps=...)`); the env itself never truncates.
    `info` always carries `"state"`, a copy of the true state. Tasks are defined in
    :mod:`pendulum_env.tasks` and shared with the vector env (and any surrogate env).

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import pendulum_env
    >>> env = gym.make("pendulum_env/CartPendulumBalance-v0", pole_length=0.4)
    >>> obs, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.1, 0.0]})

    ```

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | `task` | str or Task | `"identification"` | a task name (table above) or a `Task` |
    | `params` | CartPendulumParams | None | all physical parameters at once |
    | `cart_mass` | float | 1.12 | M [kg] |
    | `pole_mass` | float | 0.0905 | m [kg] |
    | `gravity` | float | 9.81 | g [m/s²] |
    | `pole_length` | float | 0.365 | l [m] |
    | `cart_friction` | float | 6.65 | μx [N·s/m] |
    | `force_gain` | float | 7.5 | G [N] |
    | `dt` | float | 0.01 | time step [s] |
    | `track_limit` | float | 0.5 | half travel of the track [m] |
    | `substeps` | int | 1 | RK4 sub-steps per `dt` (see `DEFAULT_SUBSTEPS`) |
    | `angle_limit` | float | 0.5 | [rad], balance only |
    | `render_mode` | str | None | `"human"` (needs pygame) or `"rgb_array"` |

    Individual physical keywords and `params` may be combined only if they agree. With a `Task`
    object, `track_limit`/`angle_limit` must be omitted or equal to the task's.

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(
        self,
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
        render_mode: str | None = None,
    ) -> None:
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
        self.render_mode, self.metadata = render_settings(render_mode, self.metadata, self._dt)

        high = self._task.observation_high()
        self._high_box = high
        self._high = tuple(float(h) for h in high)
        self.observation_space = spaces.Box(-high, high, shape=(4,), dtype=np.float64)
        self.action_space = ActionBox()

        # Hot-path constants (see step()).
        self._k = motion_constants(self._params)
        self._h = self._dt / self._substeps
        self._s: tuple[float, float, float, float] = tuple(
            float(c) for c in self._task.start_center
        )
        self._steps = 0
        self._terminated = False  # for the warning on a step after termination
        self._renderer: Any = None

    # --- read-only views ------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time since the last reset [s] (steps taken × dt)."""
        return self._steps * self._dt

    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the true state ``[x, v, θ, ω]``."""
        return np.array(self._s)

    # --- gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode; ``options={"state": [x, v, θ, ω]}`` sets the start state."""
        super().reset(seed=seed)
        start = draw_start(self._task, options, self._high_box, self.np_random)
        self._s = (float(start[0]), float(start[1]), float(start[2]), float(start[3]))
        self._steps = 0
        self._terminated = False
        obs = np.array(self._s)
        if self.render_mode == "human":
            self.render()
        return obs, {"state": obs.copy()}

    def step(
        self, action: ArrayLike | SupportsFloat
    ) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """Apply the motor command for ``dt``; see the class docstring for reward and ends."""
        u = command_from_action(action)
        if self._terminated:
            warn_step_after_termination()

        x, v, th, w = self._s
        task = self._task
        reason = ""
        try:
            # The float fast path: the kernel on Python floats with math.sin/math.cos.
            nx, nv, nth, nw = rk4_components(
                x, v, th, w, self._k[6] * u, self._h, self._substeps, self._k, math.sin, math.cos
            )
            finite = math.isfinite(nx + nv + nth + nw)
        except (ValueError, OverflowError):  # math.sin(inf) raises instead of returning nan
            finite = False
        if not finite:
            reason = "nonfinite"
        else:
            hx, hv, ht, hw = self._high
            if abs(nv) > hv or abs(nw) > hw or abs(nx) > hx or abs(nth) > ht:
                reason = "bounds"
            else:
                self._s = (nx, nv, nth, nw)
                self._steps += 1
                track, angle = task.violations(nx, nth)
                if track:
                    reason = "track"
                elif angle:
                    reason = "angle"
        # On "nonfinite"/"bounds" the step is not taken and the reward is that of the last
        # valid state, so everything returned is finite and inside the spaces.
        s = self._s
        reward = float(task.reward_at(s[0], s[1], s[2], s[3], u, math))
        obs = np.array(s)
        info: dict[str, Any] = {"state": obs.copy()}
        if reason:
            info["termination"] = reason
        if self.render_mode == "human":
            self.render()
        if reason:
            self._terminated = True
        return obs, reward, bool(reason), False, info

    def render(self) -> NDArray[np.uint8] | None:
        """``"rgb_array"``: an (H, W, 3) uint8 frame; ``"human"``: draw it in a pygame window."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        from pendulum_env.rendering import HumanRenderer, render_frame

        frame = render_frame(np.array(self._s), self._params, self.track_limit)
        if self.render_mode == "rgb_array":
            return frame
        if self._renderer is None:
            self._renderer = HumanRenderer(fps=self.metadata["render_fps"])
        self._renderer.show(frame)
        return None

    def close(self) -> None:
        """Close the pygame window, if one was opened."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
