"""The estimator of a grid configuration: :func:`make_model`.

A configuration is a mapping with the keys of a sweep's grid point (``family``, ``p``, ``q``,
``family_params``, ``full_tensor``, ``trig``, ``trig_mode``, ``inputs``, ``predictor``,
``relift_margin``, ``alpha``, ``prune``, ``stabilize``) and, optionally, further keyword arguments
of :class:`~koopman_models.pq_edmd.PQEDMD` (``scaling``, ``max_observables``, ...). The sweep builds
every candidate with it, and :attr:`koopman_models.selection.sweep.SweepResult.configs` holds the
configuration of every table row, so that ``make_model(result.configs[i]).fit(train)`` refits
row ``i`` exactly.

Examples
--------
>>> from koopman_models.model_factory import make_model
>>> make_model({"family": "laguerre", "p": 3, "q": 0.9, "trig": [2]})
PQEDMD(family='laguerre', p=3, q=0.9, trig=[2])
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from koopman_models.pq_edmd import PQEDMD

__all__ = ["GRID_KEYS", "make_model"]

#: The keys of a sweep's grid configuration (all but ``family`` and ``p`` optional).
GRID_KEYS: tuple[str, ...] = (
    "family",
    "family_params",
    "p",
    "q",
    "full_tensor",
    "trig",
    "trig_mode",
    "inputs",
    "predictor",
    "relift_margin",
    "alpha",
    "prune",
    "stabilize",
)


def make_model(config: Mapping[str, Any]) -> PQEDMD:
    """The unfitted :class:`~koopman_models.pq_edmd.PQEDMD` of a grid configuration.

    ``q`` None (a full tensor grid point) means 1.0 (ignored by the full tensor set); missing
    keys take the estimator's defaults; ``alpha`` is converted to float.

    Raises
    ------
    ValueError
        Without ``family`` or ``p``, or with a key that is no estimator parameter.
    """
    cfg = dict(config)
    missing = [k for k in ("family", "p") if k not in cfg]
    if missing:
        raise ValueError(f"a model configuration needs {missing}, got keys {sorted(cfg)}")
    if cfg.get("q") is None:
        cfg["q"] = 1.0
    if "alpha" in cfg:
        cfg["alpha"] = float(cfg["alpha"])
    if "full_tensor" in cfg:
        cfg["full_tensor"] = bool(cfg["full_tensor"])
    unknown = sorted(set(cfg) - set(PQEDMD().get_params()))
    if unknown:
        raise ValueError(f"unknown model configuration keys {unknown}")
    return PQEDMD(**cfg)
