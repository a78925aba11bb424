"""Minari datasets as rollouts: each episode's observations (states) and actions (inputs).

:func:`is_minari_dataset` recognises a ``minari.MinariDataset`` without importing ``minari``
(this package never imports it: the dataset object brings it along), and
:func:`minari_rollouts` turns its episodes into ``(states, inputs, dt)`` tuples, which
:func:`koopman_models.data.as_trajectories` validates. ``dt`` comes from the argument, else from
the dataset's metadata key ``"dt"`` (written by :mod:`pendulum_env.minari_export`); Minari itself
records no sampling period.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["DT_METADATA_KEY", "is_minari_dataset", "minari_rollouts"]

#: Metadata key of the sampling period [s] in a Minari dataset.
DT_METADATA_KEY = "dt"


def is_minari_dataset(obj: Any) -> bool:
    """Whether ``obj`` is a ``minari.MinariDataset`` (checked by type, minari not imported)."""
    return any(
        cls.__name__ == "MinariDataset" and cls.__module__.split(".")[0] == "minari"
        for cls in type(obj).__mro__
    )


def _dataset_dt(dataset: Any, dt: float | None) -> float:
    name = getattr(getattr(dataset, "spec", None), "dataset_id", None) or "the Minari dataset"
    if dt is None:
        metadata = dataset.storage.metadata
        dt = metadata.get(DT_METADATA_KEY)
        if dt is None:
            raise ValueError(
                f"{name} records no sampling period (no {DT_METADATA_KEY!r} in its metadata): "
                "give dt= (seconds)"
            )
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: dt must be a positive number, got {dt!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: dt must be a positive finite number, got {dt!r}")
    return value


def minari_rollouts(dataset: Any, dt: float | None = None) -> list[tuple[np.ndarray, Any, float]]:
    """``(observations (T+1, n), actions (T, r), dt)`` of every episode of a Minari dataset.

    Parameters
    ----------
    dataset : minari.MinariDataset
        Episodes with array (Box) observations and actions.
    dt : float, optional
        Sampling period [s]; required unless the dataset's metadata has ``"dt"``.

    Raises
    ------
    ValueError
        Without a sampling period, on dict/tuple observations or actions, on an empty dataset.
    """
    period = _dataset_dt(dataset, dt)
    out = []
    for i, episode in enumerate(dataset.iterate_episodes()):
        obs, act = episode.observations, episode.actions
        if isinstance(obs, (dict, tuple)) or isinstance(act, (dict, tuple)):
            raise ValueError(
                f"episode {i}: dict or tuple observations/actions are not supported; flatten "
                "them into arrays first"
            )
        states = np.asarray(obs, dtype=np.float64)
        inputs = np.asarray(act, dtype=np.float64)
        if states.ndim > 2 or inputs.ndim > 2:
            raise ValueError(
                f"episode {i}: observations {states.shape} / actions {inputs.shape} are not "
                "vectors per step (image observations are not supported)"
            )
        out.append((states, inputs, period))
    if not out:
        raise ValueError("the Minari dataset has no episodes")
    return out
