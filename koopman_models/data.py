"""Trajectory data: validated rollouts and snapshot pairs.

A rollout is ``states`` of shape ``(T+1, n)`` and ``inputs`` of shape ``(T, r)`` sampled every
``dt`` seconds. Snapshot pairs ``(x_k, y_k = x_{k+1}, u_k)`` are taken inside each rollout and never
across two (eq. 3 of the paper, with the rollouts stacked one after the other).

Examples
--------
>>> import numpy as np
>>> from koopman_models.data import Trajectory, snapshot_pairs
>>> traj = Trajectory(np.zeros((11, 2)), np.zeros(10), dt=0.01)
>>> traj.n_states, traj.n_inputs, traj.n_steps
(2, 1, 10)
>>> X, Y, U = snapshot_pairs([traj, traj])
>>> X.shape, Y.shape, U.shape
((20, 2), (20, 2), (20, 1))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Union

import numpy as np

from koopman_models.io.minari import is_minari_dataset, minari_rollouts

__all__ = ["Trajectory", "TrajectoryLike", "TrajectoryShape", "as_trajectories", "snapshot_pairs"]


def _where(index: int | None) -> str:
    return "trajectory" if index is None else f"trajectory {index}"


def _check_finite(arr: np.ndarray, what: str, index: int | None) -> None:
    """Raise a ValueError naming the first non-finite entry (sample and column)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        sample, col = (int(i) for i in np.argwhere(bad)[0])
        kind = "state" if what == "states" else "input"
        raise ValueError(
            f"{_where(index)}: non-finite value {arr[sample, col]!r} in {what} at sample {sample}, "
            f"{kind} column {col} ({int(bad.sum())} non-finite entries in all)"
        )


class TrajectoryShape:
    """The sizes of a trajectory with ``states`` (T+1, n) and ``inputs`` (T, r) arrays."""

    states: Any
    inputs: Any

    @property
    def n_states(self) -> int:
        """Number of state variables ``n``."""
        return int(self.states.shape[1])

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``r``."""
        return int(self.inputs.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of steps ``T`` (= number of snapshot pairs)."""
        return int(self.inputs.shape[0])


@dataclass(frozen=True, eq=False)
class Trajectory(TrajectoryShape):
    """One rollout of a controlled system, validated on construction.

    Parameters
    ----------
    states : array_like, shape (T+1, n)
        States :math:`x_0, \\dots, x_T`. A 1-D array is read as ``n = 1``.
    inputs : array_like, shape (T, r) or (T,)
        Inputs :math:`u_0, \\dots, u_{T-1}` (``u_k`` acts between ``x_k`` and ``x_{k+1}``); a 1-D
        array is read as ``r = 1``.
    dt : float
        Sampling period in seconds, ``> 0``.

    Raises
    ------
    ValueError
        On non-finite values (naming the sample and column), on a length mismatch (stating both
        lengths), on ``T < 1`` and on ``dt <= 0``.

    Notes
    -----
    The arrays are stored as read-only float64 copies, so that a trajectory cannot change under a
    fitted model. Use :func:`as_trajectories` to validate a list: its errors name the trajectory.
    """

    states: np.ndarray
    inputs: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        self._validate(None)

    # ``_validate`` is also called by as_trajectories with the list index, to name it in errors.
    def _validate(self, index: int | None) -> None:
        where = _where(index)
        try:
            states = np.array(self.states, dtype=np.float64)
            inputs = np.array(self.inputs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: states and inputs must be numeric arrays ({exc})") from exc
        if states.ndim == 1:
            states = states[:, None]
        if inputs.ndim == 1:
            inputs = inputs[:, None]
        if states.ndim != 2:
            raise ValueError(f"{where}: states must have shape (T+1, n), got {states.shape}")
        if inputs.ndim != 2:
            raise ValueError(f"{where}: inputs must have shape (T, r) or (T,), got {inputs.shape}")
        if states.shape[1] < 1 or inputs.shape[1] < 1:
            raise ValueError(
                f"{where}: need at least one state and one input column, got states "
                f"{states.shape} and inputs {inputs.shape}"
            )
        if states.shape[0] < 2:
            raise ValueError(
                f"{where}: need at least 2 states (one snapshot pair), got {states.shape[0]}"
            )
        if inputs.shape[0] != states.shape[0] - 1:
            raise ValueError(
                f"{where}: inputs must have one row fewer than states: {states.shape[0]} states "
                f"need {states.shape[0] - 1} inputs, got {inputs.shape[0]}"
            )
        try:
            dt = float(self.dt)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: dt must be a positive number, got {self.dt!r}") from exc
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"{where}: dt must be a positive finite number, got {self.dt!r}")
        _check_finite(states, "states", index)
        _check_finite(inputs, "inputs", index)
        states.flags.writeable = False
        inputs.flags.writeable = False
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "dt", dt)

    def __len__(self) -> int:
        return self.n_steps + 1

    def __repr__(self) -> str:
        return (
            f"Trajectory(n_steps={self.n_steps}, n_states={self.n_states}, "
            f"n_inputs={self.n_inputs}, dt={self.dt})"
        )


TrajectoryLike = Union[Trajectory, tuple, list]  # noqa: UP007 (a runtime alias on 3.10)


def _to_trajectory(item: Any, index: int | None, default_dt: float | None) -> Trajectory:
    if isinstance(item, Trajectory):
        return item
    if isinstance(item, tuple) and len(item) in (2, 3):
        if len(item) == 3:
            states, inputs, dt = item
        else:
            if default_dt is None:
                raise ValueError(
                    f"{_where(index)}: a (states, inputs) tuple has no dt; pass "
                    "(states, inputs, dt) or a Trajectory, or give dt="
                )
            states, inputs, dt = (*item, default_dt)
        # Build without validation, then validate with the index so that errors name it.
        traj = object.__new__(Trajectory)
        object.__setattr__(traj, "states", states)
        object.__setattr__(traj, "inputs", inputs)
        object.__setattr__(traj, "dt", dt)
        traj._validate(index)
        return traj
    raise ValueError(
        f"{_where(index)}: expected a Trajectory or a (states, inputs[, dt]) tuple, got "
        f"{type(item).__name__}"
    )


def as_trajectories(
    data: Trajectory | tuple | Iterable[Trajectory | tuple], *, dt: float | None = None
) -> list[Trajectory]:
    """Validate data and return a list of :class:`Trajectory`.

    Parameters
    ----------
    data : Trajectory, tuple, sequence of them, or minari.MinariDataset
        A single :class:`Trajectory`, a single ``(states, inputs[, dt])`` tuple, a list of
        either, or a Minari dataset (each episode's observations and actions, see
        :mod:`koopman_models.io.minari`; minari is not imported by this package).
    dt : float, optional
        Sampling period for ``(states, inputs)`` tuples that carry none; for a Minari dataset,
        required unless its metadata has ``"dt"``.

    Returns
    -------
    list of Trajectory

    Raises
    ------
    ValueError
        On an empty list, on invalid trajectories (the message names the trajectory index, the
        sample and the column) and when ``n``, ``r`` or ``dt`` differ between trajectories.
    """
    if isinstance(data, Trajectory):
        return [data]
    if is_minari_dataset(data):
        data = minari_rollouts(data, dt)
    # A tuple of arrays is one rollout; a tuple of Trajectory/tuples is a collection of rollouts.
    if isinstance(data, tuple) and not all(isinstance(x, (Trajectory, tuple)) for x in data):
        return [_to_trajectory(data, None, dt)]
    if isinstance(data, np.ndarray) or isinstance(data, (str, bytes)):
        raise ValueError(
            "expected a Trajectory, a (states, inputs[, dt]) tuple or a list of them, got "
            f"{type(data).__name__}"
        )
    try:
        items: Sequence[Any] = list(data)  # type: ignore[arg-type]
    except TypeError as exc:
        raise ValueError(
            "expected a Trajectory, a (states, inputs[, dt]) tuple or a list of them, got "
            f"{type(data).__name__}"
        ) from exc
    if not items:
        raise ValueError("no trajectories given (empty list)")
    trajs = [_to_trajectory(item, i, dt) for i, item in enumerate(items)]
    first = trajs[0]
    for i, t in enumerate(trajs[1:], start=1):
        if t.n_states != first.n_states:
            raise ValueError(
                f"trajectory {i} has {t.n_states} states, trajectory 0 has {first.n_states}"
            )
        if t.n_inputs != first.n_inputs:
            raise ValueError(
                f"trajectory {i} has {t.n_inputs} inputs, trajectory 0 has {first.n_inputs}"
            )
        if not math.isclose(t.dt, first.dt, rel_tol=1e-9, abs_tol=0.0):
            raise ValueError(f"trajectory {i} has dt={t.dt}, trajectory 0 has dt={first.dt}")
    return trajs


def snapshot_pairs(
    trajectories: Trajectory | tuple | Iterable[Trajectory | tuple],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack the snapshot pairs of every trajectory, inside each trajectory only.

    Parameters
    ----------
    trajectories : Trajectory, tuple or sequence of them
        Anything :func:`as_trajectories` accepts.

    Returns
    -------
    X, Y : ndarray, shape (N, n)
        ``X[k] = x_k`` and ``Y[k] = x_{k+1}`` of the same trajectory; ``N = Σ T_i``.
    U : ndarray, shape (N, r)
        ``U[k] = u_k``.
    """
    trajs = as_trajectories(trajectories)
    X = np.concatenate([t.states[:-1] for t in trajs], axis=0)
    Y = np.concatenate([t.states[1:] for t in trajs], axis=0)
    U = np.concatenate([t.inputs for t in trajs], axis=0)
    return X, Y, U
