"""sklearn-style constructor parameters of an estimator: ``get_params``, ``set_params``, repr.

The parameters are the keyword arguments of the subclass's ``__init__``, each stored under its own
name (the sklearn convention); the repr lists those that differ from their defaults.
"""

from __future__ import annotations

import inspect
from typing import Any

__all__ = ["ParamsMixin"]


class ParamsMixin:
    """``get_params`` / ``set_params`` / ``__repr__`` from the signature of ``__init__``."""

    @classmethod
    def param_names(cls) -> list[str]:
        """Names of the constructor parameters, in signature order."""
        sig = inspect.signature(cls.__init__)
        return [name for name in sig.parameters if name != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters as a dict (``deep`` is accepted for sklearn compatibility)."""
        return {name: getattr(self, name) for name in self.param_names()}

    def set_params(self, **params: Any) -> Any:
        """Set constructor parameters; the fitted state is left as it is until the next fit."""
        valid = set(self.param_names())
        for key, value in params.items():
            if key not in valid:
                raise ValueError(
                    f"invalid parameter {key!r} for {type(self).__name__}; valid: {sorted(valid)}"
                )
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        defaults = {
            k: v.default
            for k, v in inspect.signature(type(self).__init__).parameters.items()
            if k != "self"
        }
        args = [
            f"{k}={getattr(self, k)!r}"
            for k in self.param_names()
            if not _same(getattr(self, k), defaults[k])
        ]
        return f"{type(self).__name__}({', '.join(args)})"


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except Exception:
        return a is b
