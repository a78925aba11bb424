"""The controller contract: stable-baselines3's ``predict``, written once.

:class:`Policy` is the structural type every controller of this package satisfies (the LQRs, the
Koopman MPC, the energy swing-up, the SB3 agents) and that both closed-loop evaluations accept:
:func:`agents.evaluation.simulate` on the batched plant, and
:func:`agents.rl.evaluation.evaluate_agent` through
:func:`stable_baselines3.common.evaluation.evaluate_policy`. It is the signature of SB3's
``PolicyPredictor`` (``stable_baselines3.common.type_aliases``), so SB3 policies and algorithms
satisfy it too.

:class:`StatePolicy` is the base of the controllers that act on the raw state
``s = [x [m], v [m/s], θ [rad], ω [rad/s]]``: it holds the one implementation of :meth:`predict`
(shape check, one batched :meth:`StatePolicy.act`, clipping to the normalized command range), so
a subclass writes only its control law.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Policy", "StatePolicy", "check_observation"]


@runtime_checkable
class Policy(Protocol):
    """Anything with stable-baselines3's ``predict`` (SB3's ``PolicyPredictor``).

    ``isinstance(obj, Policy)`` checks that ``predict`` exists (not its signature).
    """

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[Any, Any]:
        """Actions for observations, SB3's contract.

        Parameters
        ----------
        observation : array_like, shape (n,) or (N, n)
            One observation or a batch of ``N`` (one per env copy).
        state : object, optional
            Recurrent state returned by the previous call (``None`` at the first call).
        episode_start : array_like of bool, shape (N,), optional
            Where an episode starts (a recurrent policy resets its state there).
        deterministic : bool
            Deterministic actions (a stochastic policy's mode). The controllers here are
            deterministic and ignore it; the SB3 agents pass it on.

        Returns
        -------
        action : ndarray, shape (r,) or (N, r)
        state : object
            The next recurrent state (passed through by memoryless policies).
        """
        ...


def check_observation(observation: ArrayLike, n_states: int) -> tuple[NDArray[np.float64], bool]:
    """Observations as a float batch ``(N, n_states)`` and whether a single ``(n_states,)`` came.

    Raises
    ------
    ValueError
        On any other shape.
    """
    s = np.asarray(observation, dtype=float)
    single = s.ndim == 1
    s2 = np.atleast_2d(s)
    if s2.ndim != 2 or s2.shape[1] != n_states:
        raise ValueError(f"obs must have shape ({n_states},) or (N, {n_states}), got {s.shape}")
    return s2, single


class StatePolicy:
    """Base of the state-feedback controllers: one :meth:`predict` for all of them.

    A subclass sets :attr:`n_states` and implements :meth:`act` (its batched control law); the
    command is clipped to the normalized range ``[−1, 1]`` here.
    """

    #: Length of the observation (the state) the policy acts on.
    n_states: int = 4

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        """Commands ``(N,)`` (unclipped) for states ``(N, n_states)``, and the next recurrent
        state."""
        raise NotImplementedError

    def check_observation(self, observation: ArrayLike) -> tuple[NDArray[np.float64], bool]:
        """:func:`check_observation` with this policy's :attr:`n_states`."""
        return check_observation(observation, self.n_states)

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """:meth:`Policy.predict` on states: action ``(1,)`` for ``(n,)``, ``(N, 1)`` for
        ``(N, n)``.

        Raises
        ------
        ValueError
            On an observation of another shape (or non-finite, for the controllers that say so).
        """
        s, single = self.check_observation(observation)
        u, state = self.act(s, state, episode_start, deterministic)
        action = np.clip(u, -1.0, 1.0).astype(np.float32)[:, None]
        return (action[0] if single else action), state

    def __call__(self, observation: ArrayLike) -> NDArray[np.float32]:
        """The action alone (``predict(observation)[0]``)."""
        return self.predict(observation)[0]
