r"""Learn a swing-up from data only: excitation, then fit → constrained MPC episode → refit.

:func:`learn_swingup` runs the learning loop on any env with the swing-up task's spaces
(observation ``Box((4,))`` = ``[x, v, θ, ω]``, action ``Box(-1, 1, (1,))``):

1. **Excitation** (the paper's protocol, eq. 21): rollouts of ``excitation_rollout`` steps from
   the env's own reset under ``u = A sin(ω t + φ)``, ``A ~ U(0.1, 1)``, ``ω ~ U(π, 3π)`` rad/s,
   ``φ ~ U(0, 2π)`` drawn from the loop's generator, ``excitation_steps`` steps in all.
2. **Fit**: :func:`koopman_models.sweep` over a small grid of bilinear, re-lifted p-q-EDMD models
   (the benchmarks' best: trig ``"replace"`` embedding of θ, Legendre, ``p`` in ``grid_p``) on all
   data so far, cut into rollouts of at most ``segment`` steps; every ``holdout``-th rollout is
   held out for validation (the selection), then the selected configuration is refitted on all
   data. With ``smooth_estimates`` (off by default, see there) and a
   :class:`pendulum_env.wrappers.KalmanVelocityEstimator`, the fits use the Rauch-Tung-Striebel
   smoothed readings of each episode (the env's own filter run forwards and backwards,
   :meth:`pendulum_env.estimation.ConstantAccelerationKalman.smooth`) instead of the causal
   estimates, which lag a fast swing.
3. **Episode**: one episode on the env with :class:`agents.constrained_mpc.ConstrainedKoopmanMPC`
   of that model (horizon, blocks, margin and state weights derived from the swing period
   measured on the excitation and the track, :mod:`agents.swingup_settings`); its transitions are
   added to the data. The episode ends at the env's termination/truncation, early once the rod
   has been held (``|wrap θ| < hold_angle``, inside the track) for ``hold_time`` seconds (that
   is success, and the loop stops), or early as failing (:class:`HoldMonitor`: no catch within
   ``patience``, or ``fall_stop`` after a caught rod fell); stopped steps count as real steps.

Repeat 2-3 until success or ``max_real_steps`` env steps (every step counts: excitation
included).

4. **Final fit** (``final_fit=True``, no env step): the returned model and controller are fitted
   on all data, the last episode's included. After a success that episode holds the rod upright
   for 5 s, the data the earlier fits lacked most: the controller of the episode that succeeded
   had only seen the rod pass the top, and from other starts it often lets the rod go round and
   round (measured, seed 1: recovery from rest 8 of 30 start angles with the episode's
   controller, 30 of 30 with the final fit; :func:`agents.rest_recovery.recovery_sweep`).

**No physical parameter is read**: not ``env.unwrapped.params`` nor any default of the code's
masses, length, friction or gain. What the loop takes from the env are two task/interface facts:
the sampling time ``dt`` (the env's public ``dt`` attribute through ``get_wrapper_attr``, or the
``dt`` argument) and the track half-length (the env's public ``track_limit`` attribute, or the
``track_limit`` argument). The loop acts on observations only (through encoder + Kalman wrappers
these are the estimates); the true ``info["state"]``, when the env gives one, is used only to
judge success (``max |θ|`` and the hold are reported on it), never for learning.

Deterministic per ``seed`` (the env is reset with seeds derived from it; the fits and OSQP are
deterministic).

Measured steps to success, recovery from rest and the hold, on the nominal rig, through
encoders + Kalman and on randomized rigs: ``docs/benchmarks.md`` ("Swing-up"), printed by
``scripts/bench_swingup_rigs.py``. One successful episode costs about 800 steps by itself (about
3 s of swing-up, then the 5 s hold) and the excitation 400, so PILCO's 1750 leaves room for at
most one short failed catch.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from agents.constrained_mpc import ConstrainedKoopmanMPC
from agents.step_timing import step_time_stats
from agents.swingup_settings import NOMINAL_PERIOD, derived_mpc_options, swing_period
from pendulum_env.constants import MIRROR_SYMMETRY, X

__all__ = [
    "EXCITATION_RANGES",
    "PATIENCE_PERIODS",
    "SWINGUP_MPC_OPTIONS",
    "SWINGUP_PRIORS",
    "EpisodeRecord",
    "HoldMonitor",
    "SwingUpResult",
    "check_observation",
    "check_swingup_env",
    "env_filter",
    "excitation_episodes",
    "excitation_pieces",
    "fit_model",
    "interface_fact",
    "learn_swingup",
    "mpc_episode",
    "run_episode",
    "swing_height",
    "training_rollouts",
]

#: Ranges of the paper's excitation (eq. 21): amplitude, ω [rad/s], φ [rad].
EXCITATION_RANGES = ((0.1, 1.0), (math.pi, 3.0 * math.pi), (0.0, 2.0 * math.pi))

#: Rig-independent settings of :class:`ConstrainedKoopmanMPC` for the swing-up (over its
#: defaults and the settings derived per run from the measured swing period and the track,
#: :mod:`agents.swingup_settings`, whose nominal ``q_x = 3`` keeps the cart nearer the centre:
#: a catch near the track end, where the data hold no example, fails and leaves the rod
#: spinning; nominal final models: recovery 146 of 150 starts at q_x = 1, 150 of 150 at 3).
#: ``start_input`` (a command, normalised) breaks the stationary plan at rest hanging.
#: ``disturbance_gain = 0.02`` (default 0.1): a slower offset-free correction. Through encoders
#: + Kalman the one-step prediction error it filters is mostly estimation noise, and at 0.1 the
#: filtered noise, added to every predicted step, pushes a near-upright plan off the rod;
#: without any correction a model with a steady bias at the upright lets the cart drift to the
#: track constraint. Measured on the final model of seed 0 with ``--encoder``: recovery from
#: rest 19 of 30 start angles at 0.1, 30 of 30 at 0; its 11 failed starts all recovered at 0.02.
SWINGUP_MPC_OPTIONS: dict[str, Any] = {"start_input": 0.2, "disturbance_gain": 0.02}

#: Swing periods an episode may take to first catch the rod before it is stopped as failing:
#: 4 s on the nominal rig (1.185 s period), whose successful episodes swing up in about 3 s.
PATIENCE_PERIODS = 3.4


@dataclass
class EpisodeRecord:
    """One env episode: observations ``(T+1, 4)``, commands ``(T,)``, true states ``(T+1, 4)``
    (the observations when the env gives no ``info["state"]``), rewards ``(T,)``."""

    observations: NDArray[np.float64]
    inputs: NDArray[np.float64]
    true_states: NDArray[np.float64]
    rewards: NDArray[np.float64]
    step_times: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    #: The raw readings ``(T+1, 2)`` ``[x, θ]`` when the env gives ``info["measurement"]``.
    measurements: NDArray[np.float64] | None = None
    #: Offline-smoothed states ``(T+1, 4)`` of the readings (:meth:`smooth_with`), or None.
    smoothed: NDArray[np.float64] | None = None

    @property
    def n_steps(self) -> int:
        return int(self.inputs.size)

    @property
    def fit_states(self) -> NDArray[np.float64]:
        """The states the fits use: the smoothed ones when there are, else the observations."""
        return self.observations if self.smoothed is None else self.smoothed

    def smooth_with(self, kalman: Any) -> None:
        """Set :attr:`smoothed` by Rauch-Tung-Striebel smoothing of :attr:`measurements` with the
        env's own filter (:meth:`pendulum_env.estimation.ConstantAccelerationKalman.smooth`):
        the states without the causal filter's lag."""
        from pendulum_env.estimation import state_estimate

        if self.measurements is not None:
            self.smoothed = state_estimate(kalman.smooth(self.measurements))


@dataclass
class SwingUpResult:
    """Result of :func:`learn_swingup`.

    Attributes
    ----------
    success : bool
        An episode swung up and held the rod for ``hold_time`` inside the track.
    real_steps : int
        Every env step taken (excitation included; early-stopped episodes count their steps).
    learning_steps : int
        Env steps before the successful episode (excitation and failed episodes); without a
        success, :attr:`real_steps`.
    controller : ConstrainedKoopmanMPC or None
        The MPC of :attr:`model` (SB3-style ``predict``).
    model : the final fit (on all data, step 4 of the module docstring), else the last
        episode's model.
    final_fit : dict or None
        The final fit's ``model`` (configuration), ``val_error`` and ``data_steps``; ``None``
        without it.
    history : list of dict
        Per iteration: ``iteration``, ``data_steps`` (transitions fitted), ``real_steps`` (after
        the episode), ``model`` (selected configuration), ``val_error`` (its validation ε),
        ``episode_steps``, ``episode_return`` (the env's rewards), ``max_abs_theta`` (the
        largest angle from hanging reached [rad], π = upright: :func:`swing_height`),
        ``held_time`` (longest upright run [s]), ``fell`` (a caught rod fell), ``stopped`` (why
        the monitor ended the episode early: ``"success"``, ``"patience"`` (never caught),
        ``"fell"``; ``""`` when the env or the budget ended it), ``success``,
        ``median_step_time`` / ``median_step_cpu_time`` (control step [s], wall / this
        thread's CPU), ``p99_step_cpu_time`` [s] (:func:`agents.step_timing.step_time_stats`),
        ``invalid_qp_steps`` (steps whose QP data were invalid and fell back),
        ``episode_wall_time`` [s].
    final_episode : EpisodeRecord or None
        The last MPC episode.
    dt, track_limit : float
        The interface facts used.
    settings : dict
        ``swing_period`` [s] measured on the excitation (``None``: not measurable), the
        ``derived`` MPC settings (:func:`agents.swingup_settings.derived_mpc_options`) and the
        ``mpc_options`` used (derived, then :data:`SWINGUP_MPC_OPTIONS`, then ``mpc_options``).
    episodes : list of EpisodeRecord
        All env episodes of the run, excitation first (the data of the fits).
    """

    success: bool
    real_steps: int
    controller: Any
    model: Any
    history: list[dict[str, Any]]
    final_episode: EpisodeRecord | None
    dt: float
    track_limit: float
    episodes: list[EpisodeRecord] = field(default_factory=list)
    final_fit: dict[str, Any] | None = None
    learning_steps: int = 0
    settings: dict[str, Any] = field(default_factory=dict)


def check_swingup_env(env: Any) -> None:
    """Raise ``ValueError`` unless ``env`` has the swing-up task's spaces."""
    obs, act = env.observation_space, env.action_space
    ok_obs = isinstance(obs, spaces.Box) and obs.shape == (4,)
    ok_act = (
        isinstance(act, spaces.Box)
        and act.shape == (1,)
        and np.allclose(act.low, -1.0)
        and np.allclose(act.high, 1.0)
    )
    if not (ok_obs and ok_act):
        raise ValueError(
            "learn_swingup needs the swing-up task's spaces: observation Box((4,)) "
            f"[x, v, θ, ω] and action Box(-1, 1, (1,)); got {obs} and {act}"
        )


def check_observation(obs: Any, where: str) -> NDArray[np.float64]:
    """``obs`` as a float array, or ``ValueError`` naming it (``where``: which call returned it)
    unless it is finite and of shape ``(4,)`` (``[x, v, θ, ω]``): what the env returns is checked,
    not only what its observation space declares."""
    try:
        arr = np.asarray(obs, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"the observation of {where} is not numeric: {type(obs).__name__}"
        ) from None
    if arr.shape != (4,):
        raise ValueError(
            f"the observation of {where} has shape {arr.shape}; learn_swingup needs shape (4,) "
            "[x, v, θ, ω] (check the env's wrappers)"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"the observation of {where} is not finite: {arr.tolist()}")
    return arr


def interface_fact(env: Any, name: str, given: float | None) -> float:
    """``given``, else the env's public attribute ``name`` (through its wrappers)."""
    if given is not None:
        value = float(given)
    else:
        try:
            value = float(env.get_wrapper_attr(name))
        except AttributeError:
            raise ValueError(f"the env has no public {name!r}; pass {name}= explicitly") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


def swing_height(true_states: NDArray[np.float64]) -> float:
    """Largest angle from hanging reached [rad]: ``max |θ − π|`` with θ folded to one turn
    (0: hanging, π: upright)."""
    th = np.asarray(true_states, dtype=float)[:, 2]
    from_hanging = np.abs((th % (2 * np.pi)) - np.pi)
    return float(np.max(from_hanging)) if th.size else 0.0


def run_episode(
    env: Any,
    policy: Callable[[NDArray[np.float64], int], float],
    *,
    seed: int,
    max_steps: int,
    stop: Callable[[NDArray[np.float64], NDArray[np.float64]], bool] | None = None,
) -> EpisodeRecord:
    """One episode of at most ``max_steps`` steps with ``u = policy(obs, k)``; ``stop(obs,
    true_state)`` after a step ends it early."""
    obs, info = env.reset(seed=seed)
    observations = [check_observation(obs, "env.reset()")]
    trues = [np.asarray(info.get("state", obs), dtype=float)]
    inputs, rewards = [], []
    readings = [info.get("measurement")]
    for k in range(max_steps):
        u = float(np.clip(policy(observations[-1], k), -1.0, 1.0))
        obs, reward, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
        inputs.append(u)
        rewards.append(float(reward))
        observations.append(check_observation(obs, f"env.step() (step {k + 1})"))
        trues.append(np.asarray(info.get("state", obs), dtype=float))
        readings.append(info.get("measurement"))
        if terminated or truncated or (stop is not None and stop(observations[-1], trues[-1])):
            break
    measured = None if any(r is None for r in readings) else np.array(readings, dtype=float)
    return EpisodeRecord(
        np.array(observations), np.array(inputs), np.array(trues), np.array(rewards),
        measurements=measured,
    )  # fmt: skip


class HoldMonitor:
    """Watches the true state of an MPC episode: the current and best run of upright steps
    (``|wrap θ| < angle`` inside the track), success after ``hold_steps``, and an early stop
    ``fall_stop`` steps after the rod, once caught (within ``2·angle``), falls below the
    horizontal (the catch failed; the rest of the episode would only repeat the swing-up), or
    after ``patience`` steps without a catch."""

    def __init__(
        self, angle: float, hold_steps: int, track: float, fall_stop: int, patience: int = 0
    ) -> None:
        self.angle, self.hold_steps = angle, hold_steps
        self.track, self.fall_stop, self.patience = track, fall_stop, patience
        self.steps = 0
        self.run = self.best = 0
        self.caught = False
        self.fell = False
        self.since_fall = 0
        #: Why the monitor ended the episode: ``"success"``, ``"patience"``, ``"fell"``, or ``""``.
        self.stopped = ""

    @property
    def success(self) -> bool:
        return self.run >= self.hold_steps

    def __call__(self, _obs: NDArray[np.float64], true: NDArray[np.float64]) -> bool:
        """Whether to end the episode after this state."""
        self.steps += 1
        th = abs((true[2] + np.pi) % (2 * np.pi) - np.pi)
        self.run = self.run + 1 if th < self.angle and abs(true[0]) <= self.track else 0
        self.best = max(self.best, self.run)
        self.caught |= th < 2 * self.angle
        if self.caught and th > 0.5 * np.pi:
            self.fell = True
        self.since_fall += self.fell
        late = self.patience > 0 and not self.caught and self.steps >= self.patience
        fallen = self.fall_stop > 0 and self.since_fall > self.fall_stop
        self.stopped = (
            "success" if self.success else "patience" if late else "fell" if fallen else ""
        )
        return bool(self.stopped)


def mpc_episode(
    env: Any, controller: Any, monitor: HoldMonitor, *, seed: int, max_steps: int
) -> EpisodeRecord:
    """One episode under ``controller`` (SB3 ``predict`` with its recurrent plan), ended early by
    ``monitor``."""
    plan: list[Any] = [None]

    def act(obs: NDArray[np.float64], k: int) -> float:
        action, plan[0] = controller.predict(obs, plan[0], episode_start=np.array([k == 0]))
        return float(action[0])

    return run_episode(env, act, seed=seed, max_steps=max_steps, stop=monitor)


def excitation_episodes(
    env: Any, n_steps: int, rollout: int, rng: np.random.Generator, dt: float
) -> list[EpisodeRecord]:
    """The paper's sinusoidal excitation, ``n_steps`` env steps in rollouts of ``rollout``."""
    episodes: list[EpisodeRecord] = []
    left = int(n_steps)
    while left > 0:
        amp, omega, phase = (rng.uniform(lo, hi) for lo, hi in EXCITATION_RANGES)
        seed = int(rng.integers(2**31))

        def sine(_obs: Any, k: int, a: float = amp, w: float = omega, p: float = phase) -> float:
            return a * math.sin(w * k * dt + p)

        ep = run_episode(env, sine, seed=seed, max_steps=min(rollout, left))
        left -= ep.n_steps
        episodes.append(ep)
    return episodes


def excitation_pieces(excitation_steps: int, excitation_rollout: int, segment: int) -> int:
    """Rollouts of at least 10 steps that :func:`training_rollouts` cuts from an excitation of
    ``excitation_steps`` in rollouts of ``excitation_rollout`` (none ending early)."""
    full, rest = divmod(int(excitation_steps), max(int(excitation_rollout), 1))
    lengths = [int(excitation_rollout)] * full + ([rest] if rest else [])
    seg = max(int(segment), 1)
    return sum((L // seg if seg >= 10 else 0) + (L % seg >= 10) for L in lengths)


def training_rollouts(
    episodes: Sequence[EpisodeRecord], dt: float, segment: int, holdout: int
) -> tuple[list[tuple[Any, Any, float]], list[tuple[Any, Any, float]]]:
    """All data as ``(states, inputs, dt)`` rollouts of at most ``segment`` steps, split into
    train and validation (every ``holdout``-th rollout; at least one of each)."""
    pieces = []
    for ep in episodes:
        for start in range(0, ep.n_steps, segment):
            stop = min(start + segment, ep.n_steps)
            if stop - start >= 10:
                pieces.append((ep.fit_states[start : stop + 1], ep.inputs[start:stop, None], dt))
    if len(pieces) < 2:
        raise ValueError(
            f"the episodes give {len(pieces)} rollout(s) of at least 10 steps to fit; at least 2 "
            "are needed (one is held out for validation): give a longer excitation"
        )
    held = [i % holdout == holdout - 1 for i in range(len(pieces))]
    if not any(held):
        held[-1] = True
    val = [p for p, h in zip(pieces, held, strict=True) if h]
    train = [p for p, h in zip(pieces, held, strict=True) if not h]
    return train, val


#: The physical priors of the fits (``priors=True``): every rollout with its mirror image
#: (``(x, v, θ, ω, u) → −(x, v, θ, ω, u)`` maps a motion of the cart-pendulum onto a motion,
#: θ = 0 upright) and the cart's position in no product of the basis (its dynamics do not
#: depend on where the cart is on the rail).
SWINGUP_PRIORS: dict[str, Any] = {"symmetry": MIRROR_SYMMETRY, "linear_states": [X]}


def fit_model(
    train: Sequence[Any],
    val: Sequence[Any],
    grid_p: Sequence[int],
    grid_alpha: Sequence[float],
    priors: bool = True,
) -> tuple[Any, dict[str, Any]]:
    """Sweep (bilinear, re-lifted, trig-replace Legendre; with :data:`SWINGUP_PRIORS` when
    ``priors``) on ``train``, select on ``val``, refit the selected configuration on both.
    Returns the model and ``{"config", "val_error"}``."""
    import warnings

    from koopman_models import make_model, sweep

    model_kw = {"inputs": "bilinear", "predictor": "relifted", **(SWINGUP_PRIORS if priors else {})}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sweep(
            train, val, families=["legendre"], p=list(grid_p), q=[1.0], trig=[2],
            trig_mode=["replace"], alpha=list(grid_alpha), progress=False,
            radius_tol=math.inf, divergence_factor=1e6, model_kw=model_kw,
        )  # fmt: skip
    if res.best_row is None:
        raise RuntimeError("no model of the sweep could be fitted on the data")
    config = dict(res.configs[res.best_row["id"]])
    model = make_model(config).fit([*train, *val])
    return model, {"config": config, "val_error": float(res.best_row["val_mean_abs"])}


def _iteration_record(
    iteration: int,
    train: Any,
    val: Any,
    real_steps: int,
    model: Any,
    fit: dict[str, Any],
    ep: EpisodeRecord,
    monitor: HoldMonitor,
    dt: float,
) -> dict[str, Any]:
    """The data, model and episode entries of one :attr:`SwingUpResult.history` row."""
    return {
        "iteration": iteration,
        "data_steps": sum(len(u) for _, u, _ in (*train, *val)),
        "real_steps": real_steps,
        "model": {k: fit["config"].get(k) for k in ("family", "p", "q", "alpha")},
        "n_observables": int(model.n_observables_),
        "val_error": fit["val_error"],
        "episode_steps": ep.n_steps,
        "episode_return": float(ep.rewards.sum()),
        "max_abs_theta": swing_height(ep.true_states),
        "held_time": monitor.best * dt,
        "fell": monitor.fell,
        "stopped": monitor.stopped,
        "median_step_time": float(np.median(ep.step_times)) if ep.n_steps else 0.0,
    }  # fmt: skip


def env_filter(env: Any) -> Any:
    """The env's causal velocity filter (the ``kalman`` of a
    :class:`pendulum_env.wrappers.KalmanVelocityEstimator` in its stack), or ``None``."""
    try:
        kalman = env.get_wrapper_attr("kalman")
    except AttributeError:
        return None
    return kalman if callable(getattr(kalman, "smooth", None)) else None


def learn_swingup(
    env: Any,
    *,
    max_real_steps: int = 5000,
    seed: int = 0,
    dt: float | None = None,
    track_limit: float | None = None,
    excitation_steps: int = 400,
    excitation_rollout: int = 200,
    episode_steps: int = 1000,
    fall_stop: float = 0.5,
    patience: float | None = None,
    hold_angle: float = 0.2,
    hold_time: float = 5.0,
    segment: int = 200,
    holdout: int = 4,
    grid_p: Sequence[int] = (3, 4),
    grid_alpha: Sequence[float] = (0.0, 1e-4),
    mpc_options: dict[str, Any] | None = None,
    final_fit: bool = True,
    log: Callable[[str], None] | None = None,
    smooth_estimates: bool = False,
    priors: bool = True,
) -> SwingUpResult:
    """Learn to swing up and balance from data only (module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        With the swing-up task's spaces; its episodes should start hanging (its reset).
    max_real_steps : int
        Budget of env steps, excitation included.
    seed : int
        Seeds the excitation draws and every env reset.
    dt, track_limit : float, optional
        Sampling time [s] and track half-length [m]; default: the env's public attributes.
    excitation_steps, excitation_rollout : int
        Excitation budget and rollout length (steps).
    episode_steps : int
        Longest MPC episode (the env's own time limit may end it earlier).
    fall_stop : float
        End an episode this long [s] after a caught rod fell below the horizontal (0: never).
    patience : float, optional
        End an episode that has not caught the rod after this long [s] (0: never). Default
        :data:`PATIENCE_PERIODS` swing periods (measured, :mod:`agents.swingup_settings`).
    hold_angle, hold_time : float
        Success: ``|wrap θ| < hold_angle`` [rad] for ``hold_time`` [s] inside the track.
    segment, holdout : int
        Rollout length for fitting and the validation split (module docstring).
    grid_p, grid_alpha : sequences
        The sweep grid.
    mpc_options : dict, optional
        Keyword arguments of :class:`ConstrainedKoopmanMPC` over the derived settings and
        :data:`SWINGUP_MPC_OPTIONS` (``track_limit`` is set here);
        :data:`agents.swingup_settings.NOMINAL_MPC_OPTIONS` restores the fixed nominal ones.
    final_fit : bool
        Refit on all data after the last episode (no env step) and return that model's MPC.
    log : callable, optional
        Receives one line per iteration.
    smooth_estimates : bool
        Through a :class:`pendulum_env.wrappers.KalmanVelocityEstimator`, fit on the
        Rauch-Tung-Striebel smoothed readings of every episode (:meth:`EpisodeRecord.smooth_with`,
        the env's own filter settings) instead of the causal estimates, which lag; the controller
        still acts on the causal ones. No effect on an env without that filter. Off by default:
        measured on the nominal rig through encoders (``docs/benchmarks.md``, Swing-up) it
        learned in fewer steps on seeds 0-1 but its final controllers recovered from rest less
        often, and seed 2 failed within 8000 steps (its catches fell: the model, fitted without
        the filter's lag, meets lagging estimates at control time).
    priors : bool
        Fit with :data:`SWINGUP_PRIORS` (the mirror symmetry, the cart's position in no
        product). Measured on the nominal rig through encoders, seeds 0-4 (``docs/benchmarks.md``,
        Swing-up): median 2581 total steps with them, 4290 without.

    Raises
    ------
    ValueError
        On an env without the swing-up spaces, without ``dt``/``track_limit``, or a budget
        below the excitation.
    """
    check_swingup_env(env)
    dt = interface_fact(env, "dt", dt)
    track = interface_fact(env, "track_limit", track_limit)
    if max_real_steps < excitation_steps + 1:
        raise ValueError(f"max_real_steps={max_real_steps} leaves nothing after the excitation")
    pieces = excitation_pieces(excitation_steps, excitation_rollout, segment)
    if pieces < 2:  # refused before the rig moves
        raise ValueError(
            f"excitation_steps={excitation_steps} in rollouts of {excitation_rollout} steps cut "
            f"into segments of {segment} gives {pieces} rollout(s) to fit; at least 2 are needed "
            "(one is held out for validation)"
        )
    rng = np.random.default_rng(seed)
    episodes = excitation_episodes(env, excitation_steps, excitation_rollout, rng, dt)
    smoother = env_filter(env) if smooth_estimates else None
    for ep in episodes if smoother is not None else ():
        ep.smooth_with(smoother)
    period = swing_period(episodes, dt)
    derived = derived_mpc_options(period, dt, track)
    mpc_kw = {**derived, **SWINGUP_MPC_OPTIONS, **dict(mpc_options or {})}
    patience_s = PATIENCE_PERIODS * (period or NOMINAL_PERIOD) if patience is None else patience
    settings = {"swing_period": period, "derived": derived, "mpc_options": mpc_kw,
                "patience": patience_s}  # fmt: skip
    real_steps = sum(ep.n_steps for ep in episodes)
    hold_steps = round(hold_time / dt)
    history: list[dict[str, Any]] = []
    controller = model = final = None
    success = False
    iteration = 0
    while real_steps < max_real_steps and not success:
        iteration += 1
        train, val = training_rollouts(episodes, dt, segment, holdout)
        model, fit = fit_model(train, val, grid_p, grid_alpha, priors)
        controller = ConstrainedKoopmanMPC(model, track_limit=track, **mpc_kw)
        budget = min(episode_steps, max_real_steps - real_steps)
        monitor = HoldMonitor(
            hold_angle, hold_steps, track, round(fall_stop / dt), round(patience_s / dt)
        )
        t0 = time.perf_counter()
        ep = mpc_episode(env, controller, monitor, seed=int(rng.integers(2**31)), max_steps=budget)
        ep.step_times = np.array(controller.step_times)
        cpu = np.array(controller.step_cpu_times)
        wall = time.perf_counter() - t0
        real_steps += ep.n_steps
        if smoother is not None:
            ep.smooth_with(smoother)
        episodes.append(ep)
        final = ep
        success = monitor.success
        history.append(
            _iteration_record(iteration, train, val, real_steps, model, fit, ep, monitor, dt)
        )
        history[-1].update(
            success=bool(success),
            invalid_qp_steps=int(controller.invalid_steps),
            episode_wall_time=wall,
            median_step_cpu_time=float(np.median(cpu)) if cpu.size else 0.0,
            p99_step_cpu_time=step_time_stats(cpu)["p99"] if cpu.size else 0.0,
        )
        if log is not None:
            h = history[-1]
            log(
                f"iter {iteration}: steps {real_steps}, val ε {h['val_error']:.4f}, return "
                f"{h['episode_return']:.1f}, max|θ| {h['max_abs_theta']:.2f}, held "
                f"{h['held_time']:.2f} s, step {1e3 * h['median_step_time']:.2f} ms"
            )
    final_info = None
    if final_fit and history:
        train, val = training_rollouts(episodes, dt, segment, holdout)
        model, fit = fit_model(train, val, grid_p, grid_alpha, priors)
        controller = ConstrainedKoopmanMPC(model, track_limit=track, **mpc_kw)
        final_info = {
            "model": {k: fit["config"].get(k) for k in ("family", "p", "q", "alpha")},
            "n_observables": int(model.n_observables_),
            "val_error": fit["val_error"],
            "data_steps": sum(len(u) for _, u, _ in (*train, *val)),
        }
    return SwingUpResult(
        success=success,
        real_steps=real_steps,
        controller=controller,
        model=model,
        history=history,
        final_episode=final,
        dt=dt,
        track_limit=track,
        episodes=episodes,
        final_fit=final_info,
        learning_steps=real_steps - final.n_steps if success and final is not None else real_steps,
        settings=settings,
    )
