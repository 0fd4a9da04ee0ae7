"""The import structure (DESIGN §4, issue 12): no import circle in either package, the
generator never imports torch nor the trainer, and only the method registry knows methods.

The graph is read from the source with ``ast``: every ``import`` / ``from ... import``
statement of every module, at module level or inside a function (a lazy import still ties two
modules together), except those under ``if TYPE_CHECKING:`` (annotations only, never run).
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("stillbox_gen", "trainer")


def _modules(package: str) -> dict[str, Path]:
    out = {}
    for p in sorted((REPO / package).rglob("*.py")):
        parts = list(p.relative_to(REPO).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Import nodes of a module, skipping ``if TYPE_CHECKING:`` bodies."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            yield from (n for s in node.orelse for n in _imports_of(s))
            continue
        yield from _imports_of(node)


def _imports_of(node: ast.AST):
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        yield node
    else:
        yield from _imports(node)


def imported_names(module: str, path: Path) -> set[str]:
    """Absolute dotted names this module imports (``from a import b`` gives ``a`` and
    ``a.b``, since ``b`` may be a module)."""
    names = set()
    for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
            continue
        if node.level:
            base = module.split(".")
            if path.name != "__init__.py":
                base = base[:-1]
            base = base[: len(base) - (node.level - 1)]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module
        names.add(mod)
        names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def import_graph(package: str) -> dict[str, set[str]]:
    """``module -> modules of the same package it imports`` (names resolved to the nearest
    enclosing module of the package)."""
    mods = _modules(package)
    graph = {}
    for m, p in mods.items():
        deps = set()
        for name in imported_names(m, p):
            while name and name not in mods:
                name = name.rpartition(".")[0]
            if name and name != m:
                deps.add(name)
        graph[m] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_the_checker_sees_circles_and_lazy_imports(tmp_path):
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    src = tmp_path / "a.py"
    src.write_text("def f():\n    from .b import x\n")  # a lazy import counts
    assert "pkg.b.x" in imported_names("pkg.a", src)
    src.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import x\n")
    assert "pkg.b" not in imported_names("pkg.a", src)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circle(package):
    graph = import_graph(package)
    assert len(graph) > 20  # the whole package was read
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_generator_imports_neither_torch_nor_the_trainer():
    bad = {m: sorted(n for n in imported_names(m, p)
                     if n.split(".")[0] in ("torch", "trainer"))
           for m, p in _modules("stillbox_gen").items()}
    assert not {m: n for m, n in bad.items() if n}


def test_importing_every_generator_module_loads_no_torch():
    """At run time too (a third-party import could pull torch in): import the package and
    every module of it in a fresh interpreter, then look at sys.modules."""
    code = ("import importlib, sys\n"
            "import stillbox_gen\n"
            "assert 'torch' not in sys.modules, 'import stillbox_gen loads torch'\n"
            f"for m in {sorted(m for m in _modules('stillbox_gen') if '__main__' not in m)!r}:\n"
            "    importlib.import_module(m)\n"
            "    assert 'torch' not in sys.modules, m + ' loads torch'\n"
            "print('ok')\n")
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYOPENGL_PLATFORM": "egl"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=REPO, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_only_the_registry_knows_the_methods():
    """No switch on a method's name outside ``trainer/methods/__init__.py`` (``method ==
    "..."``, ``method in ("...", ...)``): the loop, the data, eval and the study ask the
    method (issue 12)."""
    switch = re.compile(r"""\bmethod\s*(==|!=)\s*["']|["']\s*(==|!=)\s*[\w.]*method\b"""
                        r"""|\bmethod\s+(not\s+)?in\s*[(\[{]\s*["']""")
    registry = REPO / "trainer" / "methods" / "__init__.py"
    hits = [f"{p.relative_to(REPO)}:{i}: {line.strip()}"
            for p in _modules("trainer").values() if p != registry
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if switch.search(line)]
    assert not hits, hits
