"""The experiments' one reporting layer: JSON-safe data, markdown tables, CSV, atomic files.

Every file of a job goes through :func:`write_text`, :func:`write_json`, :func:`write_csv` or, for
files another library writes (figures, models, sweep tables), :func:`atomic_path`: the content
lands in a temporary file of the same folder, then :func:`os.replace` puts it in place, so an
interrupted run never leaves a half-written file under the final name.

JSON rule for non-finite numbers
--------------------------------
:func:`to_jsonable` turns every non-finite float (``inf``, ``-inf``, ``NaN``) into ``None``, which
JSON writes as ``null``: standard JSON has no infinity, and ``null`` parses everywhere. A
diverging model's error therefore reads ``null`` in ``results.json``; the CSV tables keep the
exact value (``inf``), since CSV has no such restriction.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "agg_pyplot",
    "atomic_path",
    "markdown_table",
    "save_figure",
    "to_jsonable",
    "write_csv",
    "write_json",
    "write_summary",
    "write_text",
]


def to_jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes as standard JSON.

    Mappings become dicts with ``str`` keys; lists, tuples and arrays become lists; numpy scalars
    become Python ``bool`` / ``int`` / ``float``; complex numbers ``[real, imag]``; non-finite
    floats ``None`` (the module's one rule, see above). Anything else is returned unchanged.
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, (complex, np.complexfloating)):
        return [to_jsonable(obj.real), to_jsonable(obj.imag)]
    return obj


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on success, move it onto ``path``.

    For writers that take a path (``fig.savefig``, ``model.save``): the suffix is kept so that
    they infer the format (and numpy does not append ``.npz``). On an exception the temporary
    file is removed and ``path`` is left as it was. The parent folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def agg_pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (imported on first use: slow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, *, dpi: int) -> Path:
    """Lay out ``fig`` (tight, unless it has a layout engine of its own), write it to ``path``
    atomically at ``dpi``, close it; returns the path. The saved box is the drawn artists'
    (``bbox_inches="tight"``), so a legend or colour bar beside the axes is never clipped."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", pad_inches=0.05)
    agg_pyplot().close(fig)
    return Path(path)


def write_text(path: str | Path, text: str, *, newline: str | None = None) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path.

    ``newline`` is passed to :func:`open` (``""`` writes line endings as they are, for CSV).
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with tmp.open("x", encoding="utf-8", newline=newline) as fh:
            fh.write(text)
    return path


def write_json(path: str | Path, obj: Any, *, indent: int = 1) -> Path:
    """Write :func:`to_jsonable` of ``obj`` as JSON (``indent`` spaces) atomically."""
    return write_text(path, json.dumps(to_jsonable(obj), indent=indent))


def write_summary(out: str | Path, text: str) -> Path:
    """Write a benchmark's summary ``text`` to ``<out>/summary.md`` atomically, then print it
    after a blank line; returns the file written."""
    path = write_text(Path(out) / "summary.md", text)
    print()
    print(text)
    return path


def write_csv(
    path: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any] | Sequence[Any]],
) -> Path:
    """Write a header and rows as CSV (:mod:`csv`'s default dialect) atomically.

    A row is a mapping (keys among ``columns``; a missing key writes an empty cell) or a sequence
    of cells in column order. Cells are written with ``str`` as :mod:`csv` does; format numbers
    before if a fixed notation is wanted.

    Raises
    ------
    ValueError
        If a mapping row has a key that is not a column.
    """
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(columns)
    for row in rows:
        if isinstance(row, Mapping):
            extra = set(row) - set(columns)
            if extra:
                raise ValueError(f"row has keys that are not columns: {sorted(extra)}")
            writer.writerow([row.get(c, "") for c in columns])
        else:
            writer.writerow(row)
    return write_text(path, buf.getvalue(), newline="")


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub markdown table (no trailing newline); ``|`` in a cell is escaped."""
    cells = [str(h).replace("|", "\\|") for h in header]
    lines = ["| " + " | ".join(cells) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for row in rows:
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |")
    return "\n".join(lines)
