"""The import structure (docs/dev/architecture.md): no import circle in either package, the
generator never imports torch nor the trainer, and only the method registry knows methods;
every module is named in docs/dev/architecture.md, and the repository's text points to its own
docs for decisions (no outside design file, no bare issue number, no machine path).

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
    method (docs/dev/adding-a-method.md)."""
    switch = re.compile(r"""\bmethod\s*(==|!=)\s*["']|["']\s*(==|!=)\s*[\w.]*method\b"""
                        r"""|\bmethod\s+(not\s+)?in\s*[(\[{]\s*["']""")
    registry = REPO / "trainer" / "methods" / "__init__.py"
    hits = [f"{p.relative_to(REPO)}:{i}: {line.strip()}"
            for p in _modules("trainer").values() if p != registry
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if switch.search(line)]
    assert not hits, hits


# ------------------------------------------------------------------ the architecture page

ARCHITECTURE = REPO / "docs" / "dev" / "architecture.md"


def module_key(package: str, path: Path) -> str:
    """How docs/dev/architecture.md names a module: its path inside the package without
    ``.py`` (``world/scene``, ``cli``); a room's ``__init__`` is the room (``world/``), the
    package's own ``__init__`` is ``__init__``."""
    rel = path.relative_to(REPO / package).with_suffix("")
    if rel.name == "__init__" and rel.parent != Path("."):
        return rel.parent.as_posix() + "/"
    return rel.as_posix()


def page_section(text: str, package: str) -> str:
    """The part of the page under the heading ``## `package/` `` (up to the next ``## ``)."""
    head = f"## `{package}/`"
    assert head in text, f"docs/dev/architecture.md has no section {head}"
    return text.split(head, 1)[1].split("\n## ", 1)[0]


def names_in(section: str) -> set[str]:
    """Every backticked name in a section (``world/scene``, ``world/``, ``cli``)."""
    return set(re.findall(r"`([\w/]+)`", section))


def test_module_keys_and_names_on_the_page():
    assert module_key("stillbox_gen", REPO / "stillbox_gen" / "world" / "scene.py") == \
        "world/scene"
    assert module_key("stillbox_gen", REPO / "stillbox_gen" / "world" / "__init__.py") == \
        "world/"
    assert module_key("trainer", REPO / "trainer" / "__init__.py") == "__init__"
    page = "## `pkg/`\n| `a` | `room/b` | `room/` |\n## `other/`\n`c`\n"
    assert names_in(page_section(page, "pkg")) == {"a", "room/b", "room/"}
    assert "c" not in names_in(page_section(page, "pkg"))


@pytest.mark.parametrize("package", PACKAGES)
def test_every_module_is_named_in_the_architecture_page(package):
    named = names_in(page_section(ARCHITECTURE.read_text(encoding="utf-8"), package))
    modules = sorted((REPO / package).rglob("*.py"))
    assert len(modules) > 20  # the whole package was read
    missing = [str(p.relative_to(REPO)) for p in modules if module_key(package, p) not in named]
    assert not missing, f"modules not named in docs/dev/architecture.md: {missing}"


# ------------------------------------------------------------------ the repository's text

#: What the repository's text must not hold. Each pattern is built from pieces so that this
#: file does not match itself.
FORBIDDEN_TEXT = {
    # a section of a design file that is not in the repository
    "outside design reference": re.compile(r"\bDESIGN" + r"\s*\u00a7"),
    # an issue number as the reason for a decision ("issue N", "issues N", "issue #N", "(#N)"
    # with N a number): the decision belongs in the doc section of its topic
    "bare issue number": re.compile(r"\bissues?" + r"\s+#?\d+\b|(?<![\w&#/])#" + r"\d{1,4}\b",
                                    re.IGNORECASE),
    # a path of one machine (generic examples such as /tmp/OUT are fine)
    "absolute machine path": re.compile(r"(?<![\w.~-])/(?:work|root|home)" + r"/"),
}
TEXT_SUFFIXES = {".py", ".md", ".toml", ".sh", ".txt", ".yaml", ".yml", ".cfg", ".ini", ".json"}
TEXT_NAMES = {"Makefile", "run", "LICENSE", ".gitignore"}


def repository_text_files() -> list[Path]:
    """Tracked and new (not ignored) text files of the checkout: ``git ls-files`` when this is
    a git checkout, else every file outside hidden, build and cache folders."""
    res = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO,
                         capture_output=True, text=True)
    if res.returncode == 0 and res.stdout.strip():
        paths = [REPO / line for line in res.stdout.splitlines()]
    else:
        skip = {"build", "dist", "__pycache__", "demo", "runs", "out"}
        paths = []
        for d, dirs, files in os.walk(REPO):
            dirs[:] = [x for x in dirs if x not in skip and not x.startswith(".")
                       and not x.endswith(".egg-info")]
            paths += [Path(d) / f for f in files]
    return sorted(p for p in paths if p.is_file()
                  and (p.suffix in TEXT_SUFFIXES or p.name in TEXT_NAMES))


def forbidden_in(text: str) -> list[tuple[str, str]]:
    """``(kind, match)`` for every forbidden piece of ``text``."""
    return [(kind, m.group(0)) for kind, pat in FORBIDDEN_TEXT.items()
            for m in pat.finditer(text)]


def test_the_text_checker_sees_what_it_must():
    design = "DESIGN " + "\u00a73"
    assert forbidden_in(f"see {design} for why") == [("outside design reference", design[:-1])]
    bare = "done for Issue " + "15, and issues " + "4; see #" + "17"
    assert [k for k, _ in forbidden_in(bare)] == ["bare issue number"] * 3
    assert [k for k, _ in forbidden_in("--out /" + "work/runs/x, cd /" + "root/y")] == \
        ["absolute machine path"] * 2
    clean = ("docs/scenes.md, \"Format versions\"; colour '#1f77b4'; --out /tmp/OUT; "
             "the issue's target; /nonexistent/root; ~/work/x; [link](#format-versions)")
    assert forbidden_in(clean) == []


def test_the_repository_text_points_to_its_own_docs():
    files = repository_text_files()
    assert any(p.name == "architecture.md" for p in files)  # the checkout was read
    hits = [f"{p.relative_to(REPO)}:{i}: {kind}: {found!r}"
            for p in files
            for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace")
                                     .splitlines(), 1)
            for kind, found in forbidden_in(line)]
    assert not hits, "\n".join(hits)
