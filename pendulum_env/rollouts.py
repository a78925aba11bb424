"""The rollout type of the data modules: states, inputs and sampling period, plus provenance.

:class:`Rollout` is what :func:`pendulum_env.datasets.collect_excitation_rollouts` and
:func:`pendulum_env.control_data.upright_rollouts` return. Its tuple form
``(states (T+1, n), inputs (T, r), dt)`` (:meth:`Rollout.as_tuple`, :func:`as_tuples`) is what
:class:`koopman_models.data.Trajectory` accepts; this module does not import
:mod:`koopman_models` (the layering of docs/architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Rollout", "RolloutTuple", "as_tuples", "split_rollouts"]

#: ``(states (T+1, n), inputs (T, r), dt [s])``, the form ``koopman_models.Trajectory`` accepts.
RolloutTuple = tuple[NDArray[np.float64], NDArray[np.float64], float]


@dataclass(frozen=True, eq=False)
class Rollout:
    """One rollout: ``states[k] --inputs[k]--> states[k+1]``, ``dt`` apart.

    Attributes
    ----------
    states : ndarray, shape (T+1, 4)
        What a model is fitted on: the true states, or the estimates of ``[x, v, θ, ω]`` when
        the rollout was measured through encoders and Kalman filters.
    inputs : ndarray, shape (T, 1)
        Applied commands ``u_0 … u_{T-1}`` (``u_k`` acts between ``states[k]`` and
        ``states[k+1]``).
    dt : float
        Sampling period [s].
    true_states : ndarray, shape (T+1, 4)
        The simulator's true states; when not given, ``states`` (an unmeasured rollout).
    measurements : ndarray, shape (T+1, 2) or None
        Encoder readings ``[x, θ]`` of a measured rollout (``None`` otherwise).
    excitation : dict
        Parameters of the excitation that drove it (``{"amplitude", "omega", "phase"}`` for
        the paper's sinusoid), empty when not recorded.
    seed : int or None
        Seed of the env reset that produced it (replays it exactly), when there is one.
    rejected : int
        Draws discarded before this one (the cart left the track).

    Notes
    -----
    Iterating a rollout gives ``states, inputs, dt``, so ``states, inputs, dt = rollout`` works
    as for the tuple form.
    """

    states: NDArray[np.float64]
    inputs: NDArray[np.float64]
    dt: float
    true_states: NDArray[np.float64] | None = None
    measurements: NDArray[np.float64] | None = None
    excitation: dict[str, float] = field(default_factory=dict)
    seed: int | None = None
    rejected: int = 0

    def __post_init__(self) -> None:
        if self.true_states is None:
            object.__setattr__(self, "true_states", self.states)

    @property
    def n_samples(self) -> int:
        """Number of steps ``T`` (= snapshot pairs, = inputs)."""
        return int(self.inputs.shape[0])

    def as_tuple(self) -> RolloutTuple:
        """``(states, inputs, dt)``, the form ``koopman_models.Trajectory`` accepts."""
        return self.states, self.inputs, self.dt

    def true_tuple(self) -> RolloutTuple:
        """``(true_states, inputs, dt)``: the same rollout with the simulator's true states."""
        return self.true_states, self.inputs, self.dt  # type: ignore[return-value]

    def __iter__(self) -> Iterator[Any]:
        return iter(self.as_tuple())


def as_tuples(
    rollouts: Sequence[Rollout | RolloutTuple], *, true: bool = False
) -> list[RolloutTuple]:
    """``(states, inputs, dt)`` of each rollout (``true=True``: with the true states).

    Tuples pass through unchanged (they carry no true states: ``true=True`` then refuses them).
    """
    out = []
    for i, r in enumerate(rollouts):
        if isinstance(r, Rollout):
            out.append(r.true_tuple() if true else r.as_tuple())
        elif true:
            raise ValueError(f"rollout {i} is a tuple: it has no true states")
        else:
            out.append(r)
    return out


def split_rollouts(
    rollouts: list[Any], fractions: tuple[float, ...] = (0.6, 0.2, 0.2)
) -> tuple[list[Any], ...]:
    """Split rollouts (in order) into consecutive groups, e.g. train / validation / test.

    Parameters
    ----------
    rollouts : list
        Of :class:`Rollout` or of tuples (returned as given).
    fractions : tuple of float
        Positive fractions summing to 1; each group gets at least one rollout.

    Returns
    -------
    tuple of lists
    """
    fr = np.asarray(fractions, dtype=float)
    if fr.ndim != 1 or fr.size < 1 or np.any(fr <= 0) or not math.isclose(fr.sum(), 1.0):
        raise ValueError(f"fractions must be positive and sum to 1, got {fractions!r}")
    if len(rollouts) < fr.size:
        raise ValueError(f"need at least {fr.size} rollouts to split, got {len(rollouts)}")
    edges = np.round(np.cumsum(fr) * len(rollouts)).astype(int)
    edges = np.maximum(edges, np.arange(1, fr.size + 1))
    edges[-1] = len(rollouts)
    starts = np.concatenate([[0], edges[:-1]])
    return tuple(rollouts[a:b] for a, b in zip(starts, edges, strict=True))
