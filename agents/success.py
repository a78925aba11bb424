"""Success criteria of closed loops: one small rule object per task, used by both evaluations.

A :class:`SuccessCriterion` says when a closed-loop run of ``duration`` seconds succeeds:

* it never *fails*: every state stays finite, the cart within the track (``|x| ≤ track_limit``)
  and, when the criterion has a ``fall_angle``, the rod above it (``|wrap(θ)| < fall_angle``);
* over the final window (the last ``settle_time`` seconds) the rod stays within the angle band
  ``|wrap(θ)| ≤ settle_angle`` of upright.

Both evaluation paths apply the same object: :func:`agents.evaluation.simulate` (batched RK4 on
the plant; the lqr job's regions of attraction) and :func:`agents.rl.evaluation.evaluate_agent`
(SB3 envs; the rl job, on the true ``info["state"]``, where an env's own termination counts as a
failure as well).

The criteria and why their thresholds differ (they are today's values of the two jobs, carried
explicitly rather than unified, so that no published number changes):

:data:`BALANCE_SETTLED` (region of attraction, ``scripts/design_lqr.py``)
    A precision balance: settled within 0.1 rad over the last 1 s of 10 s, failure below the
    horizontal (π/2) or off the track. The start grids reach 1 rad, beyond the balance env's
    0.5 rad band, so the fall angle is the horizontal, not the env's limit.
:data:`BALANCE_HELD` (balance task of ``scripts/rl_compare.py``)
    The episode reaches the time limit: the rod never leaves the balance env's angle band
    (:data:`BALANCE_ENV_ANGLE_LIMIT`, 0.5 rad, ``pendulum_env.tasks.BalanceTask``) nor the cart
    the track; no final window (the returns carry the precision).
:data:`SWINGUP_CAUGHT` (swing-up task of ``scripts/rl_compare.py``)
    Caught and held: within 0.2 rad over the last 1 s, never off the track; no fall angle (the
    rod starts hanging). The band is wider than :data:`BALANCE_SETTLED`'s 0.1 rad because a
    swing-up counts as caught and held, not as a precision balance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pendulum_env.dynamics import wrap_angle

__all__ = [
    "BALANCE_ENV_ANGLE_LIMIT",
    "BALANCE_HELD",
    "BALANCE_SETTLED",
    "FAILURE_REASONS",
    "SWINGUP_CAUGHT",
    "TASK_CRITERIA",
    "SuccessCriterion",
]

#: Failure reasons of :meth:`SuccessCriterion.failures`, by code (0: none). ``"unsettled"`` is the
#: final-window violation of :meth:`SuccessCriterion.upright`.
FAILURE_REASONS: tuple[str, ...] = ("", "nonfinite", "track", "fell", "unsettled")

#: Angle band [rad] of the balance env (``BalanceTask(angle_limit=0.5)``), beyond which it
#: terminates.
BALANCE_ENV_ANGLE_LIMIT = 0.5


@dataclass(frozen=True)
class SuccessCriterion:
    """When a closed loop succeeds (rule in the module docstring).

    Parameters
    ----------
    name : str
        Label for reports.
    settle_angle : float
        Angle band [rad] around upright over the final window.
    settle_time : float
        Final window [s] (0: no window).
    fall_angle : float or None
        ``|wrap(θ)| ≥ fall_angle`` [rad] fails at once; ``None``: the angle never fails.
    track_limit : float
        ``|x| > track_limit`` [m] fails.

    Raises
    ------
    ValueError
        On a non-positive band, a negative window or a fall angle outside (0, π].
    """

    name: str
    settle_angle: float
    settle_time: float
    fall_angle: float | None
    track_limit: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.settle_angle) and self.settle_angle > 0):
            raise ValueError(f"settle_angle must be finite and > 0 rad, got {self.settle_angle!r}")
        if not (math.isfinite(self.settle_time) and self.settle_time >= 0):
            raise ValueError(f"settle_time must be finite and >= 0 s, got {self.settle_time!r}")
        if self.fall_angle is not None and not 0 < self.fall_angle <= math.pi:
            raise ValueError(f"fall_angle must be in (0, π] rad or None, got {self.fall_angle!r}")
        if not (math.isfinite(self.track_limit) and self.track_limit > 0):
            raise ValueError(f"track_limit must be finite and > 0 m, got {self.track_limit!r}")

    def window_steps(self, dt: float) -> int:
        """Steps of the final window at the control period ``dt`` [s]."""
        return round(self.settle_time / dt)

    def failures(self, states: NDArray[np.float64]) -> NDArray[np.int8]:
        """Failure code per state ``(N, 4)`` (index of :data:`FAILURE_REASONS`; 0: none).

        Precedence: ``nonfinite`` > ``track`` > ``fell``.
        """
        with np.errstate(all="ignore"):
            finite = np.isfinite(states).all(axis=1)
            track = np.abs(states[:, 0]) > self.track_limit
            if self.fall_angle is None:
                fell = np.zeros(len(states), dtype=bool)
            else:
                fell = np.abs(wrap_angle(states[:, 2])) >= self.fall_angle
        code = np.where(~finite, 1, np.where(track, 2, np.where(fell, 3, 0)))
        return code.astype(np.int8)

    def upright(self, states: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether states ``(N, 4)`` are finite and within the angle band (the window's test)."""
        with np.errstate(all="ignore"):
            th = np.abs(wrap_angle(states[:, 2]))
            return np.isfinite(states).all(axis=1) & (th <= self.settle_angle)

    def episode_reason(self, states: NDArray[np.float64], dt: float) -> str:
        """Verdict on one recorded run: ``""`` on success, else the first failure's reason
        (:data:`FAILURE_REASONS`; ``"unsettled"`` when the final window leaves the band or the
        run is shorter than it).

        Parameters
        ----------
        states : ndarray, shape (T, 4)
            The states after each of the ``T`` steps (the start excluded).
        dt : float
            Control period [s].
        """
        s = np.asarray(states, dtype=float).reshape(-1, 4)
        codes = self.failures(s)
        bad = np.flatnonzero(codes)
        if bad.size:
            return FAILURE_REASONS[int(codes[bad[0]])]
        w = self.window_steps(dt)
        if w and (len(s) < w or not self.upright(s[-w:]).all()):
            return "unsettled"
        return ""


#: Precision balance of the lqr job's regions of attraction: within 0.1 rad over the last 1 s,
#: failure below the horizontal or off the track.
BALANCE_SETTLED = SuccessCriterion(
    "balance_settled", settle_angle=0.1, settle_time=1.0, fall_angle=0.5 * math.pi
)
#: Balance of the rl job: the episode holds the balance env's 0.5 rad band and the track to its
#: time limit; no final window.
BALANCE_HELD = SuccessCriterion(
    "balance_held",
    settle_angle=BALANCE_ENV_ANGLE_LIMIT,
    settle_time=0.0,
    fall_angle=BALANCE_ENV_ANGLE_LIMIT,
)
#: Swing-up (rl job, and the plant path from hanging): within 0.2 rad over the last 1 s, never off
#: the track; the angle never fails.
SWINGUP_CAUGHT = SuccessCriterion(
    "swingup_caught", settle_angle=0.2, settle_time=1.0, fall_angle=None
)

#: Default criterion of each task in the env evaluation
#: (:func:`agents.rl.evaluation.evaluate_agent`).
TASK_CRITERIA: dict[str, SuccessCriterion] = {"balance": BALANCE_HELD, "swingup": SWINGUP_CAUGHT}
