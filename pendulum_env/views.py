"""Read-only attribute views for the package's classes (envs, filters): one line per property."""

from __future__ import annotations

from typing import Any

__all__ = ["copied_view", "read_only"]


def read_only(attribute: str, doc: str) -> property:
    """A read-only property giving ``self.<attribute>`` itself (for immutable values)."""
    return property(lambda self: getattr(self, attribute), doc=doc)


def copied_view(attribute: str, doc: str) -> property:
    """A read-only property giving a copy of the array ``self.<attribute>`` (the caller cannot
    change the object's state through it)."""

    def get(self: Any) -> Any:
        return getattr(self, attribute).copy()

    return property(get, doc=doc)
