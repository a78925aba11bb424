"""Constants the experiments share, numpy-free so that job configurations can use them.

The excitation ranges are the paper's (Garcia-Tenorio et al. 2021, section 2, eq. 21):
``u = A sin(ω t + φ)`` from hanging at rest.
"""

from __future__ import annotations

import math

# TODO(integration): pendulum_env.constants (one home for the paper's excitation ranges; keep the
# numbers here only until that module is merged, then import them from there).
#: Amplitude A of the excitation (normalized command, [-1, 1] is the input bound).
PAPER_AMPLITUDE: tuple[float, float] = (0.1, 1.0)
#: Angular frequency ω of the excitation [rad/s].
PAPER_OMEGA: tuple[float, float] = (math.pi, 3.0 * math.pi)
#: Phase φ of the excitation [rad].
PAPER_PHASE: tuple[float, float] = (0.0, 2.0 * math.pi)

#: Index of θ in the state [x, v, θ, ω].
THETA = 2

#: The polynomial families of :data:`koopman_models.polynomials.FAMILIES`, in its order (written
#: out so that configurations need not import numpy; ``tests/test_exp_config.py`` checks both
#: agree).
FAMILIES: tuple[str, ...] = (
    "hermite",
    "legendre",
    "laguerre",
    "chebyshev_t",
    "chebyshev_u",
    "gegenbauer",
    "jacobi",
)
