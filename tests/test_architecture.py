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


def _imports(tree: ast.AST, annotations: bool = False):
    """Import nodes of a module, skipping ``if TYPE_CHECKING:`` bodies unless ``annotations``."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node) and not annotations:
            yield from (n for s in node.orelse for n in _imports_of(s, annotations))
            continue
        yield from _imports_of(node, annotations)


def _imports_of(node: ast.AST, annotations: bool = False):
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        yield node
    else:
        yield from _imports(node, annotations)


def imported_names(module: str, path: Path, annotations: bool = False) -> set[str]:
    """Absolute dotted names this module imports (``from a import b`` gives ``a`` and
    ``a.b``, since ``b`` may be a module); ``annotations``: count ``if TYPE_CHECKING:`` ones."""
    names = set()
    for node in _imports(ast.parse(path.read_text(encoding="utf-8")), annotations):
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


def import_graph(package: str, annotations: bool = False) -> dict[str, set[str]]:
    """``module -> modules of the same package it imports`` (names resolved to the nearest
    enclosing module of the package); ``annotations``: annotation-only imports count too."""
    mods = _modules(package)
    graph = {}
    for m, p in mods.items():
        deps = set()
        for name in imported_names(m, p, annotations):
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


@pytest.mark.parametrize("annotations", [False, True], ids=["run-time", "with-annotations"])
@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circle(package, annotations):
    """No circle at run time, nor counting imports made only for annotations."""
    graph = import_graph(package, annotations)
    assert len(graph) > 20  # the whole package was read
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


#: The generator's rooms, lowest first (docs/dev/architecture.md): a module imports only from
#: its own room or the rooms below it; the root's modules (entry points and orchestration)
#: are the top floor, the package's ``__init__`` (version numbers, no imports) the ground.
GEN_ROOMS = ("core", "world", "gl", "dataset", "tools")


def generator_floor(module: str) -> int:
    """0 for the package itself, 1.. for the rooms in order, the top for root modules."""
    parts = module.split(".")
    if len(parts) == 1:
        return 0
    if parts[1] in GEN_ROOMS:
        return 1 + GEN_ROOMS.index(parts[1])
    return 1 + len(GEN_ROOMS)


def upward_imports(graph: dict[str, set[str]], floor) -> list[str]:
    return sorted(f"{m} -> {d}" for m, deps in graph.items() for d in deps
                  if floor(d) > floor(m))


def test_the_room_checker_sees_an_upward_arrow():
    graph = {"stillbox_gen.world.scene": {"stillbox_gen.core.config"},
             "stillbox_gen.core.config": {"stillbox_gen.gl.renderer"},
             "stillbox_gen.gl.renderer": set()}
    assert upward_imports(graph, generator_floor) == [
        "stillbox_gen.core.config -> stillbox_gen.gl.renderer"]


def test_generator_rooms_are_in_strict_order():
    graph = import_graph("stillbox_gen", annotations=True)
    rooms = {m.split(".")[1] for m in graph if m.count(".") >= 2}
    assert rooms == set(GEN_ROOMS)  # every sub-package is a room of the order
    assert upward_imports(graph, generator_floor) == []


def test_trainer_studies_are_a_room_of_their_own():
    """The studies sit on top: nothing below imports them but the CLI that runs them, and
    evaluation (``trainer.eval``) never reaches up into a study."""
    graph = import_graph("trainer", annotations=True)
    studies = {m for m in graph if m.startswith("trainer.studies")}
    assert len(studies) >= 7
    users = sorted(m for m, deps in graph.items() if deps & studies and m not in studies)
    assert users == ["trainer.cli"]


def test_the_trainer_config_imports_no_method():
    """The config knows no method: importing it and the registry loads no method module and
    no torch, and the registry building a config of one method loads that method only."""
    graph = import_graph("trainer", annotations=True)
    assert not {d for d in graph["trainer.config"] if d.startswith("trainer.methods")}
    code = ("import sys\n"
            "import trainer.config\n"
            "from trainer.methods import METHODS, config_from_dict, run_config\n"
            "loaded = lambda: sorted(m for m in sys.modules if m.startswith('trainer.methods.'))\n"
            "assert 'torch' not in sys.modules, 'the config or the registry loads torch'\n"
            "assert loaded() == [], loaded()\n"
            "cfg = config_from_dict(run_config('unsupervised').to_dict())\n"
            "assert cfg.method == 'unsupervised' and cfg.options is not None\n"
            "assert 'trainer.methods.supervised' not in loaded(), loaded()\n"
            "assert 'trainer.methods.sfmlearner' not in loaded(), loaded()\n"
            "print('ok')\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=REPO, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_an_unresolved_run_config_fails_in_one_line():
    from trainer.config import RunConfig
    from trainer.errors import ConfigError

    with pytest.raises(ConfigError, match="options unresolved"):
        RunConfig().validate()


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
