r"""Standalone runtime of an exported controller for the rig's real-time loop (numpy only).

This module imports only the standard library and numpy: it can be copied next to the rig's
loop on its own, without gymnasium, torch, scipy or the rest of the project. It reads the
``controller.json`` that ``koopman-pendulum lqr --model PATH`` writes
(:func:`agents.rig_design.write_runtime_file`) and gives ``u = controller.step(observation)``::

    from agents.runtime import load_runtime
    ctrl = load_runtime("results/rig/controller.json")
    while running:
        u = ctrl.step(read_state())      # [x, v, θ, ω] in the units of the file
        write_command(u[0])

Two laws, both on the deviation ``e = x − x_op`` with the angle states wrapped to the branch
nearest ``x_op`` (a rod that turned over is the same upright):

``"lqr"`` (:class:`LinearFeedback`)
    ``u = clip(u_op − K e, u_min, u_max)``.
``"mpc"`` (:class:`LinearMPC`)
    The condensed QP of a linear MPC on the model's linearization at the operating point,
    over ``n_blocks`` input blocks ``U`` (deviations from ``u_op``, single input):
    ``min ½ Uᵀ H U + (F e)ᵀ U`` subject to ``u_min − u_op ≤ U ≤ u_max − u_op`` and, for the
    track state, ``|x_op + Φ e + S U| ≤ track_max`` at every block end. It is solved by a
    fixed number of ADMM iterations (OSQP's splitting with a constant step ``ρ`` and the
    factorisation done once, here an explicit inverse of the small KKT matrix), so that a
    control step takes a bounded time and needs no solver library. The first input of the plan
    is applied, clipped to the input bound whatever the iterate: a track constraint that the
    cart has already crossed (no feasible plan) still gives a bounded command.

Both accept one observation ``(n,)`` or a batch ``(N, n)`` and are memoryless (the MPC starts
every solve from the same point), so a step depends on the observation only. The MPC keeps its
ADMM work buffers on the instance: one instance per thread.

The file is JSON: every number of a Python float is written with ``repr`` (shortest round trip),
so the loaded arrays equal the exported ones bit for bit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "RUNTIME_FORMAT",
    "RUNTIME_VERSION",
    "LinearFeedback",
    "LinearMPC",
    "RuntimeFileError",
    "from_document",
    "load_runtime",
]

_TWO_PI = 2.0 * math.pi
RUNTIME_FORMAT = "koopman-pendulum.controller"
RUNTIME_VERSION = 1


class RuntimeFileError(ValueError):
    """A controller file that cannot be used; the message names the file and the problem."""


def _matrix(doc: dict[str, Any], key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    """``doc[key]`` as a finite float array of ``shape`` (``-1``: any length)."""
    if key not in doc:
        raise RuntimeFileError(f"{where}: the key {key!r} is missing")
    try:
        arr = np.asarray(doc[key], dtype=float)
    except (TypeError, ValueError) as exc:
        raise RuntimeFileError(f"{where}: {key!r} is not an array of numbers ({exc})") from exc
    want = tuple(arr.shape[i] if s == -1 else s for i, s in enumerate(shape))
    if arr.shape != want:
        raise RuntimeFileError(f"{where}: {key!r} has shape {arr.shape}, expected {want}")
    if not np.all(np.isfinite(arr)):
        raise RuntimeFileError(f"{where}: {key!r} has non-finite values")
    return arr


class _Law:
    """What both laws share: the operating point, the input bounds and the angle wrap."""

    kind = ""

    def __init__(
        self,
        x_op: np.ndarray,
        u_op: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
        angle_states: tuple[int, ...],
        dt: float,
    ) -> None:
        self.x_op = np.asarray(x_op, dtype=float)
        self.u_op = np.asarray(u_op, dtype=float)
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)
        self.angle_states = tuple(int(i) for i in angle_states)
        self.dt = float(dt)
        self.n_states = self.x_op.size
        if np.any(self.u_min > self.u_max):
            raise ValueError(f"u_min {self.u_min} is above u_max {self.u_max}")

    def deviation(self, observation: Any) -> tuple[np.ndarray, bool]:
        """``e = x − x_op`` ``(N, n)``, angles wrapped to (−π, π], and whether one came."""
        x = np.asarray(observation, dtype=float)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.n_states:
            n = self.n_states
            raise ValueError(f"observation must have shape ({n},) or (N, {n}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("observation must be finite")
        e = x - self.x_op
        for i in self.angle_states:
            e[:, i] -= 2.0 * math.pi * np.round(e[:, i] / (2.0 * math.pi))
        return e, single

    def finish(self, du: np.ndarray, single: bool) -> np.ndarray:
        u = np.clip(self.u_op + du, self.u_min, self.u_max)
        return u[0] if single else u

    def common_document(self) -> dict[str, Any]:
        return {
            "format": RUNTIME_FORMAT,
            "version": RUNTIME_VERSION,
            "kind": self.kind,
            "x_op": self.x_op.tolist(),
            "u_op": self.u_op.tolist(),
            "u_min": self.u_min.tolist(),
            "u_max": self.u_max.tolist(),
            "angle_states": list(self.angle_states),
            "dt": self.dt,
        }


class LinearFeedback(_Law):
    """``u = clip(u_op − K (x − x_op), u_min, u_max)``.

    Parameters
    ----------
    K : ndarray, shape (r, n)
        Gain [input unit per state unit].
    x_op : ndarray, shape (n,)
        Operating point (states in the file's units, e.g. [m, m/s, rad, rad/s]).
    u_op, u_min, u_max : ndarray, shape (r,)
        Input at the operating point and the input bounds (normalized command).
    angle_states : tuple of int
        State indices wrapped to the branch nearest ``x_op``.
    dt : float
        Sampling period [s] the gain was designed for.
    """

    kind = "lqr"

    def __init__(self, K: Any, x_op: Any, u_op: Any, u_min: Any, u_max: Any, *,
                 angle_states: tuple[int, ...] = (), dt: float) -> None:  # fmt: skip
        super().__init__(x_op, u_op, u_min, u_max, angle_states, dt)
        self.K = np.asarray(K, dtype=float)
        self._Kt = np.ascontiguousarray(self.K.T)
        self._single_shape = (self.n_states,)

    def step(self, observation: Any) -> np.ndarray:
        """Command ``(r,)`` for an observation ``(n,)``, ``(N, r)`` for ``(N, n)``."""
        x = np.asarray(observation, dtype=float)
        if x.shape == self._single_shape and math.isfinite(x.sum()):
            return self._step_one(x)
        e, single = self.deviation(observation)
        return self.finish(-(e @ self._Kt), single)

    def _step_one(self, x: np.ndarray) -> np.ndarray:
        """The rig loop's case, one finite observation: the same arithmetic as the general path
        (bit for bit) with a third of its numpy calls, about 2.3× faster a step."""
        e = x - self.x_op
        for i in self.angle_states:
            e[i] -= _TWO_PI * round(e[i] / _TWO_PI)
        du = -(e[None, :] @ self._Kt)
        return np.minimum(np.maximum(self.u_op + du[0], self.u_min), self.u_max)

    def to_document(self) -> dict[str, Any]:
        """The JSON-able document :func:`from_document` reads."""
        return {**self.common_document(), "K": self.K.tolist()}


class LinearMPC(_Law):
    """Linear MPC with input and track bounds, fixed-iteration ADMM (module docstring).

    Parameters
    ----------
    H : ndarray, shape (nb, nb)
        Hessian of the condensed cost (symmetric positive definite).
    F : ndarray, shape (nb, n)
        Linear term of the cost per unit of state deviation, ``g = F e``.
    track_rows : ndarray, shape (nb, nb)
        ``S``: the track state at each block end per unit of each block input.
    track_free : ndarray, shape (nb, n)
        ``Φ``: the track state at each block end per unit of state deviation (free response).
    track_state : int
        Index of the track state (the cart position).
    track_max : float
        Bound on ``|track state|`` [its unit], e.g. the track half-length minus a margin.
    block : int
        Control steps per block (the first block's input is applied).
    iterations : int
        ADMM iterations per step.
    rho : float
        ADMM step; ``sigma`` its proximal regularisation.
    x_op, u_op, u_min, u_max, angle_states, dt
        As in :class:`LinearFeedback` (single input).
    """

    kind = "mpc"

    def __init__(self, H: Any, F: Any, track_rows: Any, track_free: Any, *, track_state: int,
                 track_max: float, block: int, iterations: int, rho: float, sigma: float = 1e-6,
                 x_op: Any, u_op: Any, u_min: Any, u_max: Any,
                 angle_states: tuple[int, ...] = (), dt: float) -> None:  # fmt: skip
        super().__init__(x_op, u_op, u_min, u_max, angle_states, dt)
        if self.u_op.size != 1:
            raise ValueError("LinearMPC supports a single input")
        self.H = np.asarray(H, dtype=float)
        self.F = np.asarray(F, dtype=float)
        self.track_rows = np.asarray(track_rows, dtype=float)
        self.track_free = np.asarray(track_free, dtype=float)
        self.track_state, self.track_max = int(track_state), float(track_max)
        self.block, self.iterations = int(block), int(iterations)
        self.rho, self.sigma = float(rho), float(sigma)
        nb = self.H.shape[0]
        self.n_blocks = nb
        # Constraint matrix [I; S] of z = A_c U; the KKT solve of every iteration is one product
        # with the inverse of (H + σI + ρ A_cᵀA_c), formed once (nb is a few tens at most).
        self._Ac = np.vstack([np.eye(nb), self.track_rows])
        kkt = self.H + self.sigma * np.eye(nb) + self.rho * self._Ac.T @ self._Ac
        self._kkt_inv = np.linalg.inv(kkt)
        # One iteration, with the scaled dual ȳ = y / ρ and w = z − ȳ, as one product
        #   [U⁺, ẑ] = [U, w] M + [c, c A_cᵀ],  M = [[σ K, σ K A_cᵀ], [ρ A_c K, ρ A_c K A_cᵀ]],
        # K the KKT inverse, c = −g K per solve; then z = clip(ẑ + ȳ), ȳ += ẑ − z (OSQP's order).
        # The loop runs on buffers allocated once per batch size: no allocation per iteration.
        top = self.sigma * self._kkt_inv
        bottom = self.rho * self._Ac @ self._kkt_inv
        self._step_matrix = np.block([[top, top @ self._Ac.T], [bottom, bottom @ self._Ac.T]])
        self._offset_matrix = -(self.F.T @ np.hstack([self._kkt_inv, self._kkt_inv @ self._Ac.T]))
        self._Ft = np.ascontiguousarray(self.F.T)
        self._free_t = np.ascontiguousarray(self.track_free.T)
        lo = float(self.u_min[0] - self.u_op[0])
        hi = float(self.u_max[0] - self.u_op[0])
        self._box = (lo, hi)
        self._buffers: dict[str, np.ndarray] = {}

    def _work(self, count: int) -> dict[str, np.ndarray]:
        """Buffers of the ADMM loop for ``count`` observations, allocated once per batch size."""
        if self._buffers.get("v", np.empty((0, 0))).shape[0] != count:
            nb = self.n_blocks
            v, out = np.zeros((count, 3 * nb)), np.zeros((count, 3 * nb))
            self._buffers = {
                "v": v, "out": out, "offset": np.zeros((count, 3 * nb)),
                "z": np.zeros((count, 2 * nb)), "ybar": np.zeros((count, 2 * nb)),
                "lower": np.zeros((count, 2 * nb)), "upper": np.zeros((count, 2 * nb)),
            }  # fmt: skip
        return self._buffers

    def plan(self, observation: Any) -> tuple[np.ndarray, bool]:
        """Block inputs ``(N, nb)`` (deviations from ``u_op``) and whether one observation came."""
        e, single = self.deviation(observation)
        nb = self.n_blocks
        w = self._work(e.shape[0])
        v, out, offset, z, ybar = w["v"], w["out"], w["offset"], w["z"], w["ybar"]
        lower, upper = w["lower"], w["upper"]
        np.matmul(e, self._offset_matrix, out=offset)
        # Box rows: the input bound; track rows: |x_op + Φ e + S U| ≤ track_max.
        lower[:, :nb], upper[:, :nb] = self._box
        x_free = upper[:, nb:]
        np.matmul(e, self._free_t, out=x_free)
        x_free += self.x_op[self.track_state]
        np.subtract(-self.track_max, x_free, out=lower[:, nb:])
        np.subtract(self.track_max, x_free, out=upper[:, nb:])
        v.fill(0.0)
        ybar.fill(0.0)
        u_next, z_hat, w_next = out[:, :nb], out[:, nb:], v[:, nb:]
        for _ in range(self.iterations):
            np.matmul(v, self._step_matrix, out=out)
            out += offset
            np.add(z_hat, ybar, out=z)
            np.clip(z, lower, upper, out=z)
            ybar += z_hat
            ybar -= z
            v[:, :nb] = u_next
            np.subtract(z, ybar, out=w_next)
        return v[:, :nb].copy(), single

    def step(self, observation: Any) -> np.ndarray:
        """Command ``(1,)`` for an observation ``(n,)``, ``(N, 1)`` for ``(N, n)``."""
        U, single = self.plan(observation)
        return self.finish(U[:, :1], single)

    def to_document(self) -> dict[str, Any]:
        """The JSON-able document :func:`from_document` reads."""
        return {
            **self.common_document(),
            "mpc": {
                "H": self.H.tolist(),
                "F": self.F.tolist(),
                "track_rows": self.track_rows.tolist(),
                "track_free": self.track_free.tolist(),
                "track_state": self.track_state,
                "track_max": self.track_max,
                "block": self.block,
                "iterations": self.iterations,
                "rho": self.rho,
                "sigma": self.sigma,
            },
        }


def _integer(doc: dict[str, Any], key: str, where: str, low: int = 0) -> int:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise RuntimeFileError(f"{where}: {key!r} must be an integer >= {low}, got {value!r}")
    return value


def _positive(doc: dict[str, Any], key: str, where: str) -> float:
    value = doc.get(key)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value > 0):
        raise RuntimeFileError(f"{where}: {key!r} must be a finite number > 0, got {value!r}")
    return float(value)


def from_document(doc: Any, where: str = "controller") -> LinearFeedback | LinearMPC:
    """The controller of a document (the parsed ``controller.json``), every entry checked.

    Raises
    ------
    RuntimeFileError
        On another format or version, a missing key, a wrong shape or a non-finite number.
    """
    if not isinstance(doc, dict) or doc.get("format") != RUNTIME_FORMAT:
        fmt = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise RuntimeFileError(f"{where}: format is {fmt!r}, expected {RUNTIME_FORMAT!r}")
    if doc.get("version") != RUNTIME_VERSION:
        raise RuntimeFileError(
            f"{where}: version {doc.get('version')!r} is not supported (reads {RUNTIME_VERSION})"
        )
    x_op = _matrix(doc, "x_op", (-1,), where)
    n = x_op.size
    u_op = _matrix(doc, "u_op", (-1,), where)
    r = u_op.size
    bounds = [_matrix(doc, k, (r,), where) for k in ("u_min", "u_max")]
    angles = doc.get("angle_states", [])
    if not isinstance(angles, list) or any(
        isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < n for i in angles
    ):
        raise RuntimeFileError(f"{where}: 'angle_states' must be state indices, got {angles!r}")
    common = {"angle_states": tuple(angles), "dt": _positive(doc, "dt", where)}
    try:
        if doc.get("kind") == "lqr":
            K = _matrix(doc, "K", (r, n), where)
            return LinearFeedback(K, x_op, u_op, *bounds, **common)
        if doc.get("kind") == "mpc":
            m = doc.get("mpc")
            if not isinstance(m, dict):
                raise RuntimeFileError(f"{where}: the 'mpc' section is missing")
            H = _matrix(m, "H", (-1, -1), where)
            nb = H.shape[0]
            return LinearMPC(
                _matrix(m, "H", (nb, nb), where), _matrix(m, "F", (nb, n), where),
                _matrix(m, "track_rows", (nb, nb), where),
                _matrix(m, "track_free", (nb, n), where),
                track_state=_integer(m, "track_state", where), block=_integer(m, "block", where, 1),
                track_max=_positive(m, "track_max", where),
                iterations=_integer(m, "iterations", where, 1), rho=_positive(m, "rho", where),
                sigma=_positive(m, "sigma", where), x_op=x_op, u_op=u_op, u_min=bounds[0],
                u_max=bounds[1], **common,
            )  # fmt: skip
    except (ValueError, np.linalg.LinAlgError) as exc:
        if isinstance(exc, RuntimeFileError):
            raise
        raise RuntimeFileError(f"{where}: {exc}") from exc
    raise RuntimeFileError(f"{where}: kind is {doc.get('kind')!r}, expected 'lqr' or 'mpc'")


def load_runtime(path: str | Path) -> LinearFeedback | LinearMPC:
    """Read ``controller.json`` and return its controller (``.step(observation)``).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    RuntimeFileError
        On a truncated or invalid file (the message names the path).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such controller file: {path}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RuntimeFileError(
            f"{path}: not a valid controller file: truncated or not JSON ({exc})"
        ) from exc
    return from_document(doc, str(path))
