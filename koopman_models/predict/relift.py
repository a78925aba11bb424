r"""The re-lifted predictor (``predictor="relifted"``): retract to the state, re-lift, every step.

.. math::

    \hat x_{k+1} = \operatorname{rec}\!\Big(C\big[(A + \textstyle\sum_i u_{k,i} N_i)\,
    \Psi(\hat x_k) + B u_k\big]\Big), \qquad \hat x_0 = x_0,

with :math:`\Psi(x) = \text{basis}(\operatorname{clip}(S(E(x))))`: before lifting, the scaled
embedded variables ``t`` are clipped to the box ``[lo - μ w, hi + μ w]`` (``lo, hi``: the
scaling's target interval in ``"domain"`` mode, the training range of ``t`` otherwise; ``w = hi -
lo``; ``μ = relift_margin``; ``None`` = no clipping). A polynomial on a bounded box is bounded,
so :math:`\Psi`, and with it every re-lifted rollout, is bounded by construction, whatever
:math:`\rho(A)` is (the recovered states lie in the image of a bounded set under a fixed affine
map; a non-finite ``t`` is clipped too). ``rec`` is the identity in ``trig_mode="append"`` (``C``
gives the states); in ``"replace"`` mode it reads the kept states and
:math:`\theta = \operatorname{atan2}(s, c)`, unwrapped against the previous step (continuous,
on the branch of ``θ_0``). Re-lifting needs only :math:`(\cos\theta, \sin\theta)` of that
angle, i.e. ``(c, s) / |(c, s)|``; the angles themselves are formed once after the loop.

Measured (paper protocol, ``collect_excitation_rollouts(11, 245, seed=s)``, 5 training rollouts
of 222 steps, 3 validation, 3 test; ``PQEDMD("legendre", p=4, q=1, trig=[2],
trig_mode="replace", inputs="bilinear", predictor="relifted")``, d = 50): test ε 0.0085 / 0.0072
/ 0.0004 (seeds 7 / 8 / 9) with ``relift_margin=0.25``, every 10× rollout (inputs repeated)
bounded and within 10× the data range; without clipping (``relift_margin=None``) 0.0019 /
0.0072 / 0.0004, but the 10× rollouts leave the data range; the same fit's lifted rollouts
diverge (ρ(A) ≈ 1.4). A linear-in-u re-lifted model is 5-50× worse on resonant and large-swing
data.

This is pykoop's default prediction (``relift_state=True``) and the "local" predictor of
Mamakoukas et al.; the lifted predictor :math:`z_{k+1} = A z_k + \dots` instead lets the
observables drift off the image of :math:`\Psi`.

Cost: every step is batched over the rollouts (the loop over time steps is inherent), in a
layout with the rollouts on the last axis: the embedding from the previous output, the
univariate recurrence on an ``(m, K+1, B)`` table, one row gather for the products of the
multi-indices, and one product ``[C A; C N_1; …] Ψ`` (``C`` precomposed). Measured: a 10×
validation rollout (3 × 2450 steps, d = 50, replace mode) takes 0.06-0.09 s on a machine shared
with other jobs (load about 5 on 2 cores), about 25 µs per step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "ReliftedStep",
    "StepLifter",
    "clipping_box",
    "monomial_coefficients",
    "relifted_rollout",
    "wrap_angle",
]


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles in ``[-π, π)``."""
    return (a + np.pi) % (2 * np.pi) - np.pi


class StepLifter:
    """``Ψ(clip(S(e)))`` for a batch of embedded variables ``e`` of shape ``(m, B)``.

    Parameters
    ----------
    embedding, scaling, basis : the fitted pipeline of a model.
    box : ndarray, shape (2, m) or (2, m, B), or None
        Clipping box of the scaled variables ``t`` (None: no clipping); ``(2, m, B)``: one box
        per rollout of a batch of ``B``.
    """

    def __init__(self, embedding: Any, scaling: Any, basis: Any, box: np.ndarray | None) -> None:
        self.embedding = embedding
        self.kept, self.features = embedding.layout
        self.m = self.kept.size + len(self.features)
        self.scale = np.asarray(scaling.scale_, dtype=float)[:, None]
        self.offset = np.asarray(scaling.offset_, dtype=float)[:, None]
        bounds = None if box is None else np.asarray(box, dtype=float)
        if bounds is not None and bounds.ndim == 2:
            bounds = bounds[:, :, None]
        self.lo = None if bounds is None else bounds[0]  # (m, 1), or (m, B): a box per rollout
        self.hi = None if bounds is None else bounds[1]
        alpha = np.asarray(basis.indices, dtype=np.int64)
        self.d = alpha.shape[0]
        self.kmax = int(alpha.max())
        self.power_coefs = monomial_coefficients(basis.family, self.kmax)  # (K+1, K+1)
        # Observable l is the product over the variables j used by the basis of
        # table[alpha[l, j], j]: one gather of the rows alpha[l, j] m' + j of the (K+1, m')
        # table (m' variables used).
        self.cols = np.flatnonzero(alpha.any(axis=0))
        mu = self.cols.size
        self.rows = (alpha[:, self.cols] * mu + np.arange(mu)).T.ravel()  # (m' d,)
        self._batch: dict[int, tuple[np.ndarray, ...]] = {}
        self.replace = embedding.trig_mode == "replace" and bool(embedding.angle_indices)
        self.functions = any(kind not in ("cos", "sin") for _, _, kind in self.features)

    def embedded(self, x: np.ndarray) -> np.ndarray:
        """``E(x)`` for states ``x`` of shape ``(n, B)``, shape ``(m, B)`` (no checks)."""
        nk = self.kept.size
        e = np.empty((self.m, x.shape[1]))
        e[:nk] = x[self.kept]
        for p, (_, i, kind) in enumerate(self.features, start=nk):
            if kind == "cos":
                np.cos(x[i], out=e[p])
            elif kind == "sin":
                np.sin(x[i], out=e[p])
            else:
                e[p] = self.embedding.feature_values(kind, x[i])
        return e

    def embedded_from_output(self, y: np.ndarray) -> np.ndarray:
        """``E(rec(y))`` for outputs ``y = C z`` of shape ``(rows, B)`` (states, or the
        embedded variables in replace mode, whose cos/sin pairs are normalised)."""
        if not self.replace:
            return self.embedded(y)
        nk = self.kept.size
        e = np.array(y, dtype=float)
        for q in range(len(self.embedding.angle_indices)):
            c, s = nk + 2 * q, nk + 2 * q + 1
            radius = np.hypot(y[c], y[s])
            np.divide(y[c], radius, out=e[c])
            np.divide(y[s], radius, out=e[s])
        if self.functions:  # features of the recovered state itself
            x = self.states_from_output(y)
            for p, (_, i, kind) in enumerate(self.features, start=nk):
                if kind not in ("cos", "sin"):
                    e[p] = self.embedding.feature_values(kind, x[i])
        return e

    def states_from_output(self, y: np.ndarray) -> np.ndarray:
        """States of outputs ``y (rows, ...)`` (angles in ``(-π, π]`` in replace mode)."""
        if not self.replace:
            return y
        nk = self.kept.size
        x = np.empty((self.embedding.n_states, *y.shape[1:]))
        x[self.kept] = y[:nk]
        for q, i in enumerate(self.embedding.angle_indices):
            x[i] = np.arctan2(y[nk + 2 * q + 1], y[nk + 2 * q])
        return x

    def _for_batch(self, nb: int) -> tuple[np.ndarray, ...]:
        """Scale, offset, box broadcast to ``(m', B)`` (same-shape operations are faster) and
        the ``(K+1, m', B)`` buffer of the powers (row 0 is 1)."""
        if nb not in self._batch:
            full = (self.cols.size, nb)
            cols = self.cols
            arrs = [self.scale[cols], self.offset[cols]]
            if self.lo is not None:
                arrs += [self.lo[cols], self.hi[cols]]
            consts = [np.ascontiguousarray(np.broadcast_to(a, full)) for a in arrs]
            powers = np.ones((self.kmax + 1, *full))
            self._batch[nb] = (powers, *consts)
        return self._batch[nb]

    def __call__(self, e: np.ndarray) -> np.ndarray:
        """``Ψ`` of embedded variables ``e (m, B)``, shape ``(d, B)``."""
        nb = e.shape[1]
        powers, scale, offset, *box = self._for_batch(nb)
        t = powers[min(1, self.kmax)] if self.kmax >= 1 else np.empty(scale.shape)
        np.multiply(e[self.cols] if self.cols.size < self.m else e, scale, out=t)
        t += offset
        if box:  # fmax/fmin: a NaN is clipped too (to the lower bound)
            np.fmax(t, box[0], out=t)
            np.fmin(t, box[1], out=t)
        # Powers t^0 .. t^K, then the univariate values as one product with the coefficients.
        k1 = self.kmax + 1
        for k in range(2, k1):
            np.multiply(powers[k - 1], t, out=powers[k])
        tab = self.power_coefs @ powers.reshape(k1, -1)  # (K+1, m' B)
        g = tab.reshape(-1, nb).take(self.rows, axis=0).reshape(-1, self.d, nb)
        return np.multiply.reduce(g, axis=0)


def monomial_coefficients(family: Any, kmax: int) -> np.ndarray:
    r"""``P`` with :math:`\pi_k(t) = \sum_l P_{kl} t^l` for ``k, l = 0 … kmax``, from the
    three-term recurrence (exact polynomial arithmetic; degrees of the sweeps are <= 6, where the
    power form loses nothing measurable on the clipped box)."""
    p = np.zeros((kmax + 1, kmax + 1))
    p[0, 0] = 1.0
    if kmax >= 1:
        c0, c1 = family.order_one()
        p[1, 0], p[1, 1] = c0, c1
    if kmax >= 2:
        a, b, c = family.recurrence(kmax)
        for k in range(1, kmax):
            p[k + 1, 1:] = a[k] * p[k, :-1]
            p[k + 1] += b[k] * p[k] - c[k] * p[k - 1]
    return p


def relifted_rollout(
    lifter: StepLifter,
    x0: np.ndarray,
    u: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    n: np.ndarray,
    c: np.ndarray,
    *,
    columnwise: bool = False,
) -> np.ndarray:
    """States ``x̂_0 … x̂_T``, shape ``(B, T+1, n)``, of the re-lifted predictor (module doc).

    ``x0`` (B, n), ``u`` (B, T, r); ``a`` (d, d), ``b`` (d, r), ``n`` (r, d, d), ``c`` (rows, d)
    with rows = n (append mode) or m (replace mode). Overflow (only possible without clipping)
    gives inf/nan silently. ``columnwise``: the step's product ``G Ψ`` as one matrix-vector
    product per rollout, so that each rollout of the batch gets the bits it gets alone (a
    matrix-matrix product rounds by the batch).
    """
    nb, n_steps, r = u.shape
    rows = c.shape[0]
    # One product per step: [C A; C N_1; ...; C N_r] Ψ  -> ((1 + r) rows, B).
    g = np.concatenate([c @ a] + [c @ n[i] for i in range(r)], axis=0)
    cbu = np.ascontiguousarray((u @ (c @ b).T).transpose(1, 2, 0))  # (T, rows, B)
    ut = np.ascontiguousarray(u.transpose(1, 2, 0))  # (T, r, B)
    y_all = np.empty((n_steps + 1, rows, nb))
    w_cols = np.empty((nb, g.shape[0], 1)) if columnwise else None
    e = lifter.embedded(x0.T)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(n_steps):
            if w_cols is None:
                w = g @ lifter(e)
            else:
                np.matmul(g, np.ascontiguousarray(lifter(e).T)[:, :, None], out=w_cols)
                w = w_cols[:, :, 0].T
            y = y_all[k + 1]
            np.add(w[:rows], cbu[k], out=y)
            for i in range(r):
                y += ut[k, i] * w[(i + 1) * rows : (i + 2) * rows]
            e = lifter.embedded_from_output(y)
        x = lifter.states_from_output(y_all[1:].transpose(1, 0, 2))  # (n, T, B)
    out = np.empty((nb, n_steps + 1, x0.shape[1]))
    out[:, 0] = x0
    out[:, 1:] = x.transpose(2, 1, 0)
    if lifter.replace:  # continuous angles, from θ_0 on (unwrap keeps the first sample)
        for i in lifter.embedding.angle_indices:
            out[:, :, i] = np.unwrap(out[:, :, i], axis=1)
    return out


def clipping_box(t_range: np.ndarray, margin: float | None) -> np.ndarray | None:
    """Clipping box ``(2, m)`` of the scaled variables: ``t_range`` ``(2, m)`` widened by
    ``margin`` × its width on each side; None for ``margin=None`` or a non-finite range."""
    if margin is None or not np.all(np.isfinite(t_range)):
        return None
    lo, hi = t_range
    w = hi - lo
    return np.array([lo - margin * w, hi + margin * w])


class ReliftedStep:
    """One step of :func:`relifted_rollout`, for stepping a re-lifted model one input at a time.

    The arithmetic is the loop body of :func:`relifted_rollout` (same products, same order), so
    iterating :meth:`step` from :meth:`start` reproduces its outputs. ``a, b, n, c`` as there.
    """

    def __init__(
        self, lifter: StepLifter, a: np.ndarray, b: np.ndarray, n: np.ndarray, c: np.ndarray
    ) -> None:
        self.lifter = lifter
        self.r = b.shape[1]
        self.rows = c.shape[0]
        self.g = np.concatenate([c @ a] + [c @ n[i] for i in range(self.r)], axis=0)
        self.cb = np.ascontiguousarray((c @ b).T)  # (r, rows)

    def start(self, x0: np.ndarray) -> np.ndarray:
        """Embedded variables ``(m, B)`` of states ``x0`` ``(B, n)``."""
        return self.lifter.embedded(np.asarray(x0, dtype=float).T)

    def step(self, e: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, e_next)``: the output ``(rows, B)`` and the next embedded variables, for
        embedded variables ``e`` ``(m, B)`` and inputs ``u`` ``(B, r)``."""
        rows, r = self.rows, self.r
        cbu = np.ascontiguousarray((u @ self.cb).T)  # (rows, B)
        ut = np.ascontiguousarray(u.T)  # (r, B)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            w = self.g @ self.lifter(e)
            y = np.add(w[:rows], cbu)
            for i in range(r):
                y += ut[i] * w[(i + 1) * rows : (i + 2) * rows]
            return y, self.lifter.embedded_from_output(y)

    def states(self, y: np.ndarray) -> np.ndarray:
        """States ``(n, B)`` of outputs ``y`` (angles in ``(-π, π]`` in replace mode)."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self.lifter.states_from_output(y)
