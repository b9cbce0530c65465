"""No import circle in ``gear_rattle_nodes`` or ``gear_rattle_analysis``.

The graph is read from the source with ``ast`` (nothing is imported).  Two rules, both tested:

* **import time**: the edges are the imports that run when a module is imported, i.e. every import
  statement outside a function body (module level, ``if`` / ``try`` blocks, class bodies); imports
  under ``if TYPE_CHECKING:`` are left out.  A circle here is a partially initialised module at
  import time.
* **all imports**: the same plus the imports inside functions.  A circle here (``a.main`` imports
  ``b`` while ``b`` imports ``a``) works at run time but ties the modules into one, which is what
  the layering forbids: a module's parts import downwards only.

An edge goes from the importing module to the module it names (``from pkg import name`` names
``pkg.name`` when that is a module, else ``pkg``), plus the packages above the target that are not
packages above the importer (importing ``a.b.c`` from ``x`` runs ``a/__init__`` and
``a/b/__init__``; from ``a.y`` it runs only ``a/b/__init__``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
PACKAGE_ROOTS = {
    "gear_rattle_nodes": REPO_ROOT / "gear_rattle_nodes" / "gear_rattle_nodes",
    "gear_rattle_analysis": REPO_ROOT / "analysis" / "src" / "gear_rattle_analysis",
}


def module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the two packages."""
    out: dict[str, Path] = {}
    for package, root in PACKAGE_ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, in_function: bool = False):
    """(node, inside a function) for every Import / ImportFrom, TYPE_CHECKING blocks skipped."""
    for child in ast.iter_child_nodes(tree):
        if isinstance(child, ast.If) and _is_type_checking(child.test):
            for other in child.orelse:
                yield from _imports(other, in_function)
            continue
        if isinstance(child, ast.Import | ast.ImportFrom):
            yield child, in_function
            continue
        inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        yield from _imports(child, inner)


def _targets(module: str, is_package: bool, node: ast.Import | ast.ImportFrom, known: set[str]) -> set[str]:
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        if node.level:
            base = module.split(".") if is_package else module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            stem = ".".join([*base, node.module] if node.module else base)
        else:
            stem = node.module or ""
        names = [f"{stem}.{alias.name}" if f"{stem}.{alias.name}" in known else stem for alias in node.names]
    out: set[str] = set()
    importer_packages = {".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 2)}
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            candidate = ".".join(parts[:i])
            if candidate in known and (candidate == name or candidate not in importer_packages):
                out.add(candidate)
    out.discard(module)
    return out


def import_graph(include_function_imports: bool) -> dict[str, set[str]]:
    """Module -> the modules of the two packages it imports (see the module docstring)."""
    files = module_files()
    known = set(files)
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        edges: set[str] = set()
        for node, in_function in _imports(tree):
            if in_function and not include_function_imports:
                continue
            edges |= _targets(module, path.name == "__init__.py", node, known)
        graph[module] = edges
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_the_graph_sees_the_suite():
    graph = import_graph(include_function_imports=True)
    assert "gear_rattle_nodes.servo_process" in graph
    assert "gear_rattle_nodes.pd_servo" in graph["gear_rattle_nodes.servo_process"]
    assert "gear_rattle_analysis.servo" in graph["gear_rattle_nodes.pd_servo"]


def test_a_circle_is_found():
    graph = {"p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}, "p.d": {"p.a"}}
    assert circles(graph) == [["p.a", "p.b", "p.c"]]


def test_relative_imports_resolve_to_modules():
    known = {"p", "p.a", "p.sub", "p.sub.b", "p.sub.c"}
    node = ast.parse("from ..a import x\nfrom . import c\n").body
    assert _targets("p.sub.b", False, node[0], known) == {"p.a"}
    assert _targets("p.sub.b", False, node[1], known) == {"p.sub.c"}
    assert _targets("p.a", False, ast.parse("from .sub.b import y").body[0], known) == {"p.sub", "p.sub.b"}


@pytest.mark.parametrize("include_function_imports", [False, True], ids=["import_time", "all_imports"])
def test_no_import_circle(include_function_imports):
    found = circles(import_graph(include_function_imports))
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)
