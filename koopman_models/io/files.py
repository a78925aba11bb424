"""Versioned ``.npz`` files of a model state dict, without pickle.

The model exposes its state (:meth:`koopman_models.pq_edmd.PQEDMD.get_state`): a dict
``{"config": {...}, "arrays": {...}}`` with a JSON-able ``config`` (``params``, ``embedding``,
``family``, ``scaling``, ``attributes``) and numeric arrays. This module only writes and reads such
dicts; it knows nothing of the estimator (so there is no import cycle with :mod:`edmd`).

File layout (``numpy.savez``, every member a plain numeric or string array):

``__config__``
    0-d unicode array holding a JSON document: ``{"format": "koopman_models.PQEDMD",
    "version": 3, "package_version": ..., "params": {...}, "embedding": {...}, "family": {...},
    "scaling": {"mode", "interval"}, "attributes": {...}, "arrays": {name: shape}}``.
``A``, ``B``, ``C``, ``N``, ``t_range``, ``indices``, ``indices_initial``, ``dropped_dependent``,
``dropped_pruned``, ``scale``, ``offset``
    The fitted arrays (float64 / int64), stored bit for bit: ``N`` ``(r, d, d)`` holds the
    bilinear input matrices, ``t_range`` ``(2, m)`` the interval of the scaled variables.

Versions: 3 (this one) may hold the ``symmetry`` parameter (the arrays are those of version 2,
whose files load as models without one); 2 added ``N`` and ``t_range``. Version-1 files (no
bilinear terms) still load: ``N`` is read as zeros of shape ``(r, d, d)`` and ``t_range`` is left
out of the state (the model derives it from the scaling, see
:func:`koopman_models.io.model_state.restore_state`).

:func:`read_state` opens the file with ``allow_pickle=False``, checks the format name, the version,
the presence, dtype kind and shapes of every array (against each other and against the shapes
recorded in the JSON), the attributes and ``dt``; the model is then rebuilt without refitting, so
that predictions of the loaded model equal those of the saved one bit for bit. :func:`write_state`
writes atomically (a temporary file in the same folder, then :func:`os.replace`): a failed write
leaves an existing file as it was.

Examples
--------
>>> import numpy as np, tempfile, os
>>> from koopman_models.pq_edmd import PQEDMD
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
import math
import os
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.version import VERSION

__all__ = [
    "ATTRIBUTES",
    "FLOAT_ARRAYS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "INT_ARRAYS",
    "READABLE_VERSIONS",
    "invalid_file",
    "npz_path",
    "read_json_header",
    "read_npz_members",
    "read_state",
    "write_json_npz",
    "write_npz",
    "write_state",
]

FORMAT_NAME = "koopman_models.PQEDMD"
FORMAT_VERSION = 3
#: File versions :func:`read_state` reads.
READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3)

#: Arrays of a state dict, by dtype kind (version 1 had no ``N`` and ``t_range``).
FLOAT_ARRAYS: tuple[str, ...] = ("A", "B", "C", "N", "t_range", "scale", "offset")
FLOAT_ARRAYS_V1: tuple[str, ...] = ("A", "B", "C", "scale", "offset")
INT_ARRAYS: tuple[str, ...] = ("indices", "indices_initial", "dropped_dependent", "dropped_pruned")
#: Fitted scalar attributes stored in ``config["attributes"]``.
ATTRIBUTES: tuple[str, ...] = (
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
_SECTIONS = ("params", "embedding", "family", "scaling", "attributes")


def invalid_file(path: Path | str, problem: str, format_name: str = FORMAT_NAME) -> ValueError:
    """The error for a file that is not a valid ``format_name`` file (names the path and the
    problem)."""
    return ValueError(f"{path}: not a valid {format_name} file: {problem}")


def write_state(state: Mapping[str, Any], path: str | Path) -> Path:
    """Write a state dict to ``path`` (``.npz`` appended), atomically; returns the file written.

    A ``config`` that is not JSON-serialisable raises a ValueError (nothing is written then).
    """
    arrays = {k: np.asarray(v) for k, v in state["arrays"].items()}
    config = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "package_version": VERSION,
        **{k: state["config"][k] for k in _SECTIONS},
        "arrays": {k: list(v.shape) for k, v in arrays.items()},
    }
    problem = "cannot save the model: its configuration is not serialisable"
    return write_json_npz(npz_path(path), "__config__", config, arrays, problem)


def write_json_npz(
    path: Path, key: str, header: Mapping[str, Any], members: Mapping[str, np.ndarray], problem: str
) -> Path:
    """``header`` as a JSON document in the 0-d string member ``key``, beside ``members``, written
    to ``path`` by :func:`write_npz`; returns ``path``.

    A ``header`` that is not JSON (NaN included) raises ``ValueError(f"{problem} (...)")`` and
    nothing is written.
    """
    try:
        text = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{problem} ({exc})") from exc
    return write_npz(path, {key: np.array(text), **members})


def npz_path(path: str | Path) -> Path:
    """``path`` with ``.npz`` appended when it has another suffix (as ``np.savez`` does)."""
    path = Path(path)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def write_npz(path: str | Path, members: Mapping[str, np.ndarray]) -> Path:
    """``members`` written to ``path`` as an ``.npz`` archive, atomically: a temporary file in
    the target folder (same file system) with the mode ``open()`` would give, then one rename;
    on any failure nothing is left and an existing file keeps its content."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **members)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 -> the mode open() would give
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_npz_members(path: Path, format_name: str = FORMAT_NAME) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` archive at ``path``, read without pickle; anything else (a
    truncated archive, another kind of file, pickled objects) raises :func:`invalid_file`."""
    try:
        # Our own file handle, so that it is closed whatever np.load raises.
        with open(path, "rb") as fh:
            npz = np.load(fh, allow_pickle=False)
            if not isinstance(npz, np.lib.npyio.NpzFile):
                raise invalid_file(path, "not an .npz archive", format_name)
            with npz:
                return {name: npz[name] for name in npz.files}
    except ValueError as exc:
        # Raised e.g. for object arrays (pickle refused) and for non-numpy files; numpy's text
        # then suggests allow_pickle=True, which must not be followed for these files.
        if str(exc).startswith(str(path)):
            raise
        problem = "not a numpy .npz archive, or it holds pickled objects"
        raise invalid_file(path, problem, format_name) from exc
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        problem = f"corrupt archive ({type(exc).__name__}: {exc})"
        raise invalid_file(path, problem, format_name) from exc


def read_json_header(
    path: Path,
    data: Mapping[str, np.ndarray],
    key: str,
    format_name: str,
    versions: tuple[int, ...],
) -> dict[str, Any]:
    """The JSON document in the member ``key`` of a file's ``data`` (as written by
    :func:`write_json_npz`), checked to name ``format_name`` and one of ``versions``.

    Raises
    ------
    ValueError
        When the member is missing, not a JSON string or not valid JSON, or the format or the
        version is another (the message names the path and the problem).
    """
    raw = data.get(key)
    if raw is None:
        raise invalid_file(path, f"the {key!r} entry is missing", format_name)
    if raw.dtype.kind != "U" or raw.shape != ():
        raise invalid_file(path, f"{key!r} is not a JSON string", format_name)
    try:
        header = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise invalid_file(path, f"{key!r} is not valid JSON ({exc})", format_name) from exc
    if not isinstance(header, dict) or header.get("format") != format_name:
        fmt = header.get("format") if isinstance(header, dict) else None
        raise invalid_file(path, f"format is {fmt!r}, expected {format_name!r}", format_name)
    if header.get("version") not in versions:
        raise ValueError(
            f"{path}: {format_name} file version {header.get('version')!r} is not supported "
            f"(this package reads versions {', '.join(str(v) for v in versions)})"
        )
    return header


def _read_config(path: Path, data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    config = read_json_header(path, data, "__config__", FORMAT_NAME, READABLE_VERSIONS)
    for key in (*_SECTIONS, "arrays"):
        if not isinstance(config.get(key), dict):
            raise invalid_file(path, f"the configuration lacks {key!r}")
    return config


def _read_arrays(
    path: Path, data: Mapping[str, np.ndarray], recorded: Mapping[str, Any], version: int
) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    floats = FLOAT_ARRAYS if version >= 2 else FLOAT_ARRAYS_V1
    for name in floats + INT_ARRAYS:
        if name not in data:
            raise invalid_file(path, f"array {name!r} is missing")
        arr = data[name]
        kinds = "f" if name in floats else "iu"
        if arr.dtype.kind not in kinds:
            raise invalid_file(path, f"array {name!r} has dtype {arr.dtype}")
        shape = recorded.get(name)
        if shape is None or list(arr.shape) != list(shape):
            raise invalid_file(path, f"array {name!r} has shape {arr.shape}, recorded {shape}")
        arrays[name] = arr
    return arrays


def _check_consistency(path: Path, arrays: Mapping[str, np.ndarray], attrs: Any) -> None:
    a_mat, b_mat, c_mat, n_mat = arrays["A"], arrays["B"], arrays["C"], arrays["N"]
    alpha = arrays["indices"]
    try:
        d = alpha.shape[0]
        m = alpha.shape[1]
        n, r = int(attrs["n_states_"]), int(attrs["n_inputs_"])
        checks = [
            (alpha.ndim == 2, "indices must be 2-D"),
            (a_mat.shape == (d, d), f"A has shape {a_mat.shape}, expected {(d, d)}"),
            (b_mat.shape == (d, r), f"B has shape {b_mat.shape}, expected {(d, r)}"),
            (
                n_mat.shape == (r, d, d),
                f"N (bilinear input matrices) has shape {n_mat.shape}, expected (r, d, d) = "
                f"{(r, d, d)}",
            ),
            (c_mat.ndim == 2 and c_mat.shape[1] == d, f"C has shape {c_mat.shape}"),
            (c_mat.shape[0] in (n, m), f"C has {c_mat.shape[0]} rows, expected {n} or {m}"),
            (arrays["scale"].shape == (m,), f"scale has shape {arrays['scale'].shape}"),
            (arrays["offset"].shape == (m,), f"offset has shape {arrays['offset'].shape}"),
            (
                "t_range" not in arrays or arrays["t_range"].shape == (2, m),
                f"t_range has shape {arrays.get('t_range', np.zeros(0)).shape}, expected (2, {m})",
            ),
            (arrays["indices_initial"].ndim == 2, "indices_initial must be 2-D"),
        ]
        for name in ("indices_initial", "dropped_dependent", "dropped_pruned"):
            arr = arrays[name]
            checks.append((arr.ndim == 2 and arr.shape[1] == m, f"{name} has shape {arr.shape}"))
        for name in FLOAT_ARRAYS:
            if name in arrays:
                finite = bool(np.isfinite(arrays[name]).all())
                checks.append((finite, f"{name} has non-finite values"))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise invalid_file(path, f"inconsistent attributes ({exc})") from exc
    for ok, problem in checks:
        if not ok:
            raise invalid_file(path, problem)


def _check_dt(path: Path, dt: Any) -> None:
    """``dt`` must be a finite number > 0 (a JSON number, not a bool or a string)."""
    ok = isinstance(dt, (int, float)) and not isinstance(dt, bool)
    if not (ok and math.isfinite(dt) and dt > 0):
        raise invalid_file(path, f"dt_ must be a finite number > 0 [s], got {dt!r}")


def read_state(path: str | Path) -> dict[str, Any]:
    """Read and check a state dict written by :func:`write_state`.

    Returns
    -------
    dict
        ``{"config": {params, embedding, family, scaling, attributes}, "arrays": {...}}``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        On a corrupt file, another format or version, missing arrays or attributes, inconsistent
        shapes or a bad ``dt`` (the message names the path and the problem).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such model file: {path}")
    data = read_npz_members(path)
    config = _read_config(path, data)
    arrays = _read_arrays(path, data, config["arrays"], int(config["version"]))
    attrs = config["attributes"]
    if "N" not in arrays:  # version 1: a linear-in-u model
        try:
            d, r = arrays["indices"].shape[0], int(attrs["n_inputs_"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise invalid_file(path, f"inconsistent attributes ({exc})") from exc
        arrays["N"] = np.zeros((r, d, d))
    _check_consistency(path, arrays, attrs)
    for key in ATTRIBUTES:
        if key not in attrs:
            raise invalid_file(path, f"attribute {key!r} is missing")
    _check_dt(path, attrs["dt_"])
    return {"config": {k: config[k] for k in _SECTIONS}, "arrays": arrays}
