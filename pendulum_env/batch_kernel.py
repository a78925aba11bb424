"""In-place batched RK4 of the cart-pendulum: the vector env's kernel, on preallocated buffers.

:func:`pendulum_env.dynamics.rk4_components` on arrays allocates a fresh temporary for every
operation and calls ``np.sin``/``np.cos`` at each of the four RK4 stages. :class:`BatchRK4` does
the same arithmetic, in the same order, with every ufunc writing into a buffer allocated once
(``out=``), constants held as 0-d arrays (numpy's path for Python-float operands costs about 1 µs
more per call), and three changes that only affect rounding (the results agree with
:func:`rk4_components` to a few ulp, ``tests/test_vector.py`` checks 1e-12):

* ``sin``/``cos`` are evaluated with numpy once per RK4 step, at the step's start angle ``θ``.
  The stage angles ``θ + δ`` (``δ = h/2·ω₁``, ``h/2·ω₂``, ``h·ω₃``) use the addition theorem
  with short Taylor polynomials of ``sin δ`` and ``1 − cos δ``, whose degree is chosen from the
  largest ``|δ|`` of the batch so that the truncation error stays below 2⁻⁵⁶; a batch with a
  ``|δ|`` too large for the longest polynomial (or a non-finite one) uses ``np.sin``/``np.cos``.
  libm's sin/cos cost about 10 ns per element, more than the rest of a stage together.
* the terms ``−m g sin θ`` and ``(M + m) g sin θ`` are formed in one broadcast multiply, and
  the two divisions by ``D`` and ``l D`` in one.

Layout: each stage has a ``(6, n)`` buffer ``[x, θ, v, ω, v̇, ω̇]``; rows 0-3 are the stage state
and rows 2-5 its derivative ``[ẋ, θ̇, v̇, ω̇]``, so both are contiguous views of one array and the
stage state needs no copy into the derivative.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pendulum_env.dynamics import MotionConstants
from pendulum_env.rk4_kernel import RK4Kernel

__all__ = ["BatchRK4"]

#: Taylor coefficients of sin δ / δ and (1 − cos δ) / δ², in powers of z = δ²: 1/(2j+1)!·(−1)^j
#: and 1/(2j+2)!·(−1)^j.
_SIN_COEF = tuple((-1.0) ** j / math.factorial(2 * j + 1) for j in range(9))
_OMC_COEF = tuple((-1.0) ** j / math.factorial(2 * j + 2) for j in range(9))
#: Largest z = δ² for which the first k coefficients (index k) leave a truncation error below
#: 2⁻⁵⁶ (1/16 ulp of 1): |δ|^(2k+1)/(2k+1)! ≤ 2⁻⁵⁶.
_Z_LIMIT = tuple(
    (math.factorial(2 * k + 1) * 2.0**-56) ** (2.0 / (2 * k + 1)) for k in range(len(_SIN_COEF))
)
_MIN_TERMS = 2  # the shortest polynomials used: sin δ ≈ δ(1 − z/6), 1 − cos δ ≈ z(1/2 − z/24)
#: Smallest batch for the polynomials: they cost ~14 ufunc calls of ~0.6 µs overhead each, np.sin
#: with np.cos ~20 ns per element, so below ~700 envs (measured) libm is faster.
POLY_TRIG_MIN_BATCH = 512


def _zero_d(value: float) -> NDArray[np.float64]:
    return np.array(value, dtype=np.float64)


class BatchRK4(RK4Kernel):
    """Classical RK4 over ``n`` cart-pendulums on preallocated buffers (see the module docstring).

    The numpy :class:`~pendulum_env.rk4_kernel.RK4Kernel` (constructor parameters there).
    """

    def __init__(self, k: MotionConstants, n: int, h: float, substeps: int) -> None:
        M, m, l, ml, neg_mg, Mmg, _, mu = k
        self._M, self._m, self._l = _zero_d(M), _zero_d(m), _zero_d(l)
        self._ml, self._mu = _zero_d(ml), _zero_d(mu)
        self._neg_mg, self._Mmg = _zero_d(neg_mg), _zero_d(Mmg)
        self._h2, self._h, self._h6, self._two = (_zero_d(c) for c in (0.5 * h, h, h / 6.0, 2.0))
        self._substeps = substeps
        self._gain = _zero_d(k.force_gain)
        self._gu = np.empty(n)
        self._absolute = np.empty((4, n))
        self._in_bounds = np.empty((4, n), dtype=np.bool_)
        self._outcome = np.zeros(n, dtype=np.int8)
        self._poly_trig = n >= POLY_TRIG_MIN_BATCH
        # Buffers: two state buffers used in turn (the new state cannot overwrite the old one
        # while the stages read it) and three stage buffers.
        self._z = np.zeros((5, 6, n))
        self._cur = 0
        # With one substep the other state buffer still holds the step's start.
        self._start = None if substeps == 1 else np.empty((4, n))
        self._acc = np.empty((4, n))
        self._w = np.empty((4, n))  # c·[ω, v̇, ω̇] of a stage update in rows 1-3, then trig
        self._sc = np.empty((2, n))  # [sin θ, cos θ] at the step's start
        self._rot = np.empty((3, n))  # [cos θ, −sin θ, −cos θ]
        self._stage_sc = np.empty((2, n))  # [sin, cos] of a stage angle
        self._poly = np.empty((2, n))  # [sin δ / δ, (1 − cos δ)/δ²], then [sin δ, 1 − cos δ]
        self._t1 = np.empty((2, n))
        self._t2 = np.empty((2, n))
        self._dd = np.empty((2, n))  # [D, l D]
        self._a = np.empty(n)
        self._f = np.empty(n)
        self._rows = [
            (*(self._sc if i < 2 else self._stage_sc), b[2], b[3], b[4:6], b[4], b[5])
            for i, b in enumerate(self._z)
        ]
        # full rows rather than broadcast columns, for numpy's same-shape fast path
        self._coef = [
            np.repeat([[_SIN_COEF[j]], [_OMC_COEF[j]]], n, axis=1) for j in range(len(_SIN_COEF))
        ]

    @property
    def state(self) -> NDArray[np.float64]:
        return self._z[self._cur, :4]

    @property
    def previous_state(self) -> NDArray[np.float64]:
        if self._start is not None:
            return self._start
        return self._z[1 - self._cur, :4]

    def advance(
        self, u: NDArray[np.float64], high: NDArray[np.float64], obs: NDArray[np.float64]
    ) -> int:
        np.multiply(u, self._gain, out=self._gu)
        with np.errstate(all="ignore"):  # overflow is detected below, not warned about
            new = self.step(self._gu)
            np.abs(new, out=self._absolute)
            # NaN compares False, so this also rejects non-finite states.
            np.less_equal(self._absolute, high[:, None], out=self._in_bounds)
        failed = 0
        if not self._in_bounds.all():
            valid = self._in_bounds.all(axis=0)
            finite = np.isfinite(new).all(axis=0)
            self._outcome[:] = np.where(valid, 0, np.where(finite, 1, 2))
            new[:, ~valid] = self.previous_state[:, ~valid]
            failed = int((~valid).sum())
        x, th, v, w = new
        # one column at a time: a (4, n) → (n, 4) transposing copy takes numpy about 3× longer
        obs[:, 0] = x
        obs[:, 1] = v
        obs[:, 2] = th
        obs[:, 3] = w
        return failed

    def step(self, gu: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._start is not None:
            np.copyto(self._start, self.state)
        for _ in range(self._substeps):
            self._rk4(gu)
        return self.state

    def _rk4(self, gu: NDArray[np.float64]) -> None:
        z = self._z
        s, z2, z3, z4 = z[self._cur], z[2], z[3], z[4]
        sc = self._sc
        np.sin(s[1], out=sc[0])
        np.cos(s[1], out=sc[1])
        np.copyto(self._rot[0], sc[1])
        np.negative(sc, out=self._rot[1:3])
        self._accelerations(self._rows[self._cur], gu)
        w = self._w
        for prev, i, c in ((s, 2, self._h2), (z2, 3, self._h2), (z3, 4, self._h)):
            stage = z[i]
            np.multiply(prev[3:6], c, out=w[1:4])  # c·[ω, v̇, ω̇] of the previous stage
            np.add(w[1:4], s[1:4], out=stage[1:4])  # the stage's [θ, v, ω]
            self._stage_trig(stage[1])
            self._accelerations(self._rows[i], gu)
        nxt = 1 - self._cur
        acc, k1, k2, k3, k4 = self._acc, s[2:6], z2[2:6], z3[2:6], z4[2:6]
        # y + h/6 (k1 + 2 k2 + 2 k3 + k4), in the order of dynamics._rk4_sum
        np.add(k2, k3, out=acc)
        acc *= self._two
        acc += k1
        acc += k4
        acc *= self._h6
        np.add(acc, s[0:4], out=z[nxt, 0:4])
        self._cur = nxt

    def _stage_trig(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """``[sin, cos]`` of the stage angle ``θ + δ``, ``δ = self._w[1]``, ``theta`` their sum."""
        out, w = self._stage_sc, self._w
        terms = 0
        if self._poly_trig:
            # w becomes [δ, δ, δ², δ²]: every operand below then has its output's shape (numpy's
            # fast path; broadcasting a row over two costs about 1 µs more per call).
            np.copyto(w[0], w[1])
            np.multiply(w[0:2], w[0:2], out=w[2:4])
            zmax = float(np.maximum.reduce(w[2]))  # NaN fails every comparison below
            terms = next((k for k in range(_MIN_TERMS, len(_Z_LIMIT)) if zmax <= _Z_LIMIT[k]), 0)
        if not terms:
            np.sin(theta, out=out[0])
            np.cos(theta, out=out[1])
            return out
        zz = w[2:4]
        poly, coef = self._poly, self._coef
        np.multiply(coef[terms - 1], zz, out=poly)  # Horner in z on both polynomials at once
        poly += coef[terms - 2]
        for j in range(terms - 3, -1, -1):
            poly *= zz
            poly += coef[j]
        poly *= w[1:3]  # [sin δ, 1 − cos δ]
        # sin(θ+δ) = S + (C sin δ − S (1 − cos δ)), cos(θ+δ) = C + (−S sin δ − C (1 − cos δ))
        t1, t2, rot = self._t1, self._t2, self._rot
        np.multiply(rot[0:2], poly, out=t1)
        np.multiply(rot[1:3], poly, out=t2)
        np.add(t1[0], t1[1], out=out[0])
        out[0] += self._sc[0]
        np.add(t2[0], t2[1], out=out[1])
        out[1] += self._sc[1]
        return out

    def _accelerations(self, rows: tuple[NDArray[np.float64], ...], gu: NDArray[np.float64]):
        """Write ``v̇, ω̇`` of a stage into its rows 4, 5, in the operation order of dynamics.

        ``rows`` are views made once (a view costs ~0.1 µs): sin and cos of the stage angle, its
        ``v`` and ``ω``, rows 4-5 and rows 4 and 5 of its buffer.
        """
        s, c, v, w, num, num0, num1 = rows
        a, f, dd, d, ld = self._a, self._f, self._dd, self._dd[0], self._dd[1]
        np.multiply(s, self._m, out=d)
        d *= s
        d += self._M  # D = M + m sin²θ
        np.multiply(w, w, out=a)
        a *= s
        a *= self._ml
        a += gu
        np.multiply(v, self._mu, out=f)
        a -= f  # F + m l ω² sin θ, with F = G u − μx v
        np.multiply(s, self._neg_mg, out=num0)
        num0 *= c
        num0 += a
        np.multiply(c, a, out=f)
        np.multiply(s, self._Mmg, out=num1)
        num1 -= f
        np.multiply(d, self._l, out=ld)
        num /= dd  # [v̇, ω̇] = [(F + m l ω² s − m g s c) / D, ((M + m) g s − c (…)) / (l D)]
