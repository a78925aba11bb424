"""The vector env's RK4 compiled with numba: the equations of :mod:`pendulum_env.dynamics`, fused.

Optional: it needs numba (the ``fast`` extra); :func:`compiled_kernel_available` says whether it
can be used, and :class:`pendulum_env.vector.CartPendulumVectorEnv` falls back to the numpy
kernel :class:`pendulum_env.batch_kernel.BatchRK4` without it.

The physics is not written again here: the functions of :mod:`pendulum_env.dynamics`
(``rk4_components`` and its stage helpers, arithmetic only) are compiled from their own code
objects, with ``sin``/``cos`` bound to :func:`_sincos`. One compiled pass over the envs steps
RK4, checks the observation bounds, keeps the state of an env whose step failed, and writes the
observation, so a vector-env step costs one call instead of ~70 numpy ufunc calls.

Why a polynomial sin/cos: libm's ``sin``/``cos`` are scalar calls (~10 ns each, eight per RK4
step) that keep LLVM from vectorising the loop over envs. :func:`_sincos` reduces the angle by
π/2 in three parts (Cody-Waite; exact for ``|θ| < 2¹⁹·π/2 ≈ 8·10⁵``, far beyond the
observation bound 10⁴ rad) and evaluates Taylor polynomials of degree 17/18 on ``|r| ≤ π/4``
(truncation below 2⁻⁶⁰), branch-free, so the loop runs on SIMD lanes. Measured: within 2 ulp
of libm over ``|θ| ≤ 10⁴`` (``tests/test_vector.py``), and the RK4 pass at 29 ns per env
against 86 ns with libm (docs/benchmarks.md, "Vector env").

Compiled functions are cached on disk (numba's ``cache=True``). numba invalidates a cache only
when the file of the cached function changes, not when :mod:`pendulum_env.dynamics` does, so
every kernel checks itself once per process against :func:`~pendulum_env.dynamics.rk4_components`
on a fixed batch of states and recompiles without the cache if they disagree.
"""

from __future__ import annotations

import functools
import math
import types
import warnings
from decimal import Decimal, localcontext
from typing import Any

import numpy as np
from numpy.typing import NDArray

import pendulum_env.dynamics as dynamics
from pendulum_env.dynamics import MotionConstants, rk4_components
from pendulum_env.rk4_kernel import RK4Kernel

__all__ = ["CompiledRK4", "compiled_kernel_available"]

# Outcome codes of an env's step, written by the compiled pass.
STEP_OK, STEP_OUT_OF_BOUNDS, STEP_NONFINITE = 0, 1, 2


def _pi_over_two_parts() -> tuple[float, float, float]:
    """π/2 as ``P1 + P2 + P3``, P1 and P2 of 33 significant bits: ``k·P1``, ``k·P2`` are exact."""
    with localcontext() as ctx:
        ctx.prec = 60
        rest = Decimal("1.57079632679489661923132169163975144209858469968755291048747")
        parts = []
        for _ in range(2):
            exponent = math.frexp(float(rest))[1]
            scale = Decimal(2) ** (33 - exponent)
            part = float((rest * scale).to_integral_value(rounding="ROUND_DOWN") / scale)
            parts.append(part)
            rest -= Decimal(part)
        return parts[0], parts[1], float(rest)


_P1, _P2, _P3 = _pi_over_two_parts()
_TWO_OVER_PI = 0.6366197723675814
_ROUND = 6755399441055744.0  # 1.5·2⁵²: (t + R) − R rounds t to the nearest integer, branch-free
_S = tuple((-1.0) ** j / math.factorial(2 * j + 1) for j in range(9))  # sin r / r in r²
_C = tuple((-1.0) ** j / math.factorial(2 * j) for j in range(10))  # cos r in r²


@functools.cache
def _numba() -> Any:
    """The numba module, or None when it is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba


def compiled_kernel_available() -> bool:
    """Whether numba is installed, so that :class:`CompiledRK4` can be built."""
    return _numba() is not None


def _sincos(t: float) -> tuple[float, float]:
    """``(sin t, cos t)`` without libm, branch-free (see the module docstring), ``|t| < 8·10⁵``."""
    s0, s1, s2, s3, s4, s5, s6, s7, s8 = _S
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = _C
    kf = (t * _TWO_OVER_PI + _ROUND) - _ROUND
    r = ((t - kf * _P1) - kf * _P2) - kf * _P3
    z = r * r
    s = r * (
        s0 + z * (s1 + z * (s2 + z * (s3 + z * (s4 + z * (s5 + z * (s6 + z * (s7 + z * s8)))))))
    )
    c = c0 + z * (
        c1 + z * (c2 + z * (c3 + z * (c4 + z * (c5 + z * (c6 + z * (c7 + z * (c8 + z * c9)))))))
    )
    q = np.int64(kf) & 3  # the quadrant: t = (4j + q)·π/2 + r
    swap = (q & 1) == 1
    sin_part = c if swap else s
    cos_part = s if swap else c
    return (1.0 - (q & 2)) * sin_part, (1.0 - ((q + 1) & 2)) * cos_part


def _sin(t: float) -> float:
    return _sincos(t)[0]


def _cos(t: float) -> float:
    return _sincos(t)[1]


def _advance(
    old: NDArray[np.float64],
    new: NDArray[np.float64],
    u: NDArray[np.float64],
    gain: float,
    h: float,
    substeps: int,
    k_values: NDArray[np.float64],
    high: NDArray[np.float64],
    obs: NDArray[np.float64],
    outcome: NDArray[np.int8],
) -> int:
    """Step rows ``[x, θ, v, ω]`` of ``old`` into ``new`` with ``G·u``; returns the failed count.

    An env whose new state is non-finite or outside ``±high`` (rows ``[x, θ, v, ω]``) keeps its
    old state; ``outcome`` gets its :data:`STEP_OK`-style code. ``obs`` gets ``[x, v, θ, ω]``.
    """
    n = u.shape[0]
    k = (
        k_values[0], k_values[1], k_values[2], k_values[3],
        k_values[4], k_values[5], k_values[6], k_values[7],
    )  # fmt: skip
    for sub in range(substeps):  # envs innermost, so that the loop over envs vectorises
        src = old if sub == 0 else new
        for i in range(n):
            x, v, th, w = rk4_components(
                src[0, i], src[2, i], src[1, i], src[3, i], gain * u[i], h, 1, k, _sin, _cos
            )
            new[0, i], new[1, i], new[2, i], new[3, i] = x, th, v, w
    failed = 0
    for i in range(n):
        code = STEP_OK
        for r in range(4):
            value = new[r, i]
            if value - value != 0.0:  # NaN or ±inf
                code = STEP_NONFINITE
            elif code == STEP_OK and not abs(value) <= high[r]:
                code = STEP_OUT_OF_BOUNDS
        outcome[i] = code
        if code != STEP_OK:
            failed += 1
            for r in range(4):
                new[r, i] = old[r, i]
        obs[i, 0], obs[i, 1], obs[i, 2], obs[i, 3] = new[0, i], new[2, i], new[1, i], new[3, i]
    return failed


def _compiled_copy(fn: types.FunctionType, numba: Any, **bindings: Any) -> Any:
    """``fn`` compiled by numba from its own code, with some of its globals rebound."""
    scope = dict(fn.__globals__)
    scope.update(bindings)
    copy = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    return numba.njit(inline="always", error_model="numpy")(copy)


@functools.cache
def _compiled_advance(use_cache: bool) -> Any:
    """The compiled :func:`_advance` (built once per process and cache setting)."""
    numba = _numba()
    jit = functools.partial(numba.njit, inline="always", error_model="numpy")
    sincos = jit(_sincos)
    trig = {"_sincos": sincos}
    stages = {
        name: _compiled_copy(getattr(dynamics, name), numba)
        for name in ("_accelerations", "_euler", "_rk4_sum")
    }
    rk4 = _compiled_copy(dynamics.rk4_components, numba, **stages)
    bindings = {
        "rk4_components": rk4,
        "_sin": _compiled_copy(_sin, numba, **trig),
        "_cos": _compiled_copy(_cos, numba, **trig),
    }
    scope = dict(_advance.__globals__)
    scope.update(bindings)
    advance = types.FunctionType(_advance.__code__, scope, "_advance")
    try:
        return numba.njit(error_model="numpy", cache=use_cache)(advance)
    except RuntimeError:  # no writable cache location
        return numba.njit(error_model="numpy")(advance)


def _agrees_with_dynamics(advance: Any) -> bool:
    """Whether ``advance`` steps a fixed batch as :func:`dynamics.rk4_components` does (1e-12)."""
    rng = np.random.default_rng(12345)
    n, h = 64, 0.01
    old = np.vstack([rng.uniform(-1, 1, n), rng.uniform(-50, 50, n), rng.uniform(-3, 3, n),
                     rng.uniform(-20, 20, n)])  # fmt: skip
    u = rng.uniform(-1, 1, n)
    k = MotionConstants(1.3, 0.2, 0.6, 0.12, -1.962, 14.715, 9.0, 0.4)
    new, obs, outcome = np.empty_like(old), np.empty((n, 4)), np.empty(n, dtype=np.int8)
    high = np.full(4, np.inf)
    advance(old, new, u, k.force_gain, h, 2, np.array(k), high, obs, outcome)
    ref = dynamics.rk4_components(old[0], old[2], old[1], old[3], k.force_gain * u, h, 2, k,
                                  np.sin, np.cos)  # fmt: skip
    got = (new[0], new[2], new[1], new[3])
    return all(np.allclose(a, b, rtol=1e-12, atol=1e-12) for a, b in zip(got, ref, strict=True))


@functools.cache
def checked_advance() -> Any:
    """The compiled step, from numba's cache when that agrees with the current equations."""
    advance = _compiled_advance(True)
    if _agrees_with_dynamics(advance):
        return advance
    advance = _compiled_advance(False)
    if not _agrees_with_dynamics(advance):
        raise RuntimeError("the compiled RK4 disagrees with pendulum_env.dynamics.rk4_components")
    warnings.warn("numba's cached vector-env kernel was stale; recompiled", stacklevel=2)
    return advance


class CompiledRK4(RK4Kernel):
    """Classical RK4 over ``n`` cart-pendulums in one compiled pass (see the module docstring).

    The numba :class:`~pendulum_env.rk4_kernel.RK4Kernel` (constructor parameters there). The
    first instance in a process compiles the kernel (about 3 s, then numba's on-disk cache makes
    it about 0.3 s).
    """

    def __init__(self, k: MotionConstants, n: int, h: float, substeps: int) -> None:
        if not compiled_kernel_available():
            raise ImportError("CompiledRK4 needs numba: pip install 'koopman-pendulum[fast]'")
        self._advance = checked_advance()
        self._k = np.array(k, dtype=np.float64)
        self._gain = float(k.force_gain)
        self._h, self._substeps = float(h), int(substeps)
        self._z = np.zeros((2, 4, n))
        self._cur = 0
        self._ones = np.ones(n)
        self._outcome = np.empty(n, dtype=np.int8)
        self._no_bounds = np.full(4, np.inf)

    @property
    def state(self) -> NDArray[np.float64]:
        return self._z[self._cur]

    @property
    def previous_state(self) -> NDArray[np.float64]:
        return self._z[1 - self._cur]

    def step(self, gu: NDArray[np.float64]) -> NDArray[np.float64]:
        obs = np.empty((self._ones.shape[0], 4))
        gu = np.ascontiguousarray(gu, dtype=np.float64)
        self._run(gu, 1.0, self._no_bounds, obs)
        return self.state

    def advance(
        self, u: NDArray[np.float64], high: NDArray[np.float64], obs: NDArray[np.float64]
    ) -> int:
        return self._run(u, self._gain, high, obs)

    def _run(self, u, gain, high, obs) -> int:
        nxt = 1 - self._cur
        failed = self._advance(
            self._z[self._cur], self._z[nxt], u, gain, self._h, self._substeps, self._k, high,
            obs, self._outcome,
        )  # fmt: skip
        self._cur = nxt
        return int(failed)
