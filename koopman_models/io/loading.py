"""One model-loading function for every package: :func:`load_model`.

Controllers, surrogate environments and experiment jobs accept a fitted model or the path of one
saved by :meth:`koopman_models.pq_edmd.PQEDMD.save`; this is the single place that turns either into
a checked :class:`~koopman_models.pq_edmd.PQEDMD`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.pq_edmd import PQEDMD

__all__ = ["load_model"]


def load_model(source: Any, *, require_inputs: bool = True) -> PQEDMD:
    """A fitted, consistent :class:`~koopman_models.pq_edmd.PQEDMD` from a model or a saved path.

    Parameters
    ----------
    source : PQEDMD or str or pathlib.Path
        A fitted model (returned as it is, not copied) or the path of a file of
        :meth:`PQEDMD.save <koopman_models.pq_edmd.PQEDMD.save>`.
    require_inputs : bool, default True
        Refuse a model without inputs (``B`` with no column): controllers and the surrogate
        environment need ``r >= 1``.

    Returns
    -------
    PQEDMD

    Raises
    ------
    FileNotFoundError
        If the path does not exist.
    ValueError
        When the source is not a PQEDMD or a path, the model is not fitted, has no inputs (with
        ``require_inputs``), or its ``A`` ``(d, d)``, ``B`` ``(d, r)``, ``C`` ``(·, d)`` are
        inconsistent; the message names the problem and, for a path, the path. A corrupt or
        foreign file raises the ValueError of :meth:`PQEDMD.load
        <koopman_models.pq_edmd.PQEDMD.load>`.

    Examples
    --------
    >>> from koopman_models import load_model
    >>> load_model("missing.npz")  # doctest: +IGNORE_EXCEPTION_DETAIL
    Traceback (most recent call last):
    FileNotFoundError: no such model file: missing.npz
    """
    where = ""
    if isinstance(source, (str, Path)):
        where = f" (loaded from {source})"
        model = PQEDMD.load(source)
    elif isinstance(source, PQEDMD):
        model = source
    else:
        raise ValueError(
            "model must be a fitted PQEDMD or the path of one saved by PQEDMD.save, got "
            f"{type(source).__name__}"
        )
    try:
        a, b, c = model.A, model.B, model.C
    except (AttributeError, ValueError) as exc:
        raise ValueError(
            f"model must be a fitted PQEDMD or the path of one saved by PQEDMD.save ({exc})"
        ) from exc
    if np.ndim(a) != 2 or np.shape(a)[0] != np.shape(a)[1]:
        raise ValueError(f"A of shape {np.shape(a)} is not square{where}")
    d = np.shape(a)[0]
    if np.ndim(b) != 2 or np.shape(b)[0] != d:
        raise ValueError(f"inconsistent model matrices: A {np.shape(a)}, B {np.shape(b)}{where}")
    if np.ndim(c) != 2 or np.shape(c)[1] != d:
        raise ValueError(f"inconsistent model matrices: A {np.shape(a)}, C {np.shape(c)}{where}")
    if require_inputs and np.shape(b)[1] < 1:
        raise ValueError(f"the model has no inputs (B of shape {np.shape(b)}){where}")
    return model
