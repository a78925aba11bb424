"""The package version (one home, read by ``koopman_models.__version__`` and the model files)."""

from __future__ import annotations

__all__ = ["VERSION"]

VERSION: str = "0.1.0"
