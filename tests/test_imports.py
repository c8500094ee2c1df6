"""Import structure of the installed package: no import cycles, no unexplained imports inside functions.

Every module of ``springgraph`` is read with :mod:`ast` (nothing is imported), including
``springgraph.factors`` and ``springgraph.training``, which live in the top-level ``factors/`` and
``training/`` directories (setuptools ``package-dir``). Rules (docs/architecture.md, dependency
direction):

- the graph of springgraph-internal imports has no cycle, neither among the imports that run when
  a module is imported (module level, class bodies, ``try`` blocks; ``if TYPE_CHECKING:`` blocks
  excluded) nor once the imports inside function bodies are added (a function-level import must not
  hide a cycle);
- an import inside a function body carries a comment ``# lazy import: <reason>`` on its line or on
  the line above.

How an import statement maps to module dependencies (``m`` is the importing module):

- ``import a.b.c`` and ``import a.b.c as y``: ``a``, ``a.b`` and ``a.b.c`` (importing a package runs
  its ``__init__``);
- ``from a.b import n``: ``a``, ``a.b``, and ``a.b.n`` where ``n`` is a submodule; relative imports
  are resolved against ``m``'s package;
- a package that is an ancestor of ``m`` is already being imported when ``m`` runs, so it counts only
  where a name is taken from it that is not a submodule (``from springgraph.models import
  SpringModel`` inside ``springgraph/models/operations.py`` is a cycle; ``from springgraph.models
  import protocol`` is not).
"""

from __future__ import annotations

import ast
import importlib.util
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT_PACKAGE = "springgraph"
PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
LAZY_MARK = "lazy import:"


def mapped_packages() -> list[str]:
    """Packages whose source lives outside ``springgraph/`` (setuptools ``package-dir`` of pyproject.toml)."""
    package_dir = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"].get("package-dir", {})
    return sorted(name for name in package_dir if name.startswith(ROOT_PACKAGE + "."))


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` at ``path:line``; ``in_function`` for imports inside a function body."""

    source: str
    target: str
    path: Path
    line: int
    in_function: bool

    def __str__(self) -> str:
        where = "in a function" if self.in_function else "module level"
        return f"{self.source} -> {self.target}  ({self.path}:{self.line}, {where})"


def _package_dir(name: str) -> Path:
    """Directory of package ``name`` as installed (``find_spec`` runs only its parents' ``__init__``)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        pytest.fail(f"{name} (pyproject.toml package-dir) is not installed: reinstall (pip install -e .)")
    return Path(list(spec.submodule_search_locations)[0]).resolve()


def package_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    roots = {ROOT_PACKAGE: _package_dir(ROOT_PACKAGE)}
    roots.update({name: _package_dir(name) for name in mapped_packages()})
    modules: dict[str, Path] = {}
    for root_name, root_dir in roots.items():
        _walk_package(root_name, root_dir, modules)
    return modules


def _walk_package(name: str, directory: Path, out: dict[str, Path]) -> None:
    init = directory / "__init__.py"
    if not init.is_file():
        return  # a data folder, not a package
    out[name] = init
    for path in sorted(directory.iterdir()):
        if path.is_dir() and path.name != "__pycache__":
            _walk_package(f"{name}.{path.name}", path, out)
        elif path.suffix == ".py" and path.name != "__init__.py":
            out[f"{name}.{path.stem}"] = path


def _ancestors(name: str) -> list[str]:
    """``a.b.c`` -> ``["a", "a.b"]``."""
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _resolve_relative(module: str, is_package: bool, level: int, target: str | None) -> str:
    """Absolute name of ``from {'.' * level}{target} import ...`` written in ``module``."""
    package = module if is_package else module.rpartition(".")[0]
    parts = package.split(".")
    base = parts[: len(parts) - (level - 1)] if level > 1 else parts
    return ".".join(base + ([target] if target else []))


def _is_type_checking_block(node: ast.AST) -> bool:
    if not isinstance(node, ast.If):
        return False
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.Module) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement outside ``if TYPE_CHECKING:`` blocks, with whether it is inside a function."""
    found: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking_block(child):
                for sub in child.orelse:  # the ``else:`` branch does run
                    visit_stmt(sub, in_function)
                continue
            visit_stmt(child, in_function)

    def visit_stmt(child: ast.AST, in_function: bool) -> None:
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            found.append((child, in_function))
        visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(tree, False)
    return found


def _targets(module: str, is_package: bool, node: ast.Import | ast.ImportFrom, modules: dict[str, Path]) -> set[str]:
    """springgraph modules that ``node`` (written in ``module``) makes Python import."""
    own_ancestors = set(_ancestors(module))
    deps: set[str] = set()

    def add_with_parents(name: str) -> None:
        for parent in _ancestors(name):
            if parent not in own_ancestors:
                deps.add(parent)
        if name not in own_ancestors:
            deps.add(name)

    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name in modules:
                add_with_parents(alias.name)
            else:  # e.g. a module that does not exist: still count its existing packages
                for parent in _ancestors(alias.name):
                    if parent in modules and parent not in own_ancestors:
                        deps.add(parent)
        return deps
    source = (_resolve_relative(module, is_package, node.level, node.module) if node.level
              else (node.module or ""))
    if source not in modules:
        return deps
    names = [alias.name for alias in node.names]
    submodules = [f"{source}.{n}" for n in names if f"{source}.{n}" in modules]
    for parent in _ancestors(source):
        if parent not in own_ancestors:
            deps.add(parent)
    takes_attributes = len(submodules) < len(names)  # includes ``import *``
    if source not in own_ancestors or takes_attributes:
        deps.add(source)
    for sub in submodules:
        add_with_parents(sub)
    deps.discard(module)
    return deps


def import_edges(modules: dict[str, Path]) -> tuple[list[Edge], list[tuple[Path, int, str]]]:
    """All springgraph-internal import edges, and every function-level import lacking a ``lazy import:`` reason."""
    edges: list[Edge] = []
    unexplained: list[tuple[Path, int, str]] = []
    for module, path in sorted(modules.items()):
        source_text = path.read_text(encoding="utf-8")
        lines = source_text.splitlines()
        tree = ast.parse(source_text, filename=str(path))
        is_package = path.name == "__init__.py"
        for node, in_function in _import_nodes(tree):
            for target in sorted(_targets(module, is_package, node, modules)):
                edges.append(Edge(module, target, path, node.lineno, in_function))
            if in_function and not _has_lazy_reason(lines, node):
                unexplained.append((path, node.lineno, ast.get_source_segment(source_text, node) or ""))
    return edges, unexplained


def _has_lazy_reason(lines: list[str], node: ast.stmt) -> bool:
    """A ``# lazy import: <reason>`` comment (non-empty reason) on the import's lines or the line above."""
    first, last = node.lineno, node.end_lineno or node.lineno
    for number in range(max(1, first - 1), last + 1):
        text = lines[number - 1]
        if "#" not in text:
            continue
        comment = text[text.index("#"):]
        if LAZY_MARK in comment and comment.split(LAZY_MARK, 1)[1].strip():
            return True
    return False


def find_cycles(edges: list[Edge]) -> list[tuple[list[str], list[Edge]]]:
    """Each strongly connected component with a cycle and one shortest cycle through it (Tarjan, then BFS)."""
    graph: dict[str, dict[str, Edge]] = {}
    for e in edges:
        graph.setdefault(e.source, {}).setdefault(e.target, e)
        graph.setdefault(e.target, {})
    components = _strongly_connected(graph)
    cycles = []
    for comp in components:
        if len(comp) < 2:
            continue
        members = set(comp)
        best: list[Edge] | None = None
        for start in sorted(members):
            path = _shortest_cycle(graph, start, members)
            if path and (best is None or len(path) < len(best)):
                best = path
        assert best is not None
        cycles.append((comp, best))
    return cycles


def _strongly_connected(graph: dict[str, dict[str, Edge]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:  # recursion depth <= number of modules (~100)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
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
            out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return out


def _shortest_cycle(graph: dict[str, dict[str, Edge]], start: str, members: set[str]) -> list[Edge] | None:
    previous: dict[str, Edge] = {}
    frontier = [start]
    seen = {start}
    while frontier:
        nxt = []
        for v in frontier:
            for w, e in sorted(graph[v].items()):
                if w not in members:
                    continue
                if w == start:
                    path = [e]
                    while path[0].source != start:
                        path.insert(0, previous[path[0].source])
                    return path
                if w not in seen:
                    seen.add(w)
                    previous[w] = e
                    nxt.append(w)
        frontier = nxt
    return None


def _format_cycles(cycles: list[tuple[list[str], list[Edge]]]) -> str:
    blocks = []
    for comp, cycle in cycles:
        names = " -> ".join([cycle[0].source] + [e.target for e in cycle])
        blocks.append(f"modules in one cycle: {', '.join(comp)}\n  e.g. {names}\n"
                      + "\n".join(f"    {e}" for e in cycle))
    return "\n".join(blocks)


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, Path], list[Edge], list[tuple[Path, int, str]]]:
    modules = package_modules()
    edges, unexplained = import_edges(modules)
    return modules, edges, unexplained


def test_walker_sees_the_mapped_packages(graph):
    """The walk covers the ``package-dir`` packages and resolves the import forms it claims to."""
    modules, edges, _ = graph
    assert {"springgraph.factors", "springgraph.training"} <= set(mapped_packages())
    assert "springgraph.factors.physics" in modules and "springgraph.training.model" in modules
    assert modules["springgraph.factors"].parent.name == "factors"
    tree = ast.parse("import springgraph.lie as L\nfrom springgraph import trajectory\nfrom . import batch\n"
                     "from ..training import model\nfrom springgraph.training import load_model\n")
    nodes = [n for n, _ in _import_nodes(tree)]
    got = [_targets("springgraph.factors.physics", False, n, modules) for n in nodes]
    assert got[0] == {"springgraph.lie"}
    assert got[1] == {"springgraph.trajectory"}
    assert got[2] == {"springgraph.factors.batch"}
    assert got[3] == {"springgraph.training", "springgraph.training.model"}
    assert got[4] == {"springgraph.training"}
    # a package importing a name from its own package (not a submodule) depends on its __init__
    own = ast.parse("from springgraph.factors import B\nfrom springgraph.factors import batch\n")
    own_nodes = [n for n, _ in _import_nodes(own)]
    assert _targets("springgraph.factors.vo", False, own_nodes[0], modules) == {"springgraph.factors"}
    assert _targets("springgraph.factors.vo", False, own_nodes[1], modules) == {"springgraph.factors.batch"}


def test_no_import_cycle_at_module_level(graph):
    """The imports that run at import time form no cycle."""
    _, edges, _ = graph
    cycles = find_cycles([e for e in edges if not e.in_function])
    assert not cycles, "import cycles (module level):\n" + _format_cycles(cycles)


def test_no_import_cycle_hidden_in_functions(graph):
    """Adding the imports inside function bodies still gives no cycle (a lazy import must not dodge one)."""
    _, edges, _ = graph
    module_level = {(e.source, e.target) for e in edges if not e.in_function}
    cycles = find_cycles(edges)
    hidden = [c for _, c in cycles if any((e.source, e.target) not in module_level for e in c)]
    assert not cycles, (f"import cycles once function-level imports are counted ({len(hidden)} of "
                        f"{len(cycles)} need one):\n" + _format_cycles(cycles))


def test_function_level_imports_state_a_reason(graph):
    """An import inside a function body needs ``# lazy import: <reason>`` on its line or the line above."""
    modules, _, unexplained = graph
    root = _package_dir(ROOT_PACKAGE).parent
    listing = "\n".join(f"    {_relative(path, root)}:{line}: {text.splitlines()[0]}"
                        for path, line, text in unexplained)
    assert not unexplained, f"{len(unexplained)} imports inside functions without '# {LAZY_MARK} <reason>':\n{listing}"


def _relative(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)
