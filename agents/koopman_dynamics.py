r"""A fitted Koopman model as a one-step state map with its Jacobians (re-lifted form).

For the constrained MPC (:mod:`agents.constrained_mpc`) the learned model is used through its
re-lifted predictor (``predictor="relifted"`` of :class:`koopman_models.PQEDMD`): every step the
state is lifted, advanced and retracted,

.. math::

    x_{k+1} = F(x_k, u_k) = \operatorname{rec}\big(C[(A + u_k N)\,\Psi(x_k) + B u_k]\big),

with :math:`\Psi` the clipped lifting of the model (its ``relift_box``) and ``rec`` the identity
(``trig_mode="append"``) or the read-off of the kept states and :math:`\theta =
\operatorname{atan2}(s, c)` (``"replace"``, unwrapped against the previous angle). This
predictor measured 5-50× more accurate than the lifted recursion on swings, and
bounded by construction. Linear-input models have ``N = 0`` (or no ``N`` at all).

:meth:`KoopmanDynamics.rollout` advances a nominal input sequence; :meth:`KoopmanDynamics.jacobians`
gives :math:`\partial F/\partial x` and :math:`\partial F/\partial u` along it, batched over the
horizon (one basis Jacobian call), which is all an LTV / SQP step needs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from koopman_models.predict.relift import StepLifter

__all__ = ["KoopmanDynamics"]


class KoopmanDynamics:
    """One-step map ``F(x, u)`` of a fitted single-input model and its Jacobians.

    Parameters
    ----------
    model : koopman_models.PQEDMD (fitted)
        Any fitted model with ``A_``, ``B_``, ``C_`` (``N_`` optional: linear inputs) and one
        input. Its prediction setting is not used: this map is always the re-lifted one.

    Raises
    ------
    ValueError
        For a model with more than one input.
    """

    def __init__(self, model: Any) -> None:
        a, b, c = (np.asarray(m, dtype=float) for m in (model.A_, model.B_, model.C_))
        if b.shape[1] != 1:
            raise ValueError(f"KoopmanDynamics needs a single-input model, got r = {b.shape[1]}")
        n_mat = getattr(model, "N_", None)
        n_mat = np.zeros((1, *a.shape)) if n_mat is None else np.asarray(n_mat, dtype=float)
        self.model = model
        self.n = int(model.n_states_)
        self.ca = c @ a
        self.cn = c @ n_mat[0]
        self.cb = (c @ b)[:, 0]
        self.bilinear = bool(np.any(n_mat))
        box = model.relift_box() if hasattr(model, "relift_box") else None
        self.lifter = StepLifter(model.embedding_, model.scaling_, model.basis_, box)
        self.box = box
        self.scale = np.asarray(model.scaling_.scale_, dtype=float)
        self.offset = np.asarray(model.scaling_.offset_, dtype=float)
        self.replace = self.lifter.replace
        kept, _ = model.embedding_.layout
        self.kept = np.asarray(kept, dtype=int)
        self.angles = tuple(int(i) for i in model.embedding_.angle_indices) if self.replace else ()
        # Single-sample fast path of the lifting (the rollout's hot loop): the lifter's tables
        # restricted to the variables the basis uses.
        lf = self.lifter
        self._cols = lf.cols
        self._scale_c = self.scale[lf.cols]
        self._offset_c = self.offset[lf.cols]
        self._lo = None if lf.lo is None else lf.lo[lf.cols, 0]
        self._hi = None if lf.hi is None else lf.hi[lf.cols, 0]
        self._exps = np.arange(lf.kmax + 1, dtype=float)[:, None]
        self._gather = lf.rows
        self._g = np.vstack([self.ca, self.cn])
        self._rows = self.ca.shape[0]
        self._fast = self.replace and not lf.functions

    # -- forward -----------------------------------------------------------------------------

    def _states(self, y: NDArray[np.float64], previous: NDArray[np.float64]) -> NDArray[np.float64]:
        """States of one output ``y`` (angles unwrapped against ``previous``)."""
        if not self.replace:
            return y
        x = self.lifter.states_from_output(y[:, None])[:, 0]
        for i in self.angles:
            x[i] = previous[i] + (x[i] - previous[i] + np.pi) % (2 * np.pi) - np.pi
        return x

    def step(self, x: NDArray[np.float64], u: float) -> NDArray[np.float64]:
        """``F(x, u)`` for one state ``(n,)``."""
        psi = self.lifter(self.lifter.embedded(np.asarray(x, dtype=float)[:, None]))[:, 0]
        y = self.ca @ psi + u * (self.cn @ psi) + self.cb * u
        return self._states(y, x)

    def _psi(self, e: NDArray[np.float64]) -> NDArray[np.float64]:
        """``Ψ`` of one embedded sample ``e (m,)`` (clipped), shape ``(d,)``."""
        t = e[self._cols] * self._scale_c + self._offset_c
        if self._lo is not None:
            t = np.fmin(np.fmax(t, self._lo), self._hi)
        tab = self.lifter.power_coefs @ (t**self._exps)  # (K+1, m')
        return tab.ravel()[self._gather].reshape(t.size, -1).prod(axis=0)

    def rollout(
        self,
        x0: NDArray[np.float64],
        u: NDArray[np.float64],
        disturbance: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """States ``x_0 … x_H`` ``(H+1, n)`` under inputs ``u (H,)`` from ``x0 (n,)``.

        ``disturbance (n,)``: a constant added to every step's kept (non-angle) states, the
        offset-free correction of :class:`agents.constrained_mpc.ConstrainedKoopmanMPC` (its
        angle entries are ignored in replace mode).
        """
        u = np.asarray(u, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        d = None if disturbance is None or not np.any(disturbance) else np.asarray(disturbance)
        xs = np.empty((u.size + 1, self.n))
        xs[0] = x0
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if not self._fast:
                for k in range(u.size):
                    xs[k + 1] = self.step(xs[k], float(u[k]))
                    if d is not None:
                        xs[k + 1] += d
                return xs
            # Replace mode: iterate on the embedded variables, normalise each (cos, sin) pair,
            # read the states off once at the end.
            nk, rows, g, cb = self.kept.size, self._rows, self._g, self.cb
            es = np.empty((u.size + 1, rows))
            e = self.lifter.embedded(x0[:, None])[:, 0]
            es[0] = e
            pairs = [(nk + 2 * q, nk + 2 * q + 2) for q in range(len(self.angles))]
            d_kept = None if d is None else d[self.kept]
            for k in range(u.size):
                uk = u[k]
                w = g @ self._psi(e)
                e = w[:rows] + uk * (w[rows:] + cb)
                if d_kept is not None:
                    e[:nk] += d_kept
                for a, b in pairs:
                    e[a:b] /= math.hypot(e[a], e[a + 1])
                es[k + 1] = e
            xs[:, self.kept] = es[:, :nk]
            for q, i in enumerate(self.angles):
                th = np.unwrap(np.arctan2(es[:, nk + 2 * q + 1], es[:, nk + 2 * q]))
                xs[:, i] = th + 2 * np.pi * np.round((x0[i] - th[0]) / (2 * np.pi))
        return xs

    # -- derivatives -------------------------------------------------------------------------

    def jacobians(
        self, xs: NDArray[np.float64], u: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``∂F/∂x (H, n, n)`` and ``∂F/∂u (H, n)`` at states ``xs (H, n)`` and inputs ``u (H,)``.

        The clipping of the lifting counts: a scaled variable on the box has zero derivative.
        """
        xs = np.asarray(xs, dtype=float)
        u = np.asarray(u, dtype=float)
        emb = self.model.embedding_
        e = emb.transform(xs)  # (H, m)
        t = e * self.scale + self.offset
        inside = np.ones_like(t)
        if self.box is not None:
            inside = ((t >= self.box[0]) & (t <= self.box[1])).astype(float)
            t = np.clip(t, self.box[0], self.box[1])
        psi = np.asarray(self.model.basis_(t))  # (H, d)
        jb = np.asarray(self.model.basis_.jacobian(t))  # (H, d, m)
        je = emb.jacobian(xs) * (self.scale[None, :, None] * inside[:, :, None])  # (H, m, n)
        jpsi = jb @ je  # (H, d, n)
        h, d, n = jpsi.shape
        # (C A + u C N) ∂Ψ/∂x as two matrix products over all steps at once.
        flat = jpsi.transpose(1, 0, 2).reshape(d, h * n)
        dy_dx = (self.ca @ flat).reshape(-1, h, n).transpose(1, 0, 2)
        dy_dx += u[:, None, None] * (self.cn @ flat).reshape(-1, h, n).transpose(1, 0, 2)
        cn_psi = psi @ self.cn.T  # (H, rows)
        dy_du = cn_psi + self.cb
        if not self.replace:
            return dy_dx, dy_du
        # rec: kept states read off, θ = atan2(s, c): dθ = (c ds - s dc) / (c² + s²).
        y = psi @ self.ca.T + u[:, None] * (cn_psi + self.cb)
        nk = self.kept.size
        fx = np.empty((h, self.n, n))
        fu = np.empty((h, self.n))
        fx[:, self.kept] = dy_dx[:, :nk]
        fu[:, self.kept] = dy_du[:, :nk]
        for q, i in enumerate(self.angles):
            ic, is_ = nk + 2 * q, nk + 2 * q + 1
            c, s = y[:, ic], y[:, is_]
            rad2 = c * c + s * s
            wc, ws = (-s / rad2), (c / rad2)
            fx[:, i] = wc[:, None] * dy_dx[:, ic] + ws[:, None] * dy_dx[:, is_]
            fu[:, i] = wc * dy_du[:, ic] + ws * dy_du[:, is_]
        return fx, fu

    def linearization(
        self, x: Any, u: float = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(∂F/∂x, ∂F/∂u)`` at one point: ``(n, n)`` and ``(n, 1)`` (e.g. the upright)."""
        fx, fu = self.jacobians(np.asarray(x, dtype=float)[None], np.array([float(u)]))
        return fx[0], fu[0][:, None]
