"""What the vector env's two RK4 kernels share: their interface, the state rows and their writing.

:class:`pendulum_env.batch_kernel.BatchRK4` (in-place numpy) and
:class:`pendulum_env.compiled_kernel.CompiledRK4` (numba) step the same batch of cart-pendulums
for :class:`pendulum_env.vector.CartPendulumVectorEnv`, which uses either through
:class:`RK4Kernel`. Both hold the state as rows ``[x, θ, v, ω]`` (positions, then velocities),
not in the observation order ``[x, v, θ, ω]``: :data:`STATE_ROWS` maps one onto the other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["STATE_ROWS", "RK4Kernel"]

#: The kernel state's row of each observation entry ``[x, v, θ, ω]`` (rows ``[x, θ, v, ω]``); the
#: swap of v and θ is its own inverse, so also the observation entry of each state row.
STATE_ROWS = (0, 2, 1, 3)


class RK4Kernel:
    """Classical RK4 over ``n`` cart-pendulums, the interface of the vector env's kernels.

    A kernel is built as ``Kernel(k, n, h, substeps)``:

    Parameters
    ----------
    k : MotionConstants
        From :func:`pendulum_env.dynamics.motion_constants`.
    n : int
        Batch size.
    h : float
        RK4 step [s] (``dt / substeps``).
    substeps : int
        RK4 steps per call of :meth:`step`, >= 1.
    """

    _outcome: NDArray[np.int8]

    @property
    def state(self) -> NDArray[np.float64]:
        """The rows ``[x, θ, v, ω]`` (shape (4, n), [m], [rad], [m/s], [rad/s]), a view into the
        kernel's buffers, replaced by each step."""
        raise NotImplementedError

    @property
    def previous_state(self) -> NDArray[np.float64]:
        """The rows ``[x, θ, v, ω]`` before the last step."""
        raise NotImplementedError

    @property
    def outcome(self) -> NDArray[np.int8]:
        """Per env, the code of the last :meth:`advance` (0 ok, 1 out of bounds, 2 non-finite).

        Only sure to be filled when some env's step failed (:meth:`advance` returned > 0).
        """
        return self._outcome

    def set_state(
        self, x_v_th_w: NDArray[np.float64], columns: NDArray[np.bool_] | None = None
    ) -> None:
        """Write states given as rows ``[x, v, θ, ω]`` (shape (4, n), or (4, k) for ``columns``)."""
        s = self.state
        for row, src in zip(STATE_ROWS, x_v_th_w, strict=True):
            if columns is None:
                s[row] = src
            else:
                s[row, columns] = src

    def step(self, gu: NDArray[np.float64]) -> NDArray[np.float64]:
        """Advance every state by ``substeps`` RK4 steps with the motor force ``gu`` [N] held.

        Returns the new :attr:`state` (rows ``[x, θ, v, ω]``).
        """
        raise NotImplementedError

    def advance(
        self, u: NDArray[np.float64], high: NDArray[np.float64], obs: NDArray[np.float64]
    ) -> int:
        """Step with the clipped commands ``u``; returns how many envs' steps failed.

        ``high``: bounds of rows ``[x, θ, v, ω]``; an env whose new state is outside them or
        non-finite keeps its state (its code in :attr:`outcome`). ``obs`` (n, 4) gets the
        observations ``[x, v, θ, ω]``.
        """
        raise NotImplementedError
