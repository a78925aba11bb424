"""Controllers as files: :func:`save_controller` / :func:`load_controller` (versioned, no pickle).

One ``.npz`` archive per controller, every member a plain numeric or string array:

``__controller__``
    0-d unicode array holding a JSON document: ``{"format": "agents.controller", "version": 1,
    "package_version", "kind", "options": {...}, "arrays": {name: shape}}``. ``kind`` is the
    class (:data:`KINDS`); ``options`` its constructor keywords (JSON numbers and lists).
named arrays
    The design's weights and its computed matrices (float64, bit for bit).
``__model__``
    The bytes (uint8) of the controller's Koopman model, a :meth:`koopman_models.PQEDMD.save`
    file, read back with all of that format's checks.

Loading rebuilds the controller from its model and options, then puts the saved computed
matrices (gains, the MPC's condensed QP, the terminal cost) in place of the recomputed ones: the
loaded controller gives the same actions as the saved one, bit for bit, even where a library's
factorisation could differ in the last bit. Files are written atomically (a temporary file in
the same folder, then :func:`os.replace`). A truncated or foreign file raises a ValueError that
names the path.

:class:`agents.constrained_mpc.ConstrainedKoopmanMPC` (the controller :func:`agents.learn_swingup`
returns) is saved through its ``options_``: the keywords it was built with.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.io.files import (
    invalid_file,
    npz_path,
    read_json_header,
    read_npz_members,
    write_json_npz,
)
from koopman_models.version import VERSION

__all__ = ["CONTROLLER_FORMAT", "CONTROLLER_VERSION", "KINDS", "load_controller", "save_controller"]

CONTROLLER_FORMAT = "agents.controller"
CONTROLLER_VERSION = 1

#: Computed attributes restored after the rebuild, per class (the rest follows from the options).
_RESTORED: dict[str, tuple[str, ...]] = {
    "LinearizedLQR": ("K_",),
    "KoopmanLQR": ("K_", "K_state_"),
    "KoopmanMPC": ("H_", "G_z_", "g_ref_", "P_"),
    "ConstrainedKoopmanMPC": ("terminal",),
    "RuntimePolicy": (),
}
KINDS: tuple[str, ...] = tuple(_RESTORED)


def _invalid(path: Path | str, problem: str) -> ValueError:
    return invalid_file(path, problem, CONTROLLER_FORMAT)


def _describe(controller: Any) -> tuple[str, dict[str, Any], dict[str, np.ndarray], Any]:
    """``(kind, options, arrays, model or None)`` of a controller."""
    kind = type(controller).__name__
    if kind not in _RESTORED:
        raise ValueError(f"cannot save a {kind}: save_controller takes one of {list(KINDS)}")
    arrays = {k: np.asarray(getattr(controller, k), dtype=float) for k in _RESTORED[kind]}
    model = getattr(controller, "model", None)
    if kind == "LinearizedLQR":
        options = {"params": dataclasses.asdict(controller.params), "dt": controller.dt}
        arrays.update(Q=controller.Q, R=controller.R)
    elif kind == "KoopmanLQR":
        options = {
            "design": controller.design_, "ctrb_tol": controller.ctrb_tol,
            "drop_margin": controller.drop_margin, "lifted_weight": controller.lifted_weight,
            "angle_states": list(controller.angle_states), "keep": controller.keep,
        }  # fmt: skip
        arrays.update(Q=controller.Q, R=controller.R, target=controller.target_)
    elif kind == "KoopmanMPC":
        options = {
            "horizon": controller.horizon, "block": controller.block,
            "iterations": controller.iterations, "angle_states": list(controller.angle_states),
        }  # fmt: skip
        arrays.update(Q=controller.Q, R=controller.R, target=controller.target_)
        arrays["step_"] = np.asarray([controller.step_])
    elif kind == "ConstrainedKoopmanMPC":
        options = _jsonable(dict(controller.options_))
    else:  # RuntimePolicy: the exported document of agents.runtime
        options = {"document": controller.controller.to_document()}
    return kind, options, arrays, model


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _model_bytes(model: Any) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        written = model.save(Path(tmp) / "model.npz")
        return np.frombuffer(Path(written).read_bytes(), dtype=np.uint8).copy()


def save_controller(controller: Any, path: str | Path) -> Path:
    """Write ``controller`` to ``path`` (``.npz`` appended when missing), atomically.

    Parameters
    ----------
    controller : LinearizedLQR, KoopmanLQR, KoopmanMPC, ConstrainedKoopmanMPC or RuntimePolicy
    path : str or pathlib.Path

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For another kind of controller, or options that are not JSON (nothing is written then).
    """
    path = npz_path(path)
    kind, options, arrays, model = _describe(controller)
    members = dict(arrays)
    if model is not None:
        members["__model__"] = _model_bytes(model)
    header = {
        "format": CONTROLLER_FORMAT, "version": CONTROLLER_VERSION, "package_version": VERSION,
        "kind": kind, "options": options, "arrays": {k: list(v.shape) for k, v in arrays.items()},
        "has_model": model is not None,
    }  # fmt: skip
    problem = f"cannot save the {kind}: its options are not JSON"
    return write_json_npz(path, "__controller__", header, members, problem)


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.is_file():
        raise FileNotFoundError(f"no such controller file: {path}")
    data = read_npz_members(path, CONTROLLER_FORMAT)
    header = read_json_header(
        path, data, "__controller__", CONTROLLER_FORMAT, (CONTROLLER_VERSION,)
    )
    if header.get("kind") not in _RESTORED or not isinstance(header.get("options"), dict):
        raise _invalid(path, f"unknown kind {header.get('kind')!r}")
    for name, shape in dict(header.get("arrays", {})).items():
        arr = data.get(name)
        if arr is None or arr.dtype.kind != "f" or list(arr.shape) != list(shape):
            raise _invalid(path, f"array {name!r} is missing or not of shape {shape}")
        if not np.all(np.isfinite(arr)):
            raise _invalid(path, f"array {name!r} has non-finite values")
    return header, data


def _load_model(path: Path, data: dict[str, np.ndarray]) -> Any:
    from koopman_models.pq_edmd import PQEDMD

    raw = data.get("__model__")
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise _invalid(path, "the model ('__model__') is missing")
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "model.npz"
        file.write_bytes(raw.tobytes())
        try:
            return PQEDMD.load(file)
        except ValueError as exc:
            raise _invalid(path, f"its model: {str(exc).replace(str(file), 'model')}") from exc


def _build(kind: str, options: dict[str, Any], arrays: dict[str, np.ndarray], model: Any) -> Any:
    if kind == "LinearizedLQR":
        from agents.lqr import LinearizedLQR
        from pendulum_env.dynamics import CartPendulumParams

        params = CartPendulumParams(**options["params"])
        return LinearizedLQR(params, arrays["Q"], arrays["R"], dt=options["dt"])
    if kind == "KoopmanLQR":
        from agents.lqr import KoopmanLQR

        return KoopmanLQR(model, arrays["Q"], arrays["R"], arrays["target"], **options)
    if kind == "KoopmanMPC":
        import scipy.linalg

        from agents.mpc import KoopmanMPC

        mpc = KoopmanMPC(model, arrays["Q"], arrays["R"], arrays["target"], **options)
        mpc.H_chol_ = scipy.linalg.cho_factor(arrays["H_"])
        mpc.step_ = float(arrays["step_"][0])
        return mpc
    if kind == "ConstrainedKoopmanMPC":
        from agents.constrained_mpc import ConstrainedKoopmanMPC

        return ConstrainedKoopmanMPC(model, **options)
    from agents.rig_design import RuntimePolicy
    from agents.runtime import from_document

    return RuntimePolicy(from_document(options["document"]))


def load_controller(path: str | Path) -> Any:
    """The controller saved by :func:`save_controller` at ``path`` (an :class:`agents.Policy`).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        On a truncated, foreign or inconsistent file, or a controller that cannot be rebuilt
        (the message names the path).
    """
    path = Path(path)
    header, data = _read(path)
    kind = header["kind"]
    model = _load_model(path, data) if header.get("has_model") else None
    arrays = {k: data[k] for k in header.get("arrays", {})}
    try:
        controller = _build(kind, header["options"], arrays, model)
    except (KeyError, TypeError, ValueError) as exc:
        raise _invalid(path, f"cannot rebuild the {kind} ({type(exc).__name__}: {exc})") from exc
    for name in _RESTORED[kind]:
        current = np.asarray(getattr(controller, name))
        if current.shape != arrays[name].shape:
            raise _invalid(path, f"{name} of shape {arrays[name].shape}, rebuilt {current.shape}")
        setattr(controller, name, arrays[name])
    return controller
