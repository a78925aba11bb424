r"""Recovery from rest: does a controller catch the rod from every start angle on the real env?

:func:`recovery_sweep` starts one closed loop per start angle ``θ0`` from rest at the cart
position ``x0`` (``reset(options={"state": [x0, 0, θ0, 0]})``, the env's own way of setting the
start), runs the controller on the env (the nonlinear plant, through whatever wrappers the env
has: the controller sees the observations) and judges the run on the true state
(``info["state"]`` when the env gives one) with a :class:`agents.success.SuccessCriterion` whose
final window is the hold: the swing-up task's band (:data:`agents.success.SWINGUP_CAUGHT`'s 0.2
rad, never off the track, no fall angle) held for ``hold_time`` seconds (5 s, the hold of
:func:`agents.learn_swingup`). A run stops as soon as the hold is complete, at the env's
termination (off the track) or at ``time_limit``; the rod may swing back up (a start below the
LQR's 0.27 rad band of attraction is not required to stay near the top).

Per angle it reports success, the time to catch (the start of the completed hold [s]), the
largest ``|x|`` [m] and the reason of a failure (:data:`agents.success.FAILURE_REASONS`:
``"track"`` or ``"unsettled"``, i.e. never held for ``hold_time`` within ``time_limit``).

The closed loops are run one after the other on the one env (each its own reset, seeded from
``seed``): a controller such as :class:`agents.ConstrainedKoopmanMPC` solves one QP per loop and
step anyway, and a single env keeps any wrapper (encoders + Kalman) in the loop. The verdicts
are computed on the recorded states with the criterion's vectorised tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.success import SWINGUP_CAUGHT, SuccessCriterion

__all__ = ["RecoveryResult", "default_recovery_angles", "recovery_sweep"]


def default_recovery_angles(n_grid: int = 24) -> NDArray[np.float64]:
    """Start angles [rad]: ``n_grid`` uniform in ``[−π, π)`` plus ±0.1, ±0.27 (the LQR's
    from-rest limit) and ±0.5, sorted, duplicates removed."""
    if int(n_grid) < 1:
        raise ValueError(f"n_grid must be >= 1, got {n_grid!r}")
    grid = np.linspace(-np.pi, np.pi, int(n_grid), endpoint=False)
    small = np.array([0.1, 0.27, 0.5])
    return np.unique(np.round(np.concatenate([grid, small, -small]), 12))


@dataclass
class RecoveryResult:
    """Per start angle, in the order given.

    Attributes
    ----------
    thetas : ndarray (n,)
        Start angles [rad] (0 upright).
    success : ndarray of bool (n,)
        Held within ``hold_angle`` for ``hold_time`` inside the track before ``time_limit``.
    time_to_catch : ndarray (n,)
        Start [s] of the completed hold; NaN where the run failed.
    max_abs_x : ndarray (n,)
        Largest ``|x|`` [m] of the run.
    reasons : list of str
        ``""`` on success, else ``"track"``, ``"nonfinite"`` or ``"unsettled"``.
    steps : ndarray of int (n,)
        Env steps of each run.
    x0, dt, time_limit, hold_angle, hold_time : float
        The sweep's settings (m, s, s, rad, s).
    """

    thetas: NDArray[np.float64]
    success: NDArray[np.bool_]
    time_to_catch: NDArray[np.float64]
    max_abs_x: NDArray[np.float64]
    reasons: list[str]
    steps: NDArray[np.int64]
    x0: float
    dt: float
    time_limit: float
    hold_angle: float
    hold_time: float

    @property
    def n_success(self) -> int:
        return int(self.success.sum())

    def rows(self) -> list[dict[str, Any]]:
        """One dict per angle (JSON-ready: NaN time as ``None``)."""
        columns = zip(
            self.thetas, self.success, self.time_to_catch, self.max_abs_x, self.reasons,
            self.steps, strict=True,
        )  # fmt: skip
        return [
            {
                "theta0": float(th),
                "success": bool(ok),
                "time_to_catch": None if math.isnan(t) else float(t),
                "max_abs_x": float(mx),
                "reason": r,
                "steps": int(n),
            }
            for th, ok, t, mx, r, n in columns
        ]


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _env_fact(env: Any, name: str, given: float | None) -> float:
    """``given``, else the env's public attribute ``name`` (through its wrappers)."""
    if given is not None:
        return _positive(name, given)
    try:
        return _positive(name, env.get_wrapper_attr(name))
    except AttributeError:
        raise ValueError(f"the env has no public {name!r}; pass {name}= explicitly") from None


def _closed_loop(
    controller: Any, env: Any, start: NDArray[np.float64], seed: int, n_max: int, hold: int,
    inside: Any,
) -> NDArray[np.float64]:  # fmt: skip
    """True states after each step (start excluded) of one run, stopped at ``hold`` consecutive
    states with ``inside(state)``, at the env's termination/truncation or after ``n_max``."""
    obs, info = env.reset(seed=seed, options={"state": start})
    state: Any = None
    trues = []
    run = 0
    for k in range(n_max):
        action, state = controller.predict(
            np.asarray(obs, dtype=float), state, episode_start=np.array([k == 0])
        )
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(1), -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(a)
        true = np.asarray(info.get("state", obs), dtype=float)
        trues.append(true)
        run = run + 1 if inside(true) else 0
        if truncated and not terminated and run < hold and k + 1 < n_max:
            raise ValueError(
                f"the env truncated its episode after {k + 1} steps, before the time limit of "
                f"{n_max} steps: make it with a longer max_episode_steps"
            )
        if run >= hold or terminated or truncated:
            break
    return np.array(trues).reshape(-1, 4)


def recovery_sweep(
    controller: Any,
    env: Any,
    thetas: ArrayLike | None = None,
    *,
    x0: float = 0.0,
    time_limit: float = 20.0,
    hold_angle: float = SWINGUP_CAUGHT.settle_angle,
    hold_time: float = 5.0,
    dt: float | None = None,
    track_limit: float | None = None,
    seed: int = 0,
) -> RecoveryResult:
    """Run ``controller`` from rest at each start angle on ``env`` (module docstring).

    Parameters
    ----------
    controller : agents.Policy
        SB3-style ``predict(obs, state, episode_start)`` (a recurrent state is allowed; it is
        reset at the start of every run).
    env : gymnasium.Env
        The swing-up env (possibly wrapped); its ``reset(options={"state": ...})`` sets the
        start, and its time limit must not come before ``time_limit``.
    thetas : array_like (n,), optional
        Start angles [rad], 0 upright (default :func:`default_recovery_angles`).
    x0 : float
        Start cart position [m], inside the track.
    time_limit : float
        Longest run [s].
    hold_angle, hold_time : float
        Success: ``|wrap θ| ≤ hold_angle`` [rad] for ``hold_time`` [s] inside the track.
    dt, track_limit : float, optional
        Control period [s] and track half-length [m]; default the env's public attributes.
    seed : int
        The ``i``-th run's reset seed is ``seed + i`` (the encoder noise, if any).

    Raises
    ------
    ValueError
        On non-finite or empty ``thetas``, ``x0`` outside the track, a non-positive time
        limit or hold, a hold longer than the time limit, an env without ``dt``/``track_limit``,
        or an env that truncates before the time limit.
    """
    th = default_recovery_angles() if thetas is None else np.asarray(thetas, dtype=float)
    if th.ndim != 1 or th.size == 0 or not np.all(np.isfinite(th)):
        raise ValueError(f"thetas must be a non-empty 1-D array of finite angles, got {thetas!r}")
    dt = _env_fact(env, "dt", dt)
    track = _env_fact(env, "track_limit", track_limit)
    time_limit = _positive("time_limit", time_limit)
    hold_time = _positive("hold_time", hold_time)
    if hold_time > time_limit:
        raise ValueError(f"hold_time ({hold_time} s) exceeds time_limit ({time_limit} s)")
    if not (math.isfinite(float(x0)) and abs(float(x0)) < track):
        raise ValueError(f"x0 must be inside the track (|x0| < {track} m), got {x0!r}")
    criterion = SuccessCriterion(
        "swingup_held", settle_angle=_positive("hold_angle", hold_angle), settle_time=hold_time,
        fall_angle=None, track_limit=track,
    )  # fmt: skip
    hold, n_max = criterion.window_steps(dt), round(time_limit / dt)
    spec = getattr(env, "spec", None)
    limit = getattr(spec, "max_episode_steps", None)
    if limit is not None and limit < n_max:
        raise ValueError(
            f"the env truncates its episodes after {limit} steps, before the time limit of "
            f"{n_max} steps ({time_limit} s): make it with max_episode_steps >= {n_max}"
        )

    def inside(s: NDArray[np.float64]) -> bool:
        return bool(criterion.upright(s[None])[0] and abs(s[0]) <= track)

    n = th.size
    success = np.zeros(n, bool)
    catch = np.full(n, np.nan)
    max_x = np.zeros(n)
    steps = np.zeros(n, np.int64)
    reasons = []
    for i, theta in enumerate(th):
        start = np.array([float(x0), 0.0, theta, 0.0])
        states = _closed_loop(controller, env, start, int(seed) + i, n_max, hold, inside)
        reason = criterion.episode_reason(states, dt)
        reasons.append(reason)
        success[i] = reason == ""
        if success[i]:
            catch[i] = (len(states) - hold + 1) * dt  # the hold's first state
        max_x[i] = float(np.max(np.abs(np.r_[start[0], states[:, 0]])))
        steps[i] = len(states)
    return RecoveryResult(
        thetas=th, success=success, time_to_catch=catch, max_abs_x=max_x, reasons=reasons,
        steps=steps, x0=float(x0), dt=dt, time_limit=time_limit, hold_angle=hold_angle,
        hold_time=hold_time,
    )  # fmt: skip
