"""Old import paths of moved modules, kept for one release behind a :class:`DeprecationWarning`.

``import koopman_models.edmd`` gives the module :mod:`koopman_models.pq_edmd` itself (the same
object, so monkeypatching either name patches both) and warns once per old name. The finder
imports nothing of the package, so that :mod:`agents` can install its own table with it.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Mapping
from types import ModuleType

__all__ = ["KOOPMAN_MODELS_MOVED", "install"]

#: Old submodule name -> its new home (every old path of ``koopman_models``).
KOOPMAN_MODELS_MOVED: dict[str, str] = {
    "indices": "bases.indices",
    "index_set": "bases.indices",
    "polynomials": "bases.polynomials",
    "embeddings": "bases.embeddings",
    "basis": "bases.basis",
    "lifting": "bases.basis",
    "least_squares": "fit.least_squares",
    "pruning": "fit.pruning",
    "prune_step": "fit.pruning",
    "stability": "fit.stability",
    "stable_soc": "fit.stability",
    "stabilize_step": "fit.stability",
    "multistep": "fit.multistep",
    "multistep_step": "fit.multistep",
    "symmetry": "fit.symmetry",
    "recovery": "fit.state_recovery",
    "rollout": "predict.rollout",
    "relift": "predict.relift",
    "statespace": "predict.statespace",
    "metrics": "predict.metrics",
    "sweep_grid": "selection.grid",
    "candidate": "selection.candidate",
    "sweep_result": "selection.result",
    "basis_sweep": "selection.sweep",
    "sweep_run": "selection.sweep",
    "sweep_cv": "selection.cv",
    "loading": "io.loading",
    "model_state": "io.model_state",
    "minari_data": "io.minari",
    "edmd": "pq_edmd",
    "estimator_params": "params",
}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``<package>.<old>`` and loads it as the module at its new path."""

    def __init__(self, package: str, moved: Mapping[str, str]) -> None:
        self.package = package
        self.moved = dict(moved)

    def new_name(self, fullname: str) -> str | None:
        head, _, old = fullname.rpartition(".")
        if head != self.package or old not in self.moved:
            return None
        return f"{self.package}.{self.moved[old]}"

    def find_spec(self, fullname, path=None, target=None):
        if self.new_name(fullname) is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        new = self.new_name(spec.name)
        warnings.warn(
            f"{spec.name} moved to {new}; the old path is removed in the next release",
            DeprecationWarning,
            stacklevel=_importer_stacklevel(),
        )
        return importlib.import_module(new)

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the new module is already imported."""


def _importer_stacklevel() -> int:
    """The ``stacklevel`` that points a warning at the code doing the import."""
    frame, level = sys._getframe(1), 1
    while frame is not None and (
        frame.f_code.co_filename.startswith("<frozen importlib")
        or frame.f_code.co_filename == __file__
    ):
        frame, level = frame.f_back, level + 1
    return level


def install(package: str, moved: Mapping[str, str]) -> None:
    """Add the finder of ``package``'s old paths to :data:`sys.meta_path` (once)."""
    if not any(isinstance(f, _MovedModuleFinder) and f.package == package for f in sys.meta_path):
        sys.meta_path.append(_MovedModuleFinder(package, moved))
