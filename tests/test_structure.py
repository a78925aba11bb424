"""The layout rules of docs/architecture.md, checked on the source tree.

No module over 700 lines; no private name (leading underscore) imported from another module; no
import cycle between the project's modules, imports inside functions included; the layering
(koopman_models imports nothing of the project, pendulum_env only koopman_models, agents no
experiments code).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("koopman_models", "pendulum_env", "agents", "koopman_pendulum")
MAX_LINES = 700


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """(module imported, names taken from it, line) for every import in the file."""
    out = []
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.extend((a.name, [], node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            out.append((base, [a.name for a in node.names], node.lineno))
    return out


def _edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, path in MODULES.items():
        for base, names, _ in _imports(name, path):
            if base in MODULES:
                edges[name].add(base)
            for n in names:
                if f"{base}.{n}" in MODULES:
                    edges[name].add(f"{base}.{n}")
        edges[name].discard(name)
    return edges


def test_the_packages_exist():
    assert {"koopman_models", "pendulum_env", "agents", "koopman_pendulum"} <= set(MODULES)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_over_the_line_limit(name):
    n = len(MODULES[name].read_text(encoding="utf-8").splitlines())
    assert n <= MAX_LINES, f"{MODULES[name].relative_to(ROOT)} has {n} lines (limit {MAX_LINES})"


def test_no_private_name_imported_from_another_module():
    bad = []
    for name, path in MODULES.items():
        for base, names, line in _imports(name, path):
            if base.split(".")[0] not in PACKAGES:
                continue
            private = [p for p in base.split(".") if p.startswith("_") and p != "__init__"]
            private += [n for n in names if n.startswith("_")]
            if private:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {private} from {base}")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    edges = _edges()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, cycles


@pytest.mark.parametrize(
    ("package", "allowed"),
    [
        ("koopman_models", {"koopman_models"}),
        ("pendulum_env", {"pendulum_env", "koopman_models"}),
        ("agents", {"agents", "pendulum_env", "koopman_models"}),
    ],
)
def test_layering(package, allowed):
    bad = []
    for name, path in MODULES.items():
        if name.split(".")[0] != package:
            continue
        for base, _, line in _imports(name, path):
            top = base.split(".")[0]
            if top in (*PACKAGES, "scripts") and top not in allowed:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {base}")
    assert not bad, "\n".join(bad)
