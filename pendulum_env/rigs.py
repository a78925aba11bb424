"""Randomized rigs: cart-pendulum parameters drawn from ranges that cover real benches.

:func:`draw_rig` gives one rig as the keywords of the env (``gym.make(..., **rig)`` and
:class:`~pendulum_env.env.CartPendulumEnv` accept them); :func:`rig_params` its physical part as
:class:`~pendulum_env.dynamics.CartPendulumParams`. The ranges are :data:`RIG_RANGES`; the cart
friction is drawn log-uniformly so that almost frictionless rigs (below 0.1 N·s/m: a third of
the draws) are as common as heavily damped ones. Gravity stays 9.81 m/s².
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pendulum_env.dynamics import CartPendulumParams

__all__ = ["RIG_RANGES", "draw_rig", "rig_params"]

#: name -> (low, high, "uniform" | "log"): the range of each drawn parameter, in the env's units
#: (pole length [m], masses [kg], cart friction [N·s/m], force gain [N], track half-length [m]).
RIG_RANGES: dict[str, tuple[float, float, str]] = {
    "pole_length": (0.2, 1.0, "uniform"),
    "pole_mass": (0.05, 0.3, "uniform"),
    "cart_mass": (0.5, 2.5, "uniform"),
    "cart_friction": (0.01, 10.0, "log"),
    "force_gain": (5.0, 15.0, "uniform"),
    "track_limit": (0.4, 0.8, "uniform"),
}


def draw_rig(rng: np.random.Generator) -> dict[str, float]:
    """One rig: every parameter of :data:`RIG_RANGES` drawn independently with ``rng``.

    Returns
    -------
    dict of str to float
        Env keywords (``cart_mass``, ``pole_mass``, ``pole_length``, ``cart_friction``,
        ``force_gain``, ``track_limit``), in the units of :data:`RIG_RANGES`.
    """
    rig = {}
    for name, (low, high, law) in RIG_RANGES.items():
        if law == "log":
            rig[name] = float(math.exp(rng.uniform(math.log(low), math.log(high))))
        else:
            rig[name] = float(rng.uniform(low, high))
    return rig


def rig_params(rig: dict[str, Any]) -> CartPendulumParams:
    """The physical parameters of a rig of :func:`draw_rig` (its track half-length left out)."""
    return CartPendulumParams(**{k: v for k, v in rig.items() if k != "track_limit"})
