"""Checks of reports people read, shared by the tests of the jobs' figures and markdown."""

from __future__ import annotations

import re

__all__ = ["check_figure", "overprecise_numbers", "significant_digits"]


def significant_digits(number: str) -> int:
    """Significant digits of a decimal written without exponent (``0.00725`` -> 3)."""
    digits = number.lstrip("-").replace(".", "").lstrip("0")
    return len(digits)


def overprecise_numbers(text: str) -> list[str]:
    """The decimal numbers of ``text`` (outside scientific notation) with more than 6
    significant digits."""
    found = re.findall(r"(?<![\w.])-?\d+\.\d+(?![\d.]*e[+-]?\d)", text)
    return [n for n in found if significant_digits(n) > 6]


def check_figure(fig):
    """A title (the figure's or its first axes'), a y label on every axes, an x label on the
    bottom row, a legend with labelled entries when several lines share an axes."""
    axes = fig.get_axes()
    assert axes
    suptitle = fig._suptitle.get_text() if fig._suptitle is not None else ""
    assert suptitle or axes[0].get_title(), "figure without a title"
    for ax in axes:
        assert ax.get_ylabel(), f"axes {ax.get_title()!r} without a y label"
        if ax.get_subplotspec().is_last_row():
            assert ax.get_xlabel(), f"axes {ax.get_title()!r} without an x label"
    legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None]
    if any(len(ax.get_lines()) > 1 for ax in axes):
        assert legends, "several lines and no legend"
    for legend in legends:
        assert all(t.get_text() for t in legend.get_texts())
