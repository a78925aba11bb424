r"""Controllers for a rig, designed on a fitted model alone, exported for :mod:`agents.runtime`.

A logged rig has no env: what the design knows is the model file, the track half-length and the
input bound (options of ``koopman-pendulum lqr --model``). From them:

Weights (Bryson's rule, ``Q_ii = 1/s_i²``, ``R = 1/u_bound²``), every scale from the rig:
    ``x``: the track half-length; ``v`` and ``ω``: the largest speeds of the training data (the
    model's scaling stores the data range of every state); ``θ``: the tilt the input bound can
    hold against gravity on the model, ``|B_ω| u_bound / |A_ωθ|`` (on the true plant
    ``G u_max / ((M + m) g)``, 0.63 rad on the nominal rig). None of the nominal rig's numbers
    enters (not :data:`agents.lqr.DEFAULT_Q`).
Upright check (:func:`upright_check`):
    one model step from rest at the operating point with ``u_op`` must stay there. The drift,
    expressed per state as a fraction of what the input bound moves in one step, is reported;
    a model whose upright is not an equilibrium (above :data:`EQUILIBRIUM_TOLERANCE`) or is not
    unstable (a model of a hanging pendulum extrapolated to θ = 0 may call it stable) is flagged.
    The exported laws use the linearization at the operating point, which treats it as an
    equilibrium: the bias does not enter the law, but it says the model is wrong there.
Laws:
    :func:`design_rig_lqr`, the Koopman LQR design (a) (:class:`agents.lqr.KoopmanLQR`,
    ``design="linearization"``) with those weights, exported as
    ``u = clip(u_op − K (x − x_op), u_min, u_max)``; :func:`design_rig_mpc`, a linear MPC on
    the same linearization with the input bound and the track as constraints
    (:class:`agents.runtime.LinearMPC`), terminal cost the LQR's Riccati solution.

:class:`RuntimePolicy` makes either an :class:`agents.policy.StatePolicy`, so the simulator can
judge it (:func:`agents.evaluation.simulate`) with the very code the rig runs.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.lqr import KoopmanLQR, lqr_gain, model_linearization
from agents.policy import StatePolicy
from agents.runtime import LinearFeedback, LinearMPC
from koopman_models.io.loading import load_model

__all__ = [
    "ANGLE",
    "EQUILIBRIUM_TOLERANCE",
    "STATE_NAMES",
    "STATE_UNITS",
    "RigDesign",
    "RigModelError",
    "RuntimePolicy",
    "UprightCheck",
    "bryson_weights",
    "condensed_mpc",
    "design_rig_lqr",
    "design_rig_mpc",
    "file_sha256",
    "state_ranges",
    "upright_check",
]

STATE_NAMES = ("x", "v", "theta", "omega")
STATE_UNITS = ("m", "m/s", "rad", "rad/s")
#: Index of the rod angle in the state ``[x, v, θ, ω]``; its rate is ``ANGLE + 1``.
ANGLE = 2
#: Largest drift of the model at rest at the operating point, per state, as a fraction of the
#: change the input bound makes in one step: 5 % shifts the steady state by ~5 % of the hold angle.
EQUILIBRIUM_TOLERANCE = 0.05


class RigModelError(ValueError):
    """A model file the rig design cannot use (one line for the user)."""


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def check_rig_model(model: Any, where: str = "the model") -> None:
    """Refuse a model that is not of the cart-pendulum's layout: 4 states ``[x, v, θ, ω]``, one
    input, the angle ``θ`` embedded by ``cos θ, sin θ``."""
    n, r = int(model.n_states_), int(model.n_inputs_)
    if n != len(STATE_NAMES):
        raise RigModelError(
            f"{where} has {n} states; the rig design needs 4: {', '.join(STATE_NAMES)}"
        )
    if r != 1:
        raise RigModelError(f"{where} has {r} inputs; the rig design needs 1 (the motor command)")
    trig = tuple(getattr(model.embedding_, "angle_indices", ()) or ())
    if ANGLE not in trig:
        raise RigModelError(
            f"{where} has no angle state (no cos/sin embedding of state {ANGLE}, θ): fit it with "
            "the angle column named in --angles"
        )


def state_ranges(model: Any) -> NDArray[np.float64]:
    """Data range ``(2, n)`` of each state seen in training, from the model's scaling.

    A state that is one of the embedded variables (unchanged) has its training range stored in
    the scaling (``t_range_`` mapped back); a state that is not (θ in ``trig_mode="replace"``)
    gets NaN.
    """
    n = int(model.n_states_)
    probe = np.linspace(0.37, 1.91, n)  # arbitrary distinct values: find each state's column
    emb = np.asarray(model.embedding_.transform(probe[None]), dtype=float)[0]
    box = np.asarray(model.scaling_.inverse(np.asarray(model.t_range_, dtype=float)))
    out = np.full((2, n), np.nan)
    for i in range(n):
        cols = np.flatnonzero(emb == probe[i])
        if cols.size:
            out[:, i] = np.sort(box[:, cols[0]])
    return out


def bryson_weights(
    model: Any, x_op: NDArray[np.float64], track_limit: float, u_bound: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, float]]:
    """``Q = diag(1/s²)``, ``R = 1/u_bound²`` and the scales ``s`` (module docstring)."""
    lin = model_linearization(model, x_op)
    ranges = state_ranges(model)
    speed = np.max(np.abs(ranges - x_op[None]), axis=0)  # NaN where the range is unknown
    rate = ANGLE + 1
    gravity = abs(float(lin.A[rate, ANGLE]))
    authority = abs(float(lin.B[rate, 0])) * u_bound
    scales = {
        "x": float(track_limit),
        "v": float(speed[1]),
        "theta": authority / gravity if gravity > 0 else float("nan"),
        "omega": float(speed[rate]),
    }
    bad = [k for k, s in scales.items() if not (math.isfinite(s) and s > 0)]
    if bad:
        raise RigModelError(
            f"no positive scale of {bad} for Bryson's rule from the model: {scales}"
        )
    q = np.diag([1.0 / scales[k] ** 2 for k in STATE_NAMES])
    return q, np.array([[1.0 / u_bound**2]]), scales


@dataclass
class UprightCheck:
    """The model at rest at the operating point (:func:`upright_check`)."""

    drift: NDArray[np.float64]  #: one-step change of each state [state unit per step]
    relative: NDArray[np.float64]  #: ``|drift|`` / the change ``u_bound`` makes in one step
    open_loop_radius: float  #: spectral radius of the linearization (> 1: unstable, as it must be)
    is_equilibrium: bool
    is_unstable: bool
    input_sign_ok: bool
    messages: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.is_equilibrium and self.is_unstable and self.input_sign_ok

    def as_dict(self) -> dict[str, Any]:
        return {
            "drift_per_step": dict(zip(STATE_NAMES, self.drift.tolist(), strict=True)),
            "drift_over_input_authority": dict(
                zip(STATE_NAMES, self.relative.tolist(), strict=True)
            ),
            "open_loop_spectral_radius": self.open_loop_radius,
            "is_equilibrium": self.is_equilibrium,
            "is_unstable": self.is_unstable,
            "input_sign_ok": self.input_sign_ok,
            "messages": list(self.messages),
        }


def upright_check(
    model: Any, x_op: NDArray[np.float64], u_op: NDArray[np.float64], u_bound: float
) -> UprightCheck:
    """Whether the model holds still at ``(x_op, u_op)`` and is unstable there (an upright).

    ``drift = P C (A Ψ(x_op) + B* u_op − Ψ(x_op))``: the model's one step from rest at the
    operating point; compared per state with ``|B_x| u_bound`` (what the input bound moves in
    one step) against :data:`EQUILIBRIUM_TOLERANCE`.
    """
    lin = model_linearization(model, x_op)
    z = np.asarray(model.lift(x_op[None]), dtype=float)[0]
    A = np.asarray(model.A, dtype=float)
    drift = lin.C_x @ (A @ z + lin.B_op @ u_op - z)
    authority = np.abs(lin.B[:, 0]) * u_bound
    relative = np.abs(drift) / np.maximum(authority, np.finfo(float).tiny)
    radius = float(np.abs(np.linalg.eigvals(lin.A)).max())
    eq = bool(relative.max() <= EQUILIBRIUM_TOLERANCE)
    unstable = radius > 1.0
    # Pushing the cart towards +x tips an upright rod towards −θ while gravity tips it further:
    # the input's and the tilt's effects on ω have opposite signs at the upright (the same sign
    # hanging). A constant input matrix fitted on hanging data keeps the hanging sign.
    rate = ANGLE + 1
    sign_ok = bool(lin.A[rate, ANGLE] * lin.B[rate, 0] < 0)
    msgs = []
    if not sign_ok:
        msgs.append(
            "the model's input acts on the rod at the upright as it does hanging (ω gains the "
            "sign of u·tilt): fit bilinear inputs (the input enters through cos θ)"
        )
    if not eq:
        worst = int(np.argmax(relative))
        msgs.append(
            f"the model's upright is not an equilibrium: from rest it moves {STATE_NAMES[worst]} "
            f"by {drift[worst]:.3g} {STATE_UNITS[worst]} per step, {relative[worst]:.2f}x what "
            f"the input bound does (tolerance {EQUILIBRIUM_TOLERANCE}); the controller may hold "
            "the rod at a tilt and drive the cart off the track: log data nearer the upright"
        )
    if not unstable:
        msgs.append(
            f"the model's linearization at the upright is not unstable (spectral radius "
            f"{radius:.4f} <= 1): it does not see gravity tipping the rod there"
        )
    return UprightCheck(drift, relative, radius, eq, unstable, sign_ok, msgs)


@dataclass
class RigDesign:
    """A designed rig controller and what the report needs about it."""

    controller: LinearFeedback | LinearMPC
    K: NDArray[np.float64]  #: state-level LQR gain (r, n) (the MPC's unconstrained law)
    closed_loop_eigenvalues: NDArray[np.complex128]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    scales: dict[str, float]
    check: UprightCheck
    A_lin: NDArray[np.float64]
    B_lin: NDArray[np.float64]

    def summary(self) -> dict[str, Any]:
        """JSON-able facts of the design (weights, scales, eigenvalues, upright check)."""
        eig = np.asarray(self.closed_loop_eigenvalues)
        return {
            "weights": {"Q_diagonal": np.diag(self.Q).tolist(), "R": self.R.tolist()},
            "bryson_scales": dict(self.scales),
            "closed_loop_eigenvalues": {"real": eig.real.tolist(), "imag": eig.imag.tolist()},
            "closed_loop_spectral_radius": float(np.abs(eig).max()),
            "upright_check": self.check.as_dict(),
        }


def _inputs(u_min: float, u_max: float) -> tuple[float, float]:
    lo, hi = float(u_min), float(u_max)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < 0.0 < hi):
        raise ValueError(f"the input bounds must be finite with u_min < 0 < u_max, got {lo}, {hi}")
    return lo, hi


def design_rig_lqr(
    model: Any, *, track_limit: float, u_min: float = -1.0, u_max: float = 1.0
) -> RigDesign:
    """The Koopman LQR at the upright ``x_op = 0`` with Bryson weights (module docstring).

    Raises
    ------
    RigModelError
        A model of another layout, no positive Bryson scale.
    ValueError
        Bad bounds, or no stabilizing LQR on the model's linearization.
    """
    model = load_model(model)
    check_rig_model(model)
    lo, hi = _inputs(u_min, u_max)
    if not (math.isfinite(float(track_limit)) and float(track_limit) > 0):
        raise ValueError(f"track_limit must be finite and > 0 m, got {track_limit!r}")
    x_op, u_op = np.zeros(4), np.zeros(1)
    u_bound = min(-lo, hi)  # the bound the input has in both directions
    Q, R, scales = bryson_weights(model, x_op, float(track_limit), u_bound)
    lqr = KoopmanLQR(model, Q, R, x_op, design="linearization", angle_states=(ANGLE,))
    K = np.asarray(lqr.info_["K_x"], dtype=float)
    law = LinearFeedback(K, x_op, u_op, [lo], [hi], angle_states=(ANGLE,), dt=float(model.dt_))
    check = upright_check(model, x_op, u_op, u_bound)
    eig = np.asarray(lqr.info_["closed_loop_eigenvalues"])
    return RigDesign(law, K, eig, Q, R, scales, check, lqr.A_lin_, lqr.B_lin_)


def design_rig_mpc(
    model: Any,
    *,
    track_limit: float,
    margin: float = 0.05,
    u_min: float = -1.0,
    u_max: float = 1.0,
    horizon: int = 40,
    block: int = 4,
    iterations: int = 60,
) -> RigDesign:
    """Linear MPC on the model's linearization at the upright: input and track constraints.

    Cost ``Σ_k e_kᵀ Q e_k + e_Nᵀ P e_N + block R ‖U‖²`` over ``horizon`` steps in blocks of
    ``block``, ``Q``, ``R`` of :func:`design_rig_lqr`, ``P`` its Riccati solution; constraint
    ``|x_k| ≤ track_limit − margin`` at the block ends.
    """
    _check_mpc_sizes(horizon, block, iterations)
    track_max = float(track_limit) - float(margin)
    if not (math.isfinite(track_max) and track_max > 0 and margin >= 0):
        raise ValueError(f"track_limit − margin must be > 0 m with margin >= 0, got {track_max}")
    lqr = design_rig_lqr(model, track_limit=track_limit, u_min=u_min, u_max=u_max)
    H, F, S, free = condensed_mpc(lqr.A_lin, lqr.B_lin, lqr.Q, lqr.R, int(horizon), int(block))
    # ADMM step: the scale of H against that of the constraint rows (OSQP's heuristic, without
    # its adaptation: a fixed step keeps the iteration count's accuracy the same every step).
    rows = np.vstack([np.eye(H.shape[0]), S])
    rho = float(np.trace(H) / np.trace(rows.T @ rows))
    ctrl = lqr.controller
    lqr.controller = LinearMPC(
        H, F, S, free, track_state=0, track_max=track_max, block=int(block),
        iterations=int(iterations), rho=rho, x_op=ctrl.x_op, u_op=ctrl.u_op, u_min=ctrl.u_min,
        u_max=ctrl.u_max, angle_states=ctrl.angle_states, dt=ctrl.dt,
    )  # fmt: skip
    return lqr


def _check_mpc_sizes(horizon: Any, block: Any, iterations: Any) -> None:
    for name, val in (("horizon", horizon), ("block", block), ("iterations", iterations)):
        if isinstance(val, bool) or int(val) != val or val < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {val!r}")
    if horizon % block:
        raise ValueError(f"horizon ({horizon}) must be a multiple of block ({block})")


def condensed_mpc(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    Q: NDArray[np.float64],
    R: NDArray[np.float64],
    horizon: int,
    block: int,
) -> tuple[NDArray[np.float64], ...]:
    """Condensed QP of the blocked linear MPC (single input, track state 0).

    Returns ``H`` (nb, nb), ``F`` (nb, n) of the cost ``½ Uᵀ H U + (F e)ᵀ U`` over the
    ``nb = horizon / block`` block inputs, and the track rows ``S`` (nb, nb) and free response
    ``Φ`` (nb, n) of the cart position at the block ends: ``x_end = Φ e + S U``.
    """
    b = B[:, 0]
    P = _riccati(A, B, Q, R)
    n, N, nb = A.shape[0], horizon, horizon // block
    # Free response Φ_k = A^k and forced response Γ_k (n, nb) of e_k, k = 1..N.
    phi = np.empty((N, n, n))
    gam = np.zeros((N, n, nb))
    Ak, g_k = np.eye(n), np.zeros((n, nb))
    for k in range(N):
        Ak = A @ Ak
        g_k = A @ g_k
        g_k[:, k // block] += b
        phi[k], gam[k] = Ak, g_k
    w = np.broadcast_to(Q, (N, n, n)).copy()
    w[-1] += P
    H = 2.0 * np.einsum("kia,kij,kjb->ab", gam, w, gam) + 2.0 * block * float(R[0, 0]) * np.eye(nb)
    F = 2.0 * np.einsum("kia,kij,kjd->ad", gam, w, phi)
    ends = np.arange(block - 1, N, block)
    return 0.5 * (H + H.T), F, gam[ends, 0, :], phi[ends, 0, :]


def _riccati(
    A: NDArray[np.float64], B: NDArray[np.float64], Q: NDArray[np.float64], R: NDArray[np.float64]
) -> NDArray[np.float64]:
    import scipy.linalg

    lqr_gain(A, B, Q, R)  # raises a clear error when no stabilizing solution exists
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return 0.5 * (P + P.T)


class RuntimePolicy(StatePolicy):
    """An :mod:`agents.runtime` controller as an :class:`agents.policy.StatePolicy` (batched).

    The command is the runtime's (its own bounds); :meth:`StatePolicy.predict` then clips it to
    the normalized range ``[−1, 1]`` of the env.
    """

    def __init__(self, controller: LinearFeedback | LinearMPC) -> None:
        self.controller = controller
        self.n_states = controller.n_states

    def act(
        self, states: NDArray[np.float64], state: Any, episode_start: Any, deterministic: bool
    ) -> tuple[NDArray[np.float64], Any]:
        return np.asarray(self.controller.step(states), dtype=float)[:, 0], state
