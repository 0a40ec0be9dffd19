"""No import cycle inside the package: data flows one way (STYLE.md rule 11).

Every module of the installed layout (``corruptkit/``, ``cli/`` -> ``corruptkit.cli``, ``datasets/``
-> ``corruptkit.datasets``, ``catalog/`` -> ``corruptkit.catalog_data``) is parsed with :mod:`ast`;
its module-level imports (those run when the module is imported: not inside a function, not under
``if TYPE_CHECKING:``) become edges of a graph of ``corruptkit.*`` modules, and any strongly
connected component of more than one module is a cycle. ``from pkg import name`` is an edge to
``pkg`` and, where ``name`` is a submodule, to ``pkg.name`` too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"corruptkit": "corruptkit", "cli": "corruptkit.cli", "datasets": "corruptkit.datasets", "catalog": "corruptkit.catalog_data"}


def package_modules() -> dict[str, Path]:
    """Module name -> file, for every .py file of the installed layout."""
    found: dict[str, Path] = {}
    for folder, name in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [name, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module, *, deferred: bool) -> list[ast.Import | ast.ImportFrom]:
    """Imports executed at import time: module and class bodies, if/try/with blocks; with
    ``deferred`` also those inside functions and ``importlib.import_module("literal")`` calls.
    Never ``if TYPE_CHECKING:`` (annotations only)."""
    out: list[ast.Import | ast.ImportFrom] = []
    stack: list[ast.AST] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append(node)
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and not deferred:
            continue
        elif (
            deferred
            and isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append(ast.Import(names=[ast.alias(name=node.args[0].value)]))
        elif isinstance(node, ast.stmt) or deferred:
            stack.extend(ast.iter_child_nodes(node))
    return out


def _with_ancestors(target: str, importer: str, modules: dict[str, Path]) -> set[str]:
    """``target`` plus the packages above it that importing it runs: those that are not already
    packages of the importer (those are initialising whenever the importer runs)."""
    out = {target}
    parts = target.split(".")
    for k in range(1, len(parts)):
        ancestor = ".".join(parts[:k])
        if ancestor in modules and not importer.startswith(ancestor + "."):
            out.add(ancestor)
    return out


def import_graph(modules: dict[str, Path], *, deferred: bool = False) -> dict[str, set[str]]:
    """Edges module -> the package modules its module-level imports run.

    ``from pkg import name`` needs ``pkg`` itself to have run (an edge to ``pkg``) unless ``name`` is
    a submodule, which only needs ``pkg.name`` (an edge to it).
    """
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text("utf-8"), str(path)), deferred=deferred):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in targets:
                if t in modules:
                    graph[name].update(_with_ancestors(t, name, modules) - {name})
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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


def _path_in(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """One concrete cycle through the component's first module, for the failure message."""
    members, start = set(comp), comp[0]
    parent: dict[str, str] = {start: start}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            if start in graph[v]:
                path = [v]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            for w in sorted(graph[v] & members):
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    return comp


def test_the_package_has_no_import_cycle():
    graph = import_graph(package_modules())
    found = cycles(graph)
    assert not found, "import cycles: " + "; ".join(" -> ".join(_path_in(graph, c)) for c in found)


def test_no_cycle_through_deferred_imports_either():
    """A function-level import that closes a circle (train <-> train_fusion <-> train_perception
    once did) is a layering defect even though it runs: each stage imports only the stages before it."""
    graph = import_graph(package_modules(), deferred=True)
    found = cycles(graph)
    assert not found, "import cycles through deferred imports: " + "; ".join(" -> ".join(_path_in(graph, c)) for c in found)


# --- the checker itself ---


def _graph_of(tmp_path: Path, files: dict[str, str], deferred: bool = False) -> dict[str, set[str]]:
    modules = {}
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        parts = ["corruptkit", *Path(rel).with_suffix("").parts]
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return import_graph(modules, deferred=deferred)


def test_a_two_module_cycle_is_found(tmp_path):
    graph = _graph_of(tmp_path, {"__init__.py": "", "a.py": "from corruptkit.b import f\n", "b.py": "from corruptkit import a\n"})
    assert cycles(graph) == [["corruptkit.a", "corruptkit.b"]]
    assert _path_in(graph, ["corruptkit.a", "corruptkit.b"]) == ["corruptkit.a", "corruptkit.b", "corruptkit.a"]


def test_relative_and_nested_imports_count(tmp_path):
    graph = _graph_of(tmp_path, {
        "__init__.py": "",
        "p/__init__.py": "from . import x\n",
        "p/x.py": "try:\n    from ..q import y\nexcept ImportError:\n    pass\n",
        "q.py": "class C:\n    from corruptkit.p import x\n",
    })
    assert graph["corruptkit.p"] == {"corruptkit.p.x"}
    assert graph["corruptkit.p.x"] == {"corruptkit.q"}
    assert graph["corruptkit.q"] == {"corruptkit.p", "corruptkit.p.x"}  # importing p.x runs p first
    assert cycles(graph) == [["corruptkit.p", "corruptkit.p.x", "corruptkit.q"]]


def test_a_name_from_the_own_package_is_an_edge_but_a_submodule_is_not(tmp_path):
    graph = _graph_of(tmp_path, {
        "__init__.py": "",
        "p/__init__.py": "from corruptkit.p.x import X\n",
        "p/x.py": "from corruptkit.p import y\nX = 1\n",
        "p/y.py": "from corruptkit.p import X\n",
    })
    assert graph["corruptkit.p.x"] == {"corruptkit.p.y"}
    assert graph["corruptkit.p.y"] == {"corruptkit.p"}
    assert cycles(graph) == [["corruptkit.p", "corruptkit.p.x", "corruptkit.p.y"]]


@pytest.mark.parametrize("body", [
    "def f():\n    from corruptkit.a import g\n",
    "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from corruptkit.a import g\n",
])
def test_deferred_imports_are_not_edges(tmp_path, body):
    graph = _graph_of(tmp_path, {"__init__.py": "", "a.py": "import corruptkit.b\n", "b.py": body})
    assert cycles(graph) == []
    if "TYPE_CHECKING" not in body:
        assert cycles(_graph_of(tmp_path, {"__init__.py": "", "a.py": "import corruptkit.b\n", "b.py": body}, deferred=True))


def test_import_module_with_a_literal_name_is_a_deferred_edge(tmp_path):
    files = {"__init__.py": "", "a.py": "import corruptkit.b\n", "b.py": "import importlib\ndef load():\n    importlib.import_module('corruptkit.a')\n"}
    assert cycles(_graph_of(tmp_path, files)) == []
    assert cycles(_graph_of(tmp_path, files, deferred=True)) == [["corruptkit.a", "corruptkit.b"]]
