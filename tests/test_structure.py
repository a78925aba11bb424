"""The layout rules of docs/architecture.md, checked on the source tree.

One idea per module, with a generous line cap as a guard (900); ``koopman_models`` in
sub-packages that show the pipeline, no ``*_step.py`` twin of an algorithm's module and no
function over 80 lines of code there; the old import paths kept behind a DeprecationWarning; no
private name (leading underscore) imported from another module; no import cycle between the
project's modules, imports inside functions included; the layering (koopman_models imports
nothing of the project, pendulum_env only koopman_models, agents no experiments code); library
code names no issue and tells no history.
"""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("koopman_models", "pendulum_env", "agents", "koopman_pendulum")
MAX_LINES = 900
#: Lines of code of a function (its docstring not counted).
MAX_FUNCTION_LINES = 80
KOOPMAN_SUBPACKAGES = ("bases", "fit", "predict", "selection", "io")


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


def test_koopman_models_is_laid_out_as_its_pipeline():
    top = ROOT / "koopman_models"
    for sub in KOOPMAN_SUBPACKAGES:
        assert (top / sub / "__init__.py").is_file(), f"koopman_models/{sub}/ is missing"
    flat = sorted(p.stem for p in top.glob("*.py") if not p.stem.startswith("_"))
    assert len(flat) <= 10, f"koopman_models/ holds {len(flat)} flat modules: {flat}"


@pytest.mark.parametrize("package", PACKAGES)
def test_no_step_twin_of_an_algorithm_module(package):
    twins = sorted(str(p.relative_to(ROOT)) for p in (ROOT / package).rglob("*_step.py"))
    assert not twins, f"a step belongs in its algorithm's module: {twins}"


def _function_lengths(path: Path) -> list[tuple[str, int, int]]:
    """(name, line, lines of code without the docstring) of every function in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            first = node.body[0]
            has_doc = isinstance(first, ast.Expr) and isinstance(
                getattr(first, "value", None), ast.Constant
            )
            start = first.end_lineno + 1 if has_doc and len(node.body) > 1 else node.lineno
            out.append((node.name, node.lineno, node.end_lineno - start + 1))
    return out


def test_no_function_over_80_lines_in_koopman_models():
    long = [
        f"{path.relative_to(ROOT)}:{line} {name} ({n} lines)"
        for name, path in MODULES.items()
        if name.split(".")[0] == "koopman_models"
        for name, line, n in _function_lengths(path)
        if n > MAX_FUNCTION_LINES
    ]
    assert not long, "\n".join(long)


def test_the_function_length_rule_counts_code_not_docstrings(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(81))
    doc = "\n".join("    text" for _ in range(200))
    (tmp_path / "m.py").write_text(f'def f():\n    """\n{doc}\n    """\n{body}\n')
    [(name, _, n)] = _function_lengths(tmp_path / "m.py")
    assert (name, n) == ("f", 81)


MOVED_PATHS = [
    ("koopman_models.edmd", "koopman_models.pq_edmd"),
    ("koopman_models.index_set", "koopman_models.bases.indices"),
    ("koopman_models.stabilize_step", "koopman_models.fit.stability"),
    ("koopman_models.sweep_cv", "koopman_models.selection.cv"),
    ("koopman_models.recovery", "koopman_models.fit.state_recovery"),
    ("agents.recovery", "agents.rest_recovery"),
    ("agents.rl_checkpoint", "agents.rl.checkpoint"),
]


@pytest.mark.parametrize(("old", "new"), MOVED_PATHS)
def test_an_old_import_path_warns_and_gives_the_new_module(old, new):
    """In a fresh interpreter, so that neither module is imported yet."""
    code = (
        "import importlib, warnings\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        f"    old = importlib.import_module({old!r})\n"
        f"new = importlib.import_module({new!r})\n"
        "assert old is new, (old, new)\n"
        "msgs = [str(x.message) for x in w if issubclass(x.category, DeprecationWarning)]\n"
        f"assert any({new!r} in m for m in msgs), msgs\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_koopman_mpc_keeps_its_old_home_behind_a_warning():
    import agents.lqr
    import agents.mpc

    with pytest.warns(DeprecationWarning, match="agents.mpc"):
        assert agents.lqr.KoopmanMPC is agents.mpc.KoopmanMPC


def test_every_moved_module_is_reachable():
    from koopman_models.compat import KOOPMAN_MODELS_MOVED

    for new in set(KOOPMAN_MODELS_MOVED.values()):
        importlib.import_module(f"koopman_models.{new}")


_ISSUE = re.compile(r"\bissues? \d+|\bissue #?\d+", re.IGNORECASE)


@pytest.mark.parametrize("package", PACKAGES)
def test_library_code_names_no_issue(package):
    hits = [
        f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if _ISSUE.search(line)
    ]
    assert not hits, "a comment says why, not which issue:\n" + "\n".join(hits)
