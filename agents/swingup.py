r"""Classical swing-up: energy pumping, then hand-over to a balancing LQR near the top.

The baseline that RL is compared against on the ``swingup`` task.

Energy pumping (Åström & Furuta, 2000)
    With the pendulum energy relative to the upright at rest,
    :math:`E = \tfrac12 m l^2 \omega^2 + m g l (\cos\theta - 1)` (``−2 m g l`` hanging at rest),
    the rod equation ``l ω̇ + v̇ cos θ − g sin θ = 0`` gives :math:`\dot E = -m l\,\omega\cos\theta\,
    \dot v`. The desired cart acceleration

    .. math::  a = k_E\,\frac{E}{m g l}\,\omega\cos\theta \;-\; k_x x \;-\; k_v v

    makes :math:`\dot E = -k_E\, l\, E\,\omega^2\cos^2\theta / g \ge 0` below the upright energy
    (the last two terms keep the cart near the centre of the short track). ``a`` is turned into
    the command by inverting the cart equation of :mod:`pendulum_env.dynamics`,
    ``F = D a − m l ω² sin θ + m g sin θ cos θ`` (``D = M + m sin²θ``), ``u = (F + μx v) / G``,
    clipped to [−1, 1]. From rest exactly hanging (no energy change possible) a short push starts
    the swing.

Hand-over
    When ``|wrap(θ)| < catch_angle`` the balancing controller (default
    :class:`agents.lqr.LinearizedLQR`) takes over and keeps control while
    ``|wrap(θ)| < release_angle`` (hysteresis); it sees θ wrapped to (−π, π], so a rod that went
    over the top is caught as well. The mode is the recurrent ``state`` of :meth:`predict`, reset
    by ``episode_start``, as in a stable-baselines3 recurrent policy
    (:class:`agents.policy.Policy`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.policy import Policy, StatePolicy
from pendulum_env.dynamics import CartPendulumParams, wrap_angle

__all__ = ["EnergySwingUp"]


class EnergySwingUp(StatePolicy):
    """Energy-pumping swing-up with hand-over to a balancing controller.

    Parameters
    ----------
    params : CartPendulumParams, optional
        Plant parameters the controller assumes (Table 1 by default).
    balance : Policy, optional
        Balancing controller with a batched ``predict`` (default ``LinearizedLQR(params)``).
    energy_gain : float
        ``k_E`` [m/s² per rad/s].
    position_gain, velocity_gain : float
        Cart centring ``k_x`` [1/s²], ``k_v`` [1/s].
    catch_angle, release_angle : float
        Hand-over band [rad] (``0 < catch_angle <= release_angle <= π/2``).
    kick : float
        Command of the starting push when the rod is at rest hanging.

    Raises
    ------
    ValueError
        On non-positive gains or an invalid hand-over band.
    """

    def __init__(
        self,
        params: CartPendulumParams | None = None,
        balance: Policy | None = None,
        *,
        energy_gain: float = 4.0,
        position_gain: float = 4.0,
        velocity_gain: float = 2.0,
        catch_angle: float = 0.3,
        release_angle: float = 0.7,
        kick: float = 0.5,
    ) -> None:
        self.params = CartPendulumParams() if params is None else params
        for name, value in (
            ("energy_gain", energy_gain),
            ("position_gain", position_gain),
            ("velocity_gain", velocity_gain),
        ):
            if not (math.isfinite(float(value)) and float(value) >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (0 < float(catch_angle) <= float(release_angle) <= math.pi / 2):
            raise ValueError(
                "need 0 < catch_angle <= release_angle <= π/2, got "
                f"{catch_angle!r}, {release_angle!r}"
            )
        if balance is None:
            from agents.lqr import LinearizedLQR

            balance = LinearizedLQR(self.params)
        self.balance = balance
        self.energy_gain = float(energy_gain)
        self.position_gain = float(position_gain)
        self.velocity_gain = float(velocity_gain)
        self.catch_angle = float(catch_angle)
        self.release_angle = float(release_angle)
        self.kick = float(kick)

    def energy(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Normalized pendulum energy ``E / (m g l)`` (0 upright at rest, −2 hanging at rest)."""
        p = self.params
        w, th = s[:, 3], s[:, 2]
        return 0.5 * p.pole_length * w * w / p.gravity + np.cos(th) - 1.0

    def pump(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Energy-pumping command (unclipped) for states ``(N, 4)``."""
        p = self.params
        x, v, th, w = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        sn, cs = np.sin(th), np.cos(th)
        e = self.energy(s)
        a = self.energy_gain * e * w * cs - self.position_gain * x - self.velocity_gain * v
        m, M, l, g = p.pole_mass, p.cart_mass, p.pole_length, p.gravity
        force = (M + m * sn * sn) * a - m * l * w * w * sn + m * g * sn * cs
        u = (force + p.cart_friction * v) / p.force_gain
        # At rest hanging the pumping term vanishes: push to start the swing.
        still = (np.abs(w) < 1e-3) & (np.abs(e + 2.0) < 1e-3)
        return np.where(still, self.kick, u)

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Commands ``(N,)`` (unclipped) and the per-env mode (True = balancing), the recurrent
        ``state`` of :meth:`predict`, reset where ``episode_start`` is True."""
        s = states
        n = s.shape[0]
        mode = np.zeros(n, dtype=bool) if state is None else np.asarray(state, bool).reshape(-1)
        if mode.shape != (n,):
            mode = np.zeros(n, dtype=bool)
        if episode_start is not None:
            mode = mode & ~np.broadcast_to(np.asarray(episode_start, bool).reshape(-1), (n,))
        th = np.abs(wrap_angle(s[:, 2]))
        mode = np.where(mode, th < self.release_angle, th < self.catch_angle)
        u = self.pump(s)
        if mode.any():
            ub, _ = self.balance.predict(s[mode])
            u[mode] = np.asarray(ub, dtype=float).reshape(-1)
        return u, mode

    def __repr__(self) -> str:
        return (
            f"EnergySwingUp(k_E={self.energy_gain}, catch={self.catch_angle}, "
            f"release={self.release_angle}, balance={self.balance!r})"
        )
