"""The constants of the cart-pendulum set-up, in one place.

Sampling period, track, state layout and the paper's excitation protocol (DESIGN.md, paper
sections 2 and 4). Every module of :mod:`pendulum_env` takes its defaults from here; the
experiments should too, so that a changed protocol is changed once.

This module imports nothing of the project (it can be imported from anywhere without a cycle).
"""

from __future__ import annotations

import math

__all__ = [
    "DEFAULT_ENCODER_NOISE_STD",
    "DEFAULT_ENCODER_RESOLUTION",
    "DT",
    "HANGING_STATE",
    "MIRROR_SYMMETRY",
    "OMEGA",
    "PAPER_AMPLITUDE",
    "PAPER_OMEGA",
    "PAPER_PHASE",
    "STATE_LABELS",
    "STATE_UNITS",
    "THETA",
    "TRACK_LIMIT",
    "V",
    "X",
]

#: Sampling period [s], in simulation and on the rig (paper section 4).
DT = 0.01
#: Half travel of the track from its centre [m]; ``|x| > TRACK_LIMIT`` ends an episode. An
#: assumption: the paper only says its excitation keeps the cart inside the track limits.
TRACK_LIMIT = 0.5

#: Indices of the state ``s = [x, v, θ, ω]``.
X, V, THETA, OMEGA = 0, 1, 2, 3
#: The set-up's mirror symmetry ``(state_signs, input_signs)``: ``(x, v, θ, ω, u) -> -(x, v, θ,
#: ω, u)`` maps a motion onto a motion (the equations of motion are odd in it: sin θ, viscous
#: friction, a track and an input bound symmetric about 0), the form ``PQEDMD(symmetry=)``
#: takes. A rig with a track offset or one-sided friction breaks it.
MIRROR_SYMMETRY: tuple[tuple[float, ...], tuple[float, ...]] = ((-1.0, -1.0, -1.0, -1.0), (-1.0,))
#: Short names of the state components, in state order.
STATE_LABELS: tuple[str, str, str, str] = ("x", "v", "theta", "omega")
#: Units of the state components, in state order.
STATE_UNITS: tuple[str, str, str, str] = ("m", "m/s", "rad", "rad/s")
#: The rod hanging at rest at the centre of the track, where identification rollouts start.
HANGING_STATE: tuple[float, float, float, float] = (0.0, 0.0, math.pi, 0.0)

#: The paper's excitation ``u = A sin(ω t + φ)`` (eq. 21), drawn uniformly per rollout:
#: the amplitude range of ``A`` (normalized motor command),
PAPER_AMPLITUDE: tuple[float, float] = (0.1, 1.0)
#: the angular frequency range of ``ω`` [rad/s],
PAPER_OMEGA: tuple[float, float] = (math.pi, 3.0 * math.pi)
#: and the phase range of ``φ`` [rad].
PAPER_PHASE: tuple[float, float] = (0.0, 2.0 * math.pi)

#: Encoder defaults (assumptions; the paper gives none): resolution of [x, θ], 0.1 mm and 4096
#: counts per turn [m, rad],
DEFAULT_ENCODER_RESOLUTION: tuple[float, float] = (1e-4, 2.0 * math.pi / 4096.0)
#: and the Gaussian reading noise std of [x, θ], 0.5 mm and 1 mrad [m, rad].
DEFAULT_ENCODER_NOISE_STD: tuple[float, float] = (5e-4, 1e-3)
