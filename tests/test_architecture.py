"""The layer rules of docs/architecture.md, checked on the source (AST) of epimech/ and geometry/.

Imports only go down: physics <- scene <- discretisation <- run <- (analysis, experiments, gallery,
commands, cli); the vertex model and the stability analysis use physics only; geometry uses epimech.errors
only. Module-level and function-level imports count alike.
"""

from __future__ import annotations

import ast
import functools
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("epimech", "geometry")
MAX_TOP_LEVEL_MODULES = 12
MAX_FUNCTION_LINES = 80


@dataclass(frozen=True)
class Import:
    """One imported name (``a.b`` for ``import a.b``, ``a.b.c`` for ``from a.b import c``) and where."""

    target: str
    line: int


def _module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


@functools.cache
def _files() -> dict[str, Path]:
    return {_module_name(f): f for p in PACKAGES for f in sorted((ROOT / p).rglob("*.py"))}


@functools.cache
def _tree(module: str) -> ast.Module:
    return ast.parse(_files()[module].read_text(), filename=str(_files()[module]))


def _package(module: str) -> str:
    return module if _files()[module].name == "__init__.py" else module.rpartition(".")[0]


def _from_base(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    parts = _package(module).split(".")
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@functools.cache
def imports(module: str) -> tuple[Import, ...]:
    """Everything ``module`` imports, anywhere in its body (relative imports resolved)."""
    out = []
    for node in ast.walk(_tree(module)):
        if isinstance(node, ast.Import):
            out += [Import(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _from_base(module, node)
            out += [Import(base, node.lineno)] + [Import(f"{base}.{a.name}", node.lineno) for a in node.names]
    return tuple(out)


def _attribute_uses(module: str, prefix: str) -> list[Import]:
    """``dolfinx.fem...``-style attribute chains (a plain ``import dolfinx`` then ``dolfinx.fem.X``)."""
    head, _, attr = prefix.partition(".")
    return [
        Import(prefix, node.lineno)
        for node in ast.walk(_tree(module))
        if isinstance(node, ast.Attribute)
        and node.attr == attr
        and isinstance(node.value, ast.Name)
        and node.value.id == head
    ]


def _is_under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _project_module(name: str) -> str | None:
    """The project module that importing ``name`` loads (the longest existing prefix), or None."""
    while name and name not in _files():
        name = name.rpartition(".")[0]
    return name or None


def _layer(prefix: str) -> list[str]:
    return [m for m in _files() if _is_under(m, prefix)]


def violations(modules: list[str], forbidden: tuple[str, ...], attributes: tuple[str, ...] = ()) -> list[str]:
    """``module:line -> name`` for every import of (or attribute use of) a forbidden name."""
    found = []
    for m in modules:
        uses = list(imports(m)) + [u for a in attributes for u in _attribute_uses(m, a)]
        found += [f"{m}:{u.line} -> {u.target}" for u in uses if any(_is_under(u.target, f) for f in forbidden)]
    return sorted(set(found))


def project_violations(layer: str, allowed: tuple[str, ...], modules: list[str] | None = None) -> list[str]:
    """Imports, by the modules of ``layer`` (or ``modules`` of it), of project modules outside the layer
    and ``allowed`` (the package ``epimech`` and its DOLFINx bootstrap ``epimech._dolfinx`` always are)."""
    always = ("epimech", "epimech._dolfinx", layer, *allowed)
    found = []
    for m in _layer(layer) if modules is None else modules:
        for u in imports(m):
            target = _project_module(u.target)
            if target is not None and not (target == "epimech" or any(_is_under(target, a) for a in always[1:])):
                found.append(f"{m}:{u.line} -> {target}")
    return sorted(set(found))


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (not its own parent packages, which Python loads anyway)."""
    graph: dict[str, set[str]] = {m: set() for m in _files()}
    for m in _files():
        for u in imports(m):
            t = _project_module(u.target)
            if t is not None and t != m and not _is_under(m, t):
                graph[m].add(t)
    return graph


def strongly_connected_components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm; the components with more than one module (the import cycles)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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
                cycles.append(sorted(component))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph)))
    try:
        for v in sorted(graph):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return cycles


# --- the checker itself ------------------------------------------------------------------------------


def test_tarjan_finds_a_cycle_and_only_cycles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    assert strongly_connected_components(graph) == [["a", "b", "c"]]


def test_imports_see_function_level_and_relative_imports():
    """Resolved the way Python does it, on this project's files (the checker must see what it checks)."""
    assert any(i.target == "epimech.errors.EpimechError" for i in imports("geometry.domain"))
    tree_has_local = any(
        isinstance(n, ast.FunctionDef) and any(isinstance(s, ast.ImportFrom | ast.Import) for s in ast.walk(n))
        for m in _files()
        for n in ast.walk(_tree(m))
    )
    assert tree_has_local  # there are function-level imports to check


# --- the rules ---------------------------------------------------------------------------------------


def test_physics_imports_no_mesh_no_fem_and_nothing_above_it():
    found = violations(
        _layer("epimech.physics"),
        ("dolfinx.mesh", "dolfinx.fem", "geometry", "epimech.scene", "epimech.discretisation", "epimech.run"),
        attributes=("dolfinx.mesh", "dolfinx.fem"),
    )
    assert found == []


def test_scene_layer_imports_no_dolfinx_and_nothing_from_the_layers_above():
    found = violations(_layer("epimech.scene"), ("dolfinx", "epimech.discretisation", "epimech.run"))
    assert found == []


def test_discretisation_imports_nothing_from_the_layers_above():
    above = (
        "epimech.run",
        "epimech.analysis",
        "epimech.experiments",
        "epimech.gallery",
        "epimech.commands",
        "epimech.cli",
    )
    assert violations(_layer("epimech.discretisation"), above) == []


def test_run_layer_imports_no_top_layer():
    top = ("epimech.analysis", "epimech.experiments", "epimech.gallery", "epimech.commands", "epimech.cli")
    assert violations(_layer("epimech.run"), top) == []


def test_experiments_use_the_layers_below_only():
    """experiments (label images, fits) is a top layer: physics, scene, discretisation, run; no CLI."""
    below = ("epimech.physics", "epimech.scene", "epimech.discretisation", "epimech.run", "epimech.errors")
    assert project_violations("epimech.experiments", below) == []


def test_only_the_cli_imports_the_commands():
    users = [m for m in _files() if not (_is_under(m, "epimech.commands") or m == "epimech.cli")]
    assert violations(users, ("epimech.commands", "epimech.cli")) == []


#: What the vertex model and the stability analysis may use: the physics and its compiled pointwise evaluation.
PHYSICS_AND_POINTWISE = ("epimech.physics", "epimech.discretisation.pointwise", "epimech.errors", "epimech.console")


def test_vertex_model_uses_physics_only():
    assert project_violations("epimech.vertex", PHYSICS_AND_POINTWISE) == []


def test_stability_analysis_uses_physics_only():
    modules = ["epimech.analysis.stability"]
    assert project_violations("epimech.analysis", PHYSICS_AND_POINTWISE, modules) == []


def test_physics_is_ufl_only():
    """The physics layer compiles nothing: no cffi, no FFCx JIT (the pointwise evaluator is in discretisation)."""
    assert violations(_layer("epimech.physics"), ("cffi", "dolfinx.jit", "ffcx")) == []


def test_no_folder_holds_more_than_twelve_modules():
    for root in ("epimech", "geometry"):
        for d in [ROOT / root, *(p for p in (ROOT / root).rglob("*") if p.is_dir() and p.name != "__pycache__")]:
            modules = [p.name for p in d.glob("*.py") if p.name != "__init__.py"]
            assert len(modules) <= MAX_TOP_LEVEL_MODULES, (d, modules)


def test_geometry_uses_epimech_errors_only():
    assert project_violations("geometry", ("epimech.errors",)) == []


def test_no_import_cycles():
    assert strongly_connected_components(import_graph()) == []


def test_no_print_in_the_package():
    """The library logs (``logging``) and the commands write their results through
    :func:`epimech.console.emit`: no call of the built-in ``print`` anywhere in epimech/."""
    found = [
        f"{m}:{n.lineno}"
        for m in _files()
        if _is_under(m, "epimech")
        for n in ast.walk(_tree(m))
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"
    ]
    assert found == []


def test_at_most_twelve_modules_directly_in_epimech():
    top = sorted(p.name for p in (ROOT / "epimech").glob("*.py") if p.name != "__init__.py")
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


def long_functions(modules: list[str]) -> list[str]:
    found = []
    for m in modules:
        for n in ast.walk(_tree(m)):
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.end_lineno is not None:
                length = n.end_lineno - n.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    found.append(f"{m}:{n.lineno} {n.name} ({length} lines)")
    return found


OWN_LAYERS = (
    "geometry",
    "epimech.vertex",
    "epimech.analysis",
    "epimech.experiments",
    "epimech.plotting",
    "epimech.discretisation.pointwise",
)


def test_no_function_longer_than_80_lines_in_the_settled_modules():
    assert long_functions([m for m in _files() if any(_is_under(m, p) for p in OWN_LAYERS)]) == []


def test_no_function_longer_than_80_lines():
    assert long_functions(list(_files())) == []
