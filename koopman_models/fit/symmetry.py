r"""A mirror symmetry of the dynamics as a prior: fit every rollout together with its mirror image.

A reflection :math:`g = (S, R)`, :math:`S = \operatorname{diag}(s)`, :math:`R =
\operatorname{diag}(r)` with entries :math:`\pm 1`, is a symmetry of :math:`x_{k+1} = f(x_k,
u_k)` when

.. math::

    f(S x, R u) = S f(x, u) \quad \text{for all } x, u,

e.g. the cart-pendulum with :math:`\theta = 0` upright under :math:`(x, v, \theta, \omega, F)
\to -(x, v, \theta, \omega, F)`: the track, the friction and the input bound are symmetric.
Then every rollout :math:`(x_k, u_k)` has a mirror rollout :math:`(S x_k, R u_k)` that the
system could have produced, and ``PQEDMD(symmetry=(s, r))`` fits both: twice the snapshot pairs,
and data that cover both sides of the state space even where the experiment swung to one side
more than the other. The scaling box (and with it the re-lifted predictor's clipping box) is
the one of both.

Angles (the ``trig`` states): the mirror :math:`-\theta` of an angle is the same point of the
circle as :math:`2\pi k - \theta`; each mirrored rollout's angle is put on the branch ``k`` that
brings its mean closest to the original rollout's mean, so that a variable that reads the angle
itself (``trig_mode="append"``, a linear model) finds the mirror beside the data: around hanging
(:math:`\theta \approx \pi`) the mirror of :math:`\theta` is :math:`2\pi - \theta`.

The prior is the user's to state: on a system without the symmetry (a rig with an offset, a
one-sided friction) it adds rollouts the system cannot produce.

Measured on the cart-pendulum (``scripts/bench_vs_pykoop.py --symmetry mirror``, 5 seeds × 4
protocols, the default sweep selected on validation rollouts, every method given the same
mirrored training data): our median test ε per protocol 10×, 12×, 24× and 2.8× lower than
without the prior (paper, resonant, large swings, upright), 0.019-0.11× pykoop's (medians)
against 0.21-0.46× without it. Decided first on development seeds 1-3
(``scripts/bench_cv_selection.py``): 0.13× [0.05, 0.32] of the cross-validated sweep's test ε
without the prior, better in 11 of 12 cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from koopman_models.data import Trajectory
from koopman_models.io.store import TrajectoryStore

__all__ = [
    "Reflection",
    "branch_shifts",
    "check_symmetry",
    "mirror_trajectory",
    "with_mirror_images",
]


class Reflection:
    """A reflection ``(state_signs, input_signs)``, every entry +1 or -1 (validated)."""

    __slots__ = ("inputs", "states")

    def __init__(self, states: Sequence[float], inputs: Sequence[float]) -> None:
        self.states = np.asarray(states, dtype=float)
        self.inputs = np.asarray(inputs, dtype=float)

    def __repr__(self) -> str:
        return f"Reflection(states={self.states.tolist()}, inputs={self.inputs.tolist()})"


def _signs(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"symmetry {name} must be a non-empty sequence of +1 / -1, got {value!r}")
    bad = np.flatnonzero(np.abs(arr) != 1.0)
    if bad.size:
        raise ValueError(
            f"symmetry {name} must hold only +1 / -1, got {float(arr[bad[0]]):g} at position "
            f"{int(bad[0])}"
        )
    return arr


def check_symmetry(value: Any, n_states: int, n_inputs: int | None = None) -> Reflection | None:
    """The :class:`Reflection` of ``symmetry`` (``None`` stays ``None``).

    ``value`` is ``(state_signs, input_signs)``; lengths are checked against ``n_states`` and,
    when given, ``n_inputs``.

    Raises
    ------
    ValueError
        Naming what is wrong (not a pair, an entry other than ±1, a length).
    """
    if value is None:
        return None
    if isinstance(value, Reflection):
        states, inputs = value.states, value.inputs
    elif isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(
            f"symmetry must be None or (state_signs, input_signs), e.g. "
            f"((-1, -1, -1, -1), (-1,)); got {value!r}"
        )
    else:
        states, inputs = value
    s, r = _signs(states, "state_signs"), _signs(inputs, "input_signs")
    if s.size != n_states:
        raise ValueError(f"symmetry state_signs has {s.size} entries, the data {n_states} states")
    if n_inputs is not None and r.size != n_inputs:
        raise ValueError(f"symmetry input_signs has {r.size} entries, the data {n_inputs} inputs")
    return Reflection(s, r)


def _flipped_angles(g: Reflection, angles: Sequence[int]) -> list[int]:
    """The angles the reflection negates: their mirror images are moved to another branch."""
    return [int(i) for i in angles if g.states[i] < 0]


def branch_shifts(states: np.ndarray, g: Reflection, angles: Sequence[int] = ()) -> np.ndarray:
    """What is added to the negated angles of the mirror image ``states * S`` [rad], one per
    angle of :func:`_flipped_angles`: the 2π multiple that brings the image's mean nearest the
    original's (``states``: one rollout, (T+1, n))."""
    mirrored = states * g.states
    return np.array(
        [
            2 * np.pi * np.round((states[:, i].mean() - mirrored[:, i].mean()) / (2 * np.pi))
            for i in _flipped_angles(g, angles)
        ],
        dtype=float,
    )


def mirror_trajectory(traj: Trajectory, g: Reflection, angles: Sequence[int] = ()) -> Trajectory:
    """The mirror image ``(S x_k, R u_k)`` of ``traj``, angles on the branch of the original."""
    states = traj.states * g.states
    for i, shift in zip(
        _flipped_angles(g, angles), branch_shifts(traj.states, g, angles), strict=True
    ):
        states[:, i] += shift
    return Trajectory(states, traj.inputs * g.inputs, dt=traj.dt)


def with_mirror_images(
    trajs: Sequence[Any], g: Reflection | None, angles: Sequence[int] = ()
) -> list[Trajectory] | TrajectoryStore:
    """``trajs`` followed by their mirror images (``trajs`` alone when ``g`` is None).

    A :class:`koopman_models.io.store.TrajectoryStore` gives a store view whose images are
    computed as they are read (:meth:`~koopman_models.io.store.TrajectoryStore.with_images`;
    the same numbers as :func:`mirror_trajectory`): the branch shifts are found reading one
    rollout at a time, nothing is copied.
    """
    if isinstance(trajs, TrajectoryStore):
        if g is None:
            return trajs
        columns = _flipped_angles(g, angles)
        shifts = np.array([branch_shifts(np.asarray(t.states), g, angles) for t in trajs])
        return trajs.with_images(
            g.states, g.inputs, columns, shifts.reshape(len(trajs), len(columns))
        )
    trajs = list(trajs)
    if g is None:
        return trajs
    return trajs + [mirror_trajectory(t, g, angles) for t in trajs]
