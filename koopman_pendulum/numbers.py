"""Numbers and bases as people read them in the jobs' reports and logs: significant digits, not
float reprs."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["PLAIN_BELOW", "basis_label", "fmt"]

#: Magnitude from which :func:`fmt` writes whole numbers in scientific notation: a count of
#: steps or samples (up to 10⁶) stays whole, a diverged rollout's error does not run to 50 digits.
PLAIN_BELOW = 1e6


def fmt(value: Any, digits: int = 3) -> str:
    """``value`` with ``digits`` significant digits: ``0.7791210164315772`` -> ``0.779``,
    ``2.3000000000000003`` -> ``2.3``, ``12345.6`` -> ``12346`` (numbers below a million are
    never cut to scientific notation), ``3.2e-05`` and ``2.81e+55`` stay scientific (a diverged
    error of 56 digits reads nothing). Integers as they are, booleans
    ``yes`` / ``no``, ``None`` and NaN ``–``, infinities ``inf`` / ``-inf``; anything else
    (text) as ``str``."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(v):
        return "–"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    text = f"{v:.{digits}g}"
    return f"{v:.0f}" if "e" in text and 1 <= abs(v) < PLAIN_BELOW else text


def basis_label(row: dict[str, Any]) -> str:
    """A sweep row's basis in a few characters: ``legendre p4 q0.7`` (``p2/3`` for several)."""

    def values(value: Any) -> str:
        if isinstance(value, (list, tuple)):
            return "/".join(f"{v:g}" for v in value)
        return f"{value:g}"

    return f"{row.get('family', '?')} p{values(row.get('p', '?'))} q{values(row.get('q', '?'))}"
