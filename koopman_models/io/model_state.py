"""The state dict of a fitted :class:`~koopman_models.pq_edmd.PQEDMD`: arrays + a JSON-able config.

:func:`model_state` reads it from a fitted model, :func:`restore_state` sets it on an unfitted one
(built from ``state["config"]["params"]``), without refitting. States without ``N`` /
``t_range`` (file version 1) give ``N = 0`` and the scaling's interval.
:mod:`koopman_models.io.files`
writes and reads such dicts to and from files. Not part of the state: the training data and the fit
diagnostics ``fit_info_``. A model with a user-callable function embedding has no JSON-able state
(use the named functions of :data:`koopman_models.bases.embeddings.FUNCTION_REGISTRY`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_models.bases.basis import AffineScaling, PolynomialBasis
from koopman_models.bases.embeddings import embedding_from_config
from koopman_models.bases.polynomials import PolynomialFamily
from koopman_models.fit.symmetry import Reflection
from koopman_models.io.files import ATTRIBUTES

__all__ = ["json_params", "model_state", "restore_state"]


def json_params(params: dict[str, Any]) -> dict[str, Any]:
    """Constructor parameters (``get_params()``) in JSON-able form."""
    params = dict(params)
    # Callables are stored through the embedding's own config, not as parameters.
    params["functions"] = None if params.get("functions") is None else "<see embedding>"
    for key in ("trig", "linear_states"):
        if params.get(key) is not None:
            params[key] = [int(i) for i in np.atleast_1d(params[key])]
    if params.get("indices") is not None:
        params["indices"] = np.asarray(params["indices"]).astype(np.int64).tolist()
    for key in ("family_params", "stabilize_kw", "multistep_kw"):
        if params.get(key) is not None:
            params[key] = {
                k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                for k, v in dict(params[key]).items()
            }
    if params.get("multistep") is not None:
        params["multistep"] = int(params["multistep"])
    sym = params.get("symmetry")
    if sym is not None:  # validated by the fit
        states, inputs = (sym.states, sym.inputs) if isinstance(sym, Reflection) else sym
        params["symmetry"] = [np.asarray(v, dtype=float).tolist() for v in (states, inputs)]
    return params


def model_state(model: Any) -> dict[str, Any]:
    """``{"config": {...}, "arrays": {...}}`` of a fitted model (arrays as float64 / int64)."""
    arrays: dict[str, np.ndarray] = {
        "A": np.asarray(model.A_, dtype=np.float64),
        "B": np.asarray(model.B_, dtype=np.float64),
        "C": np.asarray(model.C_, dtype=np.float64),
        "N": np.asarray(model.N_, dtype=np.float64),
        "t_range": np.asarray(model.t_range_, dtype=np.float64),
        "scale": np.asarray(model.scaling_.scale_, dtype=np.float64),
        "offset": np.asarray(model.scaling_.offset_, dtype=np.float64),
        "indices": np.asarray(model.indices_, dtype=np.int64),
        "indices_initial": np.asarray(model.indices_initial_, dtype=np.int64),
        "dropped_dependent": np.asarray(model.dropped_["dependent"], dtype=np.int64),
        "dropped_pruned": np.asarray(model.dropped_["pruned"], dtype=np.int64),
    }
    attributes = {}
    for key in ATTRIBUTES:
        value = getattr(model, key)
        attributes[key] = dict(value) if isinstance(value, dict) else value
    config = {
        "params": json_params(model.get_params()),
        "embedding": model.embedding_.get_config(),
        "family": model.family_.get_config(),
        "scaling": {"mode": model.scaling_.mode, "interval": list(model.scaling_.interval)},
        "attributes": attributes,
    }
    return {"config": config, "arrays": arrays}


def restore_state(model: Any, state: dict[str, Any]) -> None:
    """Set the fitted attributes of ``model`` from ``state`` (as :func:`model_state` gives).

    Raises
    ------
    KeyError, TypeError, ValueError
        When the state cannot be rebuilt (the caller names the source).
    """
    config, arrays = state["config"], state["arrays"]
    alpha = np.asarray(arrays["indices"]).astype(np.int64)
    family = PolynomialFamily.from_config(config["family"])
    embedding = embedding_from_config(config["embedding"])
    scaler = AffineScaling(
        mode=config["scaling"]["mode"], interval=tuple(config["scaling"]["interval"])
    )
    scaler.scale_ = np.asarray(arrays["scale"]).astype(np.float64)
    scaler.offset_ = np.asarray(arrays["offset"]).astype(np.float64)
    basis = PolynomialBasis(family, alpha, scaler)
    m = alpha.shape[1]
    if len(embedding.names) != m:
        raise ValueError(f"the embedding has {len(embedding.names)} variables, indices have {m}")
    model.family_ = family
    model.embedding_ = embedding
    model.scaling_ = scaler
    model.basis_ = basis
    model.indices_ = basis.indices
    model.indices_initial_ = np.asarray(arrays["indices_initial"]).astype(np.int64)
    model.dropped_ = {
        "dependent": np.asarray(arrays["dropped_dependent"]).astype(np.int64),
        "pruned": np.asarray(arrays["dropped_pruned"]).astype(np.int64),
    }
    attrs = config["attributes"]
    for key in ATTRIBUTES:
        setattr(model, key, attrs[key])
    model.dt_ = float(attrs["dt_"])
    model.A_ = np.ascontiguousarray(arrays["A"], dtype=np.float64)
    model.B_ = np.ascontiguousarray(arrays["B"], dtype=np.float64)
    model.C_ = np.ascontiguousarray(arrays["C"], dtype=np.float64)
    r, d = model.B_.shape[1], model.A_.shape[0]
    n_mat = np.ascontiguousarray(arrays.get("N", np.zeros((r, d, d))), dtype=np.float64)
    if n_mat.shape != (r, d, d):
        raise ValueError(f"N has shape {n_mat.shape}, expected (r, d, d) = {(r, d, d)}")
    model.N_ = n_mat
    if "t_range" in arrays:
        model.t_range_ = np.ascontiguousarray(arrays["t_range"], dtype=np.float64)
    elif scaler.mode == "domain":  # older states: every training value lies in the interval
        model.t_range_ = np.array([np.full(m, scaler.interval[0]), np.full(m, scaler.interval[1])])
    else:  # unknown training range: re-lifting of such a model does not clip
        model.t_range_ = np.full((2, m), np.nan)
