"""No import circles inside the package: no module of ``skyharvest`` imports a module that imports it back,
directly or through others.

Every module found by ``pkgutil.walk_packages`` over ``src/skyharvest`` is parsed with ``ast`` (never
imported), and each of its imports of a ``skyharvest`` module becomes an edge of the module graph:

* absolute (``import skyharvest.a.b``, ``from skyharvest.a import b``) and relative (``from ..a import b``,
  ``from . import b``) forms;
* ``from P import n`` is an edge to the module ``P.n`` when there is one (a submodule), else to ``P`` (``n`` is a
  name defined in ``P``);
* the parent packages that Python runs first (``skyharvest/__init__.py`` for any ``skyharvest.x``) are not
  edges: every module would otherwise be in a circle with any package ``__init__`` that re-exports it;
* imports at any depth count, function-level (lazy) imports and ``if TYPE_CHECKING:`` blocks included. A lazy
  import only moves a circle from import time to call time; the two modules still cannot be understood, tested
  or split apart one without the other. (The old sweep <-> ray_backend circle was of this kind: ray_backend
  imported sweep at module level, sweep imported ray_backend inside ``sweep()``.) The module-level graph is
  checked on its own as well, so that a failure says which kind of circle it is;
* names given as strings (``importlib.import_module("skyharvest.x")``, the package's lazy ``__getattr__``
  table, entry points) are not edges: they cannot be resolved by reading the code.
"""

from __future__ import annotations

import ast
import pkgutil
from dataclasses import dataclass
from pathlib import Path

import pytest

import skyharvest

PACKAGE = "skyharvest"
SRC = Path(skyharvest.__file__).resolve().parent


@dataclass(frozen=True)
class Edge:
    source: str
    target: str
    path: Path
    line: int
    module_level: bool

    def __str__(self) -> str:
        where = "module level" if self.module_level else "inside a function"
        return f"{self.source} -> {self.target}  ({self.path}:{self.line}, {where})"


def package_modules(root: Path, package: str) -> dict[str, Path]:
    """Every module of the package (the package itself included): dotted name -> source file.

    ``pkgutil.walk_packages`` semantics, one directory at a time with ``pkgutil.iter_modules``: walk_packages
    itself imports every subpackage to learn its ``__path__``, and this scan reads code, never runs it."""
    modules = {package: root / "__init__.py"}
    for info in pkgutil.iter_modules([str(root)]):
        name = f"{package}.{info.name}"
        if info.ispkg:
            modules.update(package_modules(root / info.name, name))
        else:
            modules[name] = root / f"{info.name}.py"
    return modules


def _resolve_from(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute module named by ``from <level dots><name> import ...`` inside ``module``."""
    if level == 0:
        return name or ""
    parts = module.split(".") if is_package else module.split(".")[:-1]
    if level - 1 > len(parts) - 1:
        raise ValueError(f"{module}: relative import beyond the top-level package")
    parts = parts[: len(parts) - (level - 1)]
    return ".".join(parts + ([name] if name else []))


class _Imports(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool):
        self.module, self.is_package = module, is_package
        self.found: list[tuple[str, int, bool]] = []  # (dotted target, line, at module level)
        self.depth = 0

    def _scoped(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _scoped

    def visit_Import(self, node: ast.Import):
        for alias in node.names:
            self.found.append((alias.name, node.lineno, self.depth == 0))

    def visit_ImportFrom(self, node: ast.ImportFrom):
        base = _resolve_from(self.module, self.is_package, node.level, node.module)
        for alias in node.names:
            if alias.name == "*":
                self.found.append((base, node.lineno, self.depth == 0))
            else:
                self.found.append((f"{base}.{alias.name}", node.lineno, self.depth == 0))


def import_edges(modules: dict[str, Path], package: str) -> list[Edge]:
    """The imports of each module of ``modules`` that name a module of ``modules`` (class bodies count as
    module level: they run at import time; functions and lambdas do not)."""
    edges = []
    for name, path in sorted(modules.items()):
        visitor = _Imports(name, path.name == "__init__.py")
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        for target, line, module_level in visitor.found:
            if target != package and not target.startswith(package + "."):
                continue
            if target not in modules:
                # ``from P import n`` with n a name defined in P, or ``import P.x.y`` of a non-module: the
                # longest prefix that is a module.
                parts = target.split(".")
                while parts and ".".join(parts) not in modules:
                    parts.pop()
                if not parts:
                    continue
                target = ".".join(parts)
            edge = Edge(name, target, path, line, module_level)
            if target != name and edge not in edges:  # `from .m import a, b`: one edge
                edges.append(edge)
    return edges


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle per strongly connected component of more than one module (or a module importing itself),
    as a path ``[a, b, ..., a]``; the components by Tarjan's algorithm, iteratively."""
    nodes = sorted(set(graph) | {t for ts in graph.values() for t in ts})
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        n = stack.pop()
                        on_stack.discard(n)
                        comp.append(n)
                        if n == node:
                            break
                    if len(comp) > 1 or node in graph.get(node, ()):
                        components.append(sorted(comp))
    return [_cycle_in(graph, comp) for comp in sorted(components)]


def _cycle_in(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A shortest circle through the first module of a strongly connected component (breadth-first)."""
    members = set(comp)
    start = comp[0]
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph.get(node, ())):
                if child not in members:
                    continue
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [start] + path[::-1][1:] + [start] if node != start else [start, start]
                if child not in parent:
                    parent[child] = node
                    nxt.append(child)
        frontier = nxt
    raise AssertionError(f"not a circle: {comp}")  # pragma: no cover


def graph_of(edges: list[Edge], module_level_only: bool = False) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for e in edges:
        if e.module_level or not module_level_only:
            graph.setdefault(e.source, set()).add(e.target)
    return graph


def describe(cycle: list[str], edges: list[Edge], module_level_only: bool = False) -> str:
    """A circle, one import line per step."""
    lines = [" -> ".join(cycle)]
    for a, b in zip(cycle, cycle[1:]):
        for e in edges:
            if e.source == a and e.target == b and (e.module_level or not module_level_only):
                lines.append(f"    {e}")
    return "\n".join(lines)


def cycles_report(edges: list[Edge], module_level_only: bool) -> str:
    cycles = find_cycles(graph_of(edges, module_level_only))
    return "\n".join(describe(c, edges, module_level_only) for c in cycles)


# ---- the package ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_edges(package_modules(SRC, PACKAGE), PACKAGE)


def test_every_module_is_walked(edges):
    modules = package_modules(SRC, PACKAGE)
    on_disk = {p.resolve() for p in SRC.rglob("*.py") if "__pycache__" not in p.parts}
    assert {p.resolve() for p in modules.values()} == on_disk
    for name in ("skyharvest.experiments.sweep", "skyharvest.experiments.run", "skyharvest.experiments.backends",
                 "skyharvest.experiments.ray_backend", "skyharvest.cli", "skyharvest.agents.train"):
        assert name in modules
    # the scan sees both kinds of import in the package (a vacuous graph would have no circles either)
    assert any(e.module_level for e in edges) and any(not e.module_level for e in edges)
    assert any(e.source == "skyharvest.experiments.sweep" and e.target == "skyharvest.experiments.run"
               for e in edges)


def test_no_import_circle_at_module_level(edges):
    report = cycles_report(edges, module_level_only=True)
    assert not report, "import circles (module-level imports):\n" + report


def test_no_import_circle_counting_imports_inside_functions(edges):
    report = cycles_report(edges, module_level_only=False)
    assert not report, "import circles (imports inside functions included):\n" + report


# ---- the checker itself --------------------------------------------------------------------------------------
def test_cycle_finder_on_synthetic_graphs():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert find_cycles({"a": {"b"}, "b": {"a"}}) == [["a", "b", "a"]]
    assert find_cycles({"a": {"a"}}) == [["a", "a"]]
    assert find_cycles({"x": {"a"}, "a": {"b"}, "b": {"c", "d"}, "c": {"a"}, "d": set(), "e": {"f"},
                        "f": {"e"}}) == [["a", "b", "c", "a"], ["e", "f", "e"]]
    # the old sweep <-> ray_backend circle, as graph edges
    old = {"skyharvest.experiments.sweep": {"skyharvest.experiments.ray_backend", "skyharvest.errors"},
           "skyharvest.experiments.ray_backend": {"skyharvest.experiments.sweep", "skyharvest.errors"}}
    assert find_cycles(old) == [["skyharvest.experiments.ray_backend", "skyharvest.experiments.sweep",
                                 "skyharvest.experiments.ray_backend"]]


def _fake_package(root: Path, files: dict[str, str]) -> Path:
    pkg = root / "fakepkg"
    for rel, text in files.items():
        path = pkg / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return pkg


def test_the_old_sweep_ray_circle_is_found(tmp_path):
    """The layout before run.py / backends.py, read by the same scan: found, with its two import lines."""
    pkg = _fake_package(tmp_path, {
        "__init__.py": "",
        "errors.py": "class SkyharvestError(Exception): pass\n",
        "experiments/__init__.py": '"""doc"""\n',
        "experiments/sweep.py": ("from ..errors import SkyharvestError\n\n\n"
                                 "def sweep(backend):\n"
                                 "    if backend == 'ray':\n"
                                 "        from .ray_backend import run_ray\n"
                                 "        return run_ray()\n"),
        "experiments/ray_backend.py": "from ..errors import SkyharvestError\nfrom .sweep import RunSpec, run_one\n",
    })
    edges = import_edges(package_modules(pkg, "fakepkg"), "fakepkg")
    assert cycles_report(edges, module_level_only=True) == ""  # a lazy import hides it from module level...
    report = cycles_report(edges, module_level_only=False)  # ...but not from the full graph
    assert report.splitlines()[0] == ("fakepkg.experiments.ray_backend -> fakepkg.experiments.sweep -> "
                                      "fakepkg.experiments.ray_backend")
    assert "ray_backend.py:2, module level" in report and "sweep.py:6, inside a function" in report


def test_import_forms_are_resolved(tmp_path):
    pkg = _fake_package(tmp_path, {
        "__init__.py": "from . import a\n",  # a package re-exporting a submodule: an edge from the package
        "a.py": "import fakepkg.b\nimport os, fakepkg.sub.c as c\n",
        "b.py": "from fakepkg.sub import c, NAME\nfrom .sub.c import *\n",
        "sub/__init__.py": "NAME = 1\nfrom .. import b\n",  # relative from a package __init__
        "sub/c.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..a import x\n"
                     "class K:\n    from . import NAME\n\n    def f(self):\n        from ..b import thing\n"),
    })
    modules = package_modules(pkg, "fakepkg")
    assert set(modules) == {"fakepkg", "fakepkg.a", "fakepkg.b", "fakepkg.sub", "fakepkg.sub.c"}
    got = {(e.source, e.target, e.line, e.module_level) for e in import_edges(modules, "fakepkg")
           if "fakepkg" in e.source}
    assert ("fakepkg", "fakepkg.a", 1, True) in got
    assert ("fakepkg.a", "fakepkg.b", 1, True) in got and ("fakepkg.a", "fakepkg.sub.c", 2, True) in got
    assert ("fakepkg.b", "fakepkg.sub.c", 1, True) in got and ("fakepkg.b", "fakepkg.sub", 1, True) in got
    assert ("fakepkg.b", "fakepkg.sub.c", 2, True) in got
    assert ("fakepkg.sub", "fakepkg.b", 2, True) in got
    assert ("fakepkg.sub.c", "fakepkg.a", 3, True) in got  # TYPE_CHECKING counts
    assert ("fakepkg.sub.c", "fakepkg.sub", 5, True) in got  # a class body runs at import time
    assert ("fakepkg.sub.c", "fakepkg.b", 8, False) in got  # a method's import: inside a function
    # a relative import beyond the top-level package is not valid Python; the scan refuses it
    with pytest.raises(ValueError, match="beyond the top-level package"):
        _resolve_from("fakepkg.sub.c", False, 3, "fakepkg")


def test_no_module_over_400_lines():
    # small modules with one job each: a module that grows past this is split by concept
    long = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py")
            if "__pycache__" not in p.parts and (n := len(p.read_text().splitlines())) > 400}
    assert long == {}
