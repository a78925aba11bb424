"""Versioned ``.npz`` persistence of fitted models, without pickle.

File layout (``numpy.savez``, every member a plain numeric or string array):

``__config__``
    0-d unicode array holding a JSON document: ``{"format": "koopman_models.PQEDMD",
    "version": 1, "package_version": ..., "params": {...}, "embedding": {...}, "family": {...},
    "scaling": {"mode", "interval"}, "attributes": {...}, "arrays": {name: shape}}``.
``A``, ``B``, ``C``, ``indices``, ``indices_initial``, ``dropped_dependent``, ``dropped_pruned``,
``scale``, ``offset``
    The fitted arrays (float64 / int64), stored bit for bit.

:func:`load_model` opens the file with ``allow_pickle=False``, checks the format name, the version,
the presence, dtype kind and shapes of every array (against each other and against the shapes
recorded in the JSON), and rebuilds the model without refitting, so that predictions of the loaded
model equal those of the saved one bit for bit. Not saved: the training data and the fit
diagnostics ``fit_info_`` (a loaded model has ``fit_info_ == {"loaded_from": path}``). A model
with a user-callable function embedding cannot be saved (use the named functions of
:data:`koopman_models.embeddings.FUNCTION_REGISTRY`).

Examples
--------
>>> import numpy as np, tempfile, os
>>> from koopman_models import PQEDMD
>>> rng = np.random.default_rng(1)
>>> x = np.cumsum(rng.normal(size=(60, 2)) * 0.1, axis=0)
>>> model = PQEDMD(p=2).fit((x, rng.normal(size=59), 0.1))
>>> path = os.path.join(tempfile.mkdtemp(), "m.npz")
>>> _ = model.save(path)
>>> bool(np.array_equal(PQEDMD.load(path).A, model.A))
True
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from koopman_models.edmd import PQEDMD

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "load_model", "save_model"]

FORMAT_NAME = "koopman_models.PQEDMD"
FORMAT_VERSION = 1

_FLOAT_ARRAYS = ("A", "B", "C", "scale", "offset")
_INT_ARRAYS = ("indices", "indices_initial", "dropped_dependent", "dropped_pruned")
_ATTRIBUTES = (
    "recovery_",
    "constant_index_",
    "n_states_",
    "n_inputs_",
    "n_embedded_",
    "dt_",
    "n_samples_",
    "fit_time_",
    "n_observables_initial_",
    "n_observables_",
    "basis_size_",
)


def _json_params(model: PQEDMD) -> dict[str, Any]:
    params = model.get_params()
    # Callables are stored through the embedding's own config, not as parameters.
    params["functions"] = None if params.get("functions") is None else "<see embedding>"
    for key in ("trig",):
        if params.get(key) is not None:
            params[key] = [int(i) for i in np.atleast_1d(params[key])]
    if params.get("indices") is not None:
        params["indices"] = np.asarray(params["indices"]).astype(np.int64).tolist()
    for key in ("family_params", "stabilize_kw"):
        if params.get(key) is not None:
            params[key] = dict(params[key])
    return params


def save_model(model: PQEDMD, path: str | Path) -> Path:
    """Write a fitted :class:`~koopman_models.edmd.PQEDMD` to ``path`` (``.npz`` appended).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        If the model is not fitted, or a part of its configuration is not JSON-serialisable
        (e.g. a function embedding whose callables have no serialisable description).
    """
    model._check_fitted()
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    arrays: dict[str, np.ndarray] = {
        "A": np.asarray(model.A_, dtype=np.float64),
        "B": np.asarray(model.B_, dtype=np.float64),
        "C": np.asarray(model.C_, dtype=np.float64),
        "scale": np.asarray(model.scaling_.scale_, dtype=np.float64),
        "offset": np.asarray(model.scaling_.offset_, dtype=np.float64),
        "indices": np.asarray(model.indices_, dtype=np.int64),
        "indices_initial": np.asarray(model.indices_initial_, dtype=np.int64),
        "dropped_dependent": np.asarray(model.dropped_["dependent"], dtype=np.int64),
        "dropped_pruned": np.asarray(model.dropped_["pruned"], dtype=np.int64),
    }
    attributes = {}
    for key in _ATTRIBUTES:
        value = getattr(model, key)
        attributes[key] = dict(value) if isinstance(value, dict) else value
    config = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "package_version": _package_version(),
        "params": _json_params(model),
        "embedding": model.embedding_.get_config(),
        "family": model.family_.get_config(),
        "scaling": {"mode": model.scaling_.mode, "interval": list(model.scaling_.interval)},
        "attributes": attributes,
        "arrays": {k: list(v.shape) for k, v in arrays.items()},
    }
    try:
        text = json.dumps(config, allow_nan=False)
    except (TypeError, ValueError) as exc:
        msg = f"cannot save the model: its configuration is not serialisable ({exc})"
        raise ValueError(msg) from exc
    np.savez(path, __config__=np.array(text), **arrays)
    return path


def _package_version() -> str:
    from koopman_models import __version__

    return str(__version__)


def _fail(path: Path, problem: str) -> ValueError:
    return ValueError(f"{path}: not a valid {FORMAT_NAME} file: {problem}")


def load_model(path: str | Path) -> PQEDMD:
    """Read a model written by :func:`save_model`.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        On a corrupt file, another format or version, missing arrays or inconsistent shapes
        (the message names the problem).
    """
    from koopman_models import basis as basis_mod
    from koopman_models import embeddings
    from koopman_models.edmd import PQEDMD
    from koopman_models.polynomials import PolynomialFamily

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such model file: {path}")
    try:
        # Our own file handle, so that it is closed whatever np.load raises.
        with open(path, "rb") as fh:
            npz = np.load(fh, allow_pickle=False)
            if not isinstance(npz, np.lib.npyio.NpzFile):
                raise _fail(path, "not an .npz archive")
            with npz:
                data = {name: npz[name] for name in npz.files}
    except ValueError as exc:
        # Raised e.g. for object arrays (pickle refused) and for non-numpy files; numpy's text
        # then suggests allow_pickle=True, which must not be followed for a model file.
        if str(exc).startswith(str(path)):
            raise
        raise _fail(path, "not a numpy .npz archive, or it holds pickled objects") from exc
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise _fail(path, f"corrupt archive ({type(exc).__name__}: {exc})") from exc

    if "__config__" not in data:
        raise _fail(path, "the '__config__' entry is missing")
    raw = data["__config__"]
    if raw.dtype.kind != "U" or raw.shape != ():
        raise _fail(path, "'__config__' is not a JSON string")
    try:
        config = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise _fail(path, f"'__config__' is not valid JSON ({exc})") from exc
    if not isinstance(config, dict) or config.get("format") != FORMAT_NAME:
        fmt = config.get("format") if isinstance(config, dict) else None
        raise _fail(path, f"format is {fmt!r}, expected {FORMAT_NAME!r}")
    if config.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: {FORMAT_NAME} file version {config.get('version')!r} is not supported "
            f"(this package reads version {FORMAT_VERSION})"
        )
    for key in ("params", "embedding", "family", "scaling", "attributes", "arrays"):
        if not isinstance(config.get(key), dict):
            raise _fail(path, f"the configuration lacks {key!r}")

    arrays: dict[str, np.ndarray] = {}
    for name in _FLOAT_ARRAYS + _INT_ARRAYS:
        if name not in data:
            raise _fail(path, f"array {name!r} is missing")
        arr = data[name]
        kinds = "f" if name in _FLOAT_ARRAYS else "iu"
        if arr.dtype.kind not in kinds:
            raise _fail(path, f"array {name!r} has dtype {arr.dtype}")
        recorded = config["arrays"].get(name)
        if recorded is None or list(arr.shape) != list(recorded):
            raise _fail(path, f"array {name!r} has shape {arr.shape}, recorded {recorded}")
        arrays[name] = arr
    a_mat, b_mat, c_mat = arrays["A"], arrays["B"], arrays["C"]
    alpha = arrays["indices"]
    attrs = config["attributes"]
    try:
        d = alpha.shape[0]
        m = alpha.shape[1]
        n, r = int(attrs["n_states_"]), int(attrs["n_inputs_"])
        checks = [
            (alpha.ndim == 2, "indices must be 2-D"),
            (a_mat.shape == (d, d), f"A has shape {a_mat.shape}, expected {(d, d)}"),
            (b_mat.shape == (d, r), f"B has shape {b_mat.shape}, expected {(d, r)}"),
            (c_mat.ndim == 2 and c_mat.shape[1] == d, f"C has shape {c_mat.shape}"),
            (c_mat.shape[0] in (n, m), f"C has {c_mat.shape[0]} rows, expected {n} or {m}"),
            (arrays["scale"].shape == (m,), f"scale has shape {arrays['scale'].shape}"),
            (arrays["offset"].shape == (m,), f"offset has shape {arrays['offset'].shape}"),
            (arrays["indices_initial"].ndim == 2, "indices_initial must be 2-D"),
        ]
        for name in ("indices_initial", "dropped_dependent", "dropped_pruned"):
            arr = arrays[name]
            checks.append((arr.ndim == 2 and arr.shape[1] == m, f"{name} has shape {arr.shape}"))
        for name in ("A", "B", "C", "scale", "offset"):
            checks.append((bool(np.isfinite(arrays[name]).all()), f"{name} has non-finite values"))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise _fail(path, f"inconsistent attributes ({exc})") from exc
    for ok, problem in checks:
        if not ok:
            raise _fail(path, problem)

    try:
        params = dict(config["params"])
        params["functions"] = None
        model = PQEDMD(**params)
        family = PolynomialFamily.from_config(config["family"])
        embedding = embeddings.embedding_from_config(config["embedding"])
        scaler = basis_mod.AffineScaling(
            mode=config["scaling"]["mode"], interval=tuple(config["scaling"]["interval"])
        )
        scaler.scale_ = arrays["scale"].astype(np.float64)
        scaler.offset_ = arrays["offset"].astype(np.float64)
        basis = basis_mod.PolynomialBasis(family, alpha.astype(np.int64), scaler)
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(path, f"cannot rebuild the model ({type(exc).__name__}: {exc})") from exc
    if len(embedding.names) != m:
        raise _fail(path, f"the embedding has {len(embedding.names)} variables, indices have {m}")

    model.family_ = family
    model.embedding_ = embedding
    model.scaling_ = scaler
    model.basis_ = basis
    model.indices_ = basis.indices
    model.indices_initial_ = arrays["indices_initial"].astype(np.int64)
    model.dropped_ = {
        "dependent": arrays["dropped_dependent"].astype(np.int64),
        "pruned": arrays["dropped_pruned"].astype(np.int64),
    }
    for key in _ATTRIBUTES:
        if key not in attrs:
            raise _fail(path, f"attribute {key!r} is missing")
        setattr(model, key, attrs[key])
    model.dt_ = float(attrs["dt_"])
    model.fit_info_ = {"loaded_from": str(path)}
    model.A_ = np.ascontiguousarray(a_mat, dtype=np.float64)
    model.B_ = np.ascontiguousarray(b_mat, dtype=np.float64)
    model.C_ = np.ascontiguousarray(c_mat, dtype=np.float64)
    return model
