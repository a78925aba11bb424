"""Cart-pendulum physics: parameters, equations of motion, fixed-step RK4, energy, linearization.

State ``s = [x, v, θ, ω]``: cart position [m], cart velocity [m/s], rod angle [rad] (``θ = 0``
upright, ``θ = π`` hanging, kept continuous), angular velocity [rad/s]. Input ``u`` is the
normalized motor command; the force on the cart is ``F = G·u − μx·v`` [N]. The equations of
motion are the Lagrangian ones of DESIGN.md (a point mass ``m`` at the end of a massless rod of
length ``l`` on a cart of mass ``M``), with ``D = M + m sin²θ``::

    v̇ = (F + m l ω² sin θ − m g sin θ cos θ) / D
    ω̇ = ((M + m) g sin θ − cos θ (F + m l ω² sin θ)) / (l D)

The formulas are written once, in :func:`_accelerations` and :func:`rk4_components`, using only
arithmetic on their arguments and the ``sin``/``cos`` callables they are given. The same code
therefore runs on Python floats with :mod:`math` (the single env's fast path, where numpy's
per-call overhead would dominate) and on numpy arrays of any shape (the batched API below).
The vector env compiles these same functions with numba when it is installed
(:mod:`pendulum_env.compiled_kernel`), or steps :class:`pendulum_env.batch_kernel.BatchRK4`, the
same operations in place on preallocated buffers (both tested against :func:`rk4_components` to
1e-12).

The fast-path kernel
--------------------
:func:`motion_constants` and :func:`rk4_components` are the kernel the envs step with; the
batched :func:`rk4_step` and :func:`derivatives` are thin wrappers of it. Why a kernel on
components: measured on the development machine (one RK4 sub-step, Table 1 parameters), the
kernel on Python floats with :mod:`math` takes about 3 µs, :func:`rk4_step` on a ``(4,)`` array
about 32 µs (numpy's per-call overhead on tiny arrays: ``np.sin``, ``np.stack``, broadcasting),
and a whole ``CartPendulumEnv.step`` about 6 µs. So the single env steps its state as four
floats through :func:`rk4_components`; the vector env runs the same code on arrays over envs,
where numpy's overhead is shared by all of them. ``scripts/bench_env.py`` measures the envs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pendulum_env.validation import check_integer

__all__ = [
    "CartPendulumParams",
    "MotionConstants",
    "derivatives",
    "energy",
    "linearize_upright",
    "motion_constants",
    "rk4_components",
    "rk4_step",
    "wrap_angle",
]

_TWO_PI = 2.0 * math.pi
# The same constants as 0-d arrays: numpy takes about 1 µs longer per call with a Python float.
_TWO_PI_0D, _PI_0D = np.array(_TWO_PI), np.array(math.pi)


@dataclass(frozen=True)
class CartPendulumParams:
    """Physical parameters of the cart-pendulum (the paper's Table 1 by default).

    Parameters
    ----------
    cart_mass : float
        Cart mass ``M`` [kg], > 0.
    pole_mass : float
        Point mass ``m`` at the end of the rod [kg], > 0.
    gravity : float
        Gravitational acceleration ``g`` [m/s²], finite (may be 0 or negative for tests).
    pole_length : float
        Distance ``l`` from the pivot to the point mass [m], > 0.
    cart_friction : float
        Viscous cart friction ``μx`` [N·s/m], finite and >= 0.
    force_gain : float
        Motor gain ``G`` [N per unit of normalized command], finite.

    Raises
    ------
    ValueError
        If a value is not a finite real number, a mass or the length is not positive, or the
        friction is negative.
    """

    cart_mass: float = 1.12
    pole_mass: float = 0.0905
    gravity: float = 9.81
    pole_length: float = 0.365
    cart_friction: float = 6.65
    force_gain: float = 7.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{f.name} must be a real number, got {value!r}") from None
            if not math.isfinite(number):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
            # Store plain floats so that arithmetic in the hot path is on Python floats.
            object.__setattr__(self, f.name, number)
        for name in ("cart_mass", "pole_mass", "pole_length"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.cart_friction < 0.0:
            raise ValueError(f"cart_friction must be >= 0, got {self.cart_friction!r}")

    def as_dict(self) -> dict[str, float]:
        """Return the parameters as a plain ``{name: value}`` dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class MotionConstants(NamedTuple):
    """The parameter products the equations of motion use, computed once per env.

    A plain tuple (indexing and unpacking cost what a tuple's do, which matters in the single
    env's hot path); the fields name what each entry is.
    """

    cart_mass: float  #: M [kg]
    pole_mass: float  #: m [kg]
    pole_length: float  #: l [m]
    pole_mass_length: float  #: m l [kg·m]
    neg_pole_weight: float  #: −m g [N]
    total_weight: float  #: (M + m) g [N]
    force_gain: float  #: G [N per unit of command]
    cart_friction: float  #: μx [N·s/m]


def motion_constants(params: CartPendulumParams) -> MotionConstants:
    """The constants of :func:`rk4_components`: ``(M, m, l, m l, −m g, (M+m) g, G, μx)``.

    Parameters
    ----------
    params : CartPendulumParams

    Returns
    -------
    MotionConstants
        SI units as listed on :class:`MotionConstants`.
    """
    M, m, l = params.cart_mass, params.pole_mass, params.pole_length
    g = params.gravity
    return MotionConstants(
        M, m, l, m * l, -m * g, (M + m) * g, params.force_gain, params.cart_friction
    )


# The two functions below are the only place the equations of motion are written. They use
# arithmetic only (augmented assignments act in place on fresh numpy temporaries, which saves
# allocations in the vector env, and simply rebind Python floats), so they run unchanged on floats
# with math.sin/math.cos (the single env's fast path, where numpy's per-call overhead would
# dominate) and on equally shaped numpy arrays with np.sin/np.cos. They never modify an argument.


def _accelerations(s: Any, c: Any, v: Any, w: Any, gu: Any, k: MotionConstants) -> tuple[Any, Any]:
    """Cart and angular accelerations (v̇, ω̇) from sin θ, cos θ, v, ω and the motor force G·u."""
    M, _, l, ml, neg_mg, Mmg, _, mu = k
    d = k[1] * s
    d *= s
    d += M  # D = M + m sin²θ
    a = w * w
    a *= s
    a *= ml
    a += gu
    a -= mu * v  # F + m l ω² sin θ, with F = G u − μx v
    vdot = neg_mg * s
    vdot *= c
    vdot += a
    vdot /= d  # (F + m l ω² sin θ − m g sin θ cos θ) / D
    wdot = Mmg * s
    wdot -= c * a
    d *= l
    wdot /= d  # ((M + m) g sin θ − cos θ (F + m l ω² sin θ)) / (l D)
    return vdot, wdot


def _euler(h: float, slope: Any, y: Any) -> Any:
    """``y + h·slope`` as a fresh value (the stage states of RK4)."""
    out = h * slope
    out += y
    return out


def _rk4_sum(k1: Any, k2: Any, k3: Any, k4: Any, h6: float, y: Any) -> Any:
    """``y + h/6 (k1 + 2 k2 + 2 k3 + k4)``, accumulated in ``k2`` (a stage temporary)."""
    k2 += k3
    k2 *= 2.0
    k2 += k1
    k2 += k4
    k2 *= h6
    k2 += y
    return k2


def rk4_components(
    x: Any,
    v: Any,
    th: Any,
    w: Any,
    gu: Any,
    h: float,
    substeps: int,
    k: MotionConstants,
    sin: Callable[[Any], Any],
    cos: Callable[[Any], Any],
) -> tuple[Any, Any, Any, Any]:
    """Advance ``(x, v, θ, ω)`` by ``substeps`` classical RK4 steps of ``h`` with ``G·u`` held.

    The kernel of every simulation in the package (module docstring): the single env calls it
    on Python floats with ``math.sin``/``math.cos`` (its float fast path), the vector env and
    :func:`rk4_step` on numpy arrays with ``np.sin``/``np.cos``. Only arithmetic is used, so
    both give the same floating-point operations.

    Parameters
    ----------
    x, v, th, w : float or ndarray (all of one shape)
        Cart position [m], cart velocity [m/s], rod angle [rad], angular velocity [rad/s].
    gu : float or ndarray
        Motor force ``G·u`` [N] (``k.force_gain * u``), held over the interval; the friction
        ``μx·v`` is added inside.
    h : float
        Length of one RK4 step [s] (``dt / substeps``).
    substeps : int
        Number of RK4 steps, >= 1 (not checked here: the callers validate once).
    k : MotionConstants
        From :func:`motion_constants`.
    sin, cos : callable
        ``math.sin``/``math.cos`` for floats, ``np.sin``/``np.cos`` for arrays.

    Returns
    -------
    tuple
        The new ``(x, v, θ, ω)``; the arguments are not modified (arrays are fresh).

    Notes
    -----
    sin/cos are evaluated once per stage (two calls), the only transcendental work.
    """
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        # Stage k evaluates the accelerations at (θ_k, v_k, ω_k); ẋ = v and θ̇ = ω directly.
        a1, b1 = _accelerations(sin(th), cos(th), v, w, gu, k)
        v2, w2, t2 = _euler(h2, a1, v), _euler(h2, b1, w), _euler(h2, w, th)
        a2, b2 = _accelerations(sin(t2), cos(t2), v2, w2, gu, k)
        v3, w3, t3 = _euler(h2, a2, v), _euler(h2, b2, w), _euler(h2, w2, th)
        a3, b3 = _accelerations(sin(t3), cos(t3), v3, w3, gu, k)
        v4, w4, t4 = _euler(h, a3, v), _euler(h, b3, w), _euler(h, w3, th)
        a4, b4 = _accelerations(sin(t4), cos(t4), v4, w4, gu, k)
        x, th, v, w = (
            _rk4_sum(v, v2, v3, v4, h6, x),
            _rk4_sum(w, w2, w3, w4, h6, th),
            _rk4_sum(a1, a2, a3, a4, h6, v),
            _rk4_sum(b1, b2, b3, b4, h6, w),
        )
    return x, v, th, w


def _as_input(u: ArrayLike, batch_shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Input as an array broadcastable to ``batch_shape``; a trailing axis of size 1 is dropped."""
    u = np.asarray(u, dtype=np.float64)
    if u.ndim == len(batch_shape) + 1 and u.shape[-1] == 1:
        u = u[..., 0]
    try:
        ok = np.broadcast_shapes(u.shape, batch_shape) == batch_shape
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"input u of shape {u.shape} does not match state batch shape {batch_shape} "
            f"(expected {batch_shape} or {(*batch_shape, 1)})"
        )
    return u


def _as_state(state: ArrayLike) -> NDArray[np.float64]:
    state = np.asarray(state, dtype=np.float64)
    if state.ndim < 1 or state.shape[-1] != 4:
        raise ValueError(f"state must have shape (..., 4), got {state.shape}")
    return state


def _state_input_constants(
    state: ArrayLike, u: ArrayLike, params: CartPendulumParams | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], MotionConstants]:
    """The checked state and input arrays and the motion constants (Table 1 without params)."""
    state = _as_state(state)
    u = _as_input(u, state.shape[:-1])
    return state, u, motion_constants(CartPendulumParams() if params is None else params)


def derivatives(
    state: ArrayLike, u: ArrayLike, params: CartPendulumParams | None = None
) -> NDArray[np.float64]:
    """Time derivative ``[v, v̇, ω, ω̇]`` of the state, batched over leading axes.

    Parameters
    ----------
    state : array_like, shape (..., 4)
        ``[x [m], v [m/s], θ [rad], ω [rad/s]]``.
    u : array_like, shape (...) or (..., 1)
        Normalized motor command (force ``G·u`` [N]); not clipped here.
    params : CartPendulumParams, optional
        Physical parameters (Table 1 defaults when omitted).

    Returns
    -------
    ndarray, shape (..., 4)
        ``[m/s, m/s², rad/s, rad/s²]``.
    """
    state, u, k = _state_input_constants(state, u, params)
    v, th, w = state[..., 1], state[..., 2], state[..., 3]
    vdot, wdot = _accelerations(np.sin(th), np.cos(th), v, w, k[6] * u, k)
    return np.stack(np.broadcast_arrays(v, vdot, w, wdot), axis=-1)


def rk4_step(
    state: ArrayLike,
    u: ArrayLike,
    dt: float,
    substeps: int = 1,
    params: CartPendulumParams | None = None,
) -> NDArray[np.float64]:
    """Advance the state by ``dt`` with ``substeps`` RK4 steps, the input held over ``dt`` (ZOH).

    Parameters
    ----------
    state, u, params
        As in :func:`derivatives`; ``u`` is held constant over the interval.
    dt : float
        Interval [s], > 0.
    substeps : int
        Number of equal RK4 steps per ``dt``, >= 1.

    Returns
    -------
    ndarray, shape (..., 4)
        The state after ``dt`` (a new array).
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a finite positive number of seconds, got {dt!r}")
    substeps = check_integer("substeps", substeps)
    state, u, k = _state_input_constants(state, u, params)
    out = rk4_components(
        state[..., 0],
        state[..., 1],
        state[..., 2],
        state[..., 3],
        k[6] * u,
        dt / substeps,
        substeps,
        k,
        np.sin,
        np.cos,
    )
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def energy(state: ArrayLike, params: CartPendulumParams | None = None) -> NDArray[np.float64]:
    """Total mechanical energy [J], batched over leading axes.

    ``E = ½(M+m)v² + m l v ω cos θ + ½ m l² ω² + m g l cos θ`` (zero potential at the pivot
    height), conserved when ``cart_friction = 0`` and ``u = 0``.

    Parameters
    ----------
    state : array_like, shape (..., 4)
    params : CartPendulumParams, optional

    Returns
    -------
    ndarray, shape (...)
    """
    params = CartPendulumParams() if params is None else params
    state = _as_state(state)
    M, m, l, g = params.cart_mass, params.pole_mass, params.pole_length, params.gravity
    v, th, w = state[..., 1], state[..., 2], state[..., 3]
    c = np.cos(th)
    return 0.5 * (M + m) * v * v + m * l * v * w * c + 0.5 * m * l * l * w * w + m * g * l * c


def linearize_upright(
    params: CartPendulumParams | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Continuous-time linearization ``ṡ ≈ A_c s + B_c u`` at the upright equilibrium.

    At ``θ = 0``, ``ω = 0``, ``v = 0`` (any ``x``), ``D = M``, and with ``F = G u − μx v``::

        v̇ = (F − m g θ) / M
        ω̇ = ((M + m) g θ − F) / (l M)

    Parameters
    ----------
    params : CartPendulumParams, optional

    Returns
    -------
    A_c : ndarray, shape (4, 4)
        [1/s] and [1/s²] entries for the state ``[x, v, θ, ω]``.
    B_c : ndarray, shape (4, 1)
        Response to the normalized command ``u``.
    """
    params = CartPendulumParams() if params is None else params
    M, m, l = params.cart_mass, params.pole_mass, params.pole_length
    g, mu, G = params.gravity, params.cart_friction, params.force_gain
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -mu / M, -m * g / M, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, mu / (l * M), (M + m) * g / (l * M), 0.0],
        ]
    )
    B = np.array([[0.0], [G / M], [0.0], [-G / (l * M)]])
    return A, B


def wrap_angle(theta: Any) -> Any:
    """Wrap an angle [rad] to (−π, π]; floats stay floats, arrays stay arrays."""
    if isinstance(theta, float):
        if math.isfinite(theta):  # the scalar fast path (math.ceil rejects inf and nan)
            return theta - _TWO_PI * math.ceil((theta - math.pi) / _TWO_PI)
        return math.nan
    theta = np.asarray(theta, dtype=np.float64)
    return theta - _TWO_PI_0D * np.ceil((theta - _PI_0D) / _TWO_PI_0D)
