"""The library's import graph has no cycles, and no library module is over 600 lines.

The graph is read from the source with ``ast``: every ``import`` and ``from ... import``
anywhere in a module (module level and inside functions, so a function-level import that
only hides a cycle still counts; ``if TYPE_CHECKING:`` blocks do not run and are left out),
relative imports resolved, ``envs/``, ``planners/`` and ``models/`` named as the installed
``jaxloco.envs``, ``jaxloco.planners`` and ``jaxloco.models``. An edge goes to the most
specific jaxloco module named: ``from jaxloco.control import tasks`` is an edge to
``jaxloco.control.tasks``, ``from jaxloco.control import solve`` one to ``jaxloco.control``.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# package name -> source folder (pyproject.toml's package-dir)
PACKAGES = {
    "jaxloco": ROOT / "jaxloco",
    "jaxloco.envs": ROOT / "envs",
    "jaxloco.planners": ROOT / "planners",
    "jaxloco.models": ROOT / "models",
}
MAX_LINES = 600


def library_modules() -> dict[str, Path]:
    """Module name -> file, for every module of the installed package tree."""
    modules = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if any(
                not (folder.joinpath(*rel.parts[:i]) / "__init__.py").is_file()
                for i in range(1, len(rel.parts))
            ):
                continue  # a script in a data folder (models/atlas/make_atlas.py), not a module
            modules[".".join([package, *parts])] = path
    return modules


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(tree: ast.AST):
    """Every Import/ImportFrom node that runs (anything but ``if TYPE_CHECKING:`` bodies)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and _is_type_checking(node):
            todo.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        todo.extend(ast.iter_child_nodes(node))


def _most_specific(name: str, modules) -> str | None:
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in modules:
            return candidate
    return None


def import_graph(modules: dict[str, Path], root: Path = ROOT) -> dict[str, dict[str, list[str]]]:
    """``graph[a][b]``: where (``file:line``) module ``a`` imports module ``b``."""
    graph: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        where_base = f"{path.relative_to(root)}"
        for node in _import_nodes(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                targets = [f"{origin}.{alias.name}" for alias in node.names]
                targets = [t if t in modules else origin for t in targets]
            for target in targets:
                dep = _most_specific(target, modules)
                if dep is not None and dep != name:
                    graph[name][dep].append(f"{where_base}:{node.lineno}")
    return graph


def strongly_connected(graph) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_walker_sees_the_whole_package():
    modules = library_modules()
    for name in ("jaxloco", "jaxloco.cli", "jaxloco.envs", "jaxloco.planners", "jaxloco.models"):
        assert name in modules
    graph = import_graph(modules)
    assert "jaxloco" in graph["jaxloco.cli"]  # from jaxloco import __version__
    assert len(graph) > len(modules) // 2  # most modules import another jaxloco module


def test_the_walker_finds_a_planted_cycle(tmp_path):
    pkg = tmp_path / "jaxloco"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .a import f\n")
    (pkg / "sub" / "a.py").write_text("def f():\n    from jaxloco.sub import b\n")
    (pkg / "sub" / "b.py").write_text("from . import a\n")
    (pkg / "sub" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from jaxloco.sub import a\n"
    )
    modules = {
        "jaxloco": pkg / "__init__.py",
        "jaxloco.sub": pkg / "sub" / "__init__.py",
        "jaxloco.sub.a": pkg / "sub" / "a.py",
        "jaxloco.sub.b": pkg / "sub" / "b.py",
        "jaxloco.sub.c": pkg / "sub" / "c.py",
    }
    graph = import_graph(modules, root=tmp_path)
    assert strongly_connected(graph) == [["jaxloco.sub.a", "jaxloco.sub.b"]]
    assert "jaxloco.sub.c" not in graph  # TYPE_CHECKING imports do not run


def test_no_import_cycles():
    graph = import_graph(library_modules())
    cycles = strongly_connected(graph)
    report = []
    for comp in cycles:
        members = set(comp)
        edges = [
            f"    {a} -> {b}  ({', '.join(graph[a][b])})"
            for a in comp
            for b in sorted(graph[a])
            if b in members
        ]
        report.append(" <-> ".join(comp) + "\n" + "\n".join(edges))
    assert not cycles, "import cycles:\n" + "\n".join(report)


def test_library_modules_are_at_most_600_lines():
    long = {
        str(path.relative_to(ROOT)): n
        for path in library_modules().values()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"
