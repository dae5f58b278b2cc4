"""The package's shape holds: modules stay small, `policy/`'s top level stays a handful of
modules, and no two subpackages import each other at module level (an import inside a
function, or under `TYPE_CHECKING`, does not count: it is how a layer reaches up lazily)."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dexdash"
MAX_MODULE_LINES = 450
MAX_POLICY_TOP_MODULES = 8


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _unit(module: str) -> str:
    """The layer a module belongs to: its subpackage (`dexdash.rollout`), or the top-level
    module itself (`dexdash.spec`)."""
    parts = module.split(".")
    return ".".join(parts[:2])


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _module_level_imports(path: Path) -> set[str]:
    """The dexdash modules `path` imports when it is imported (not in functions or classes'
    methods, not under TYPE_CHECKING)."""
    name = _module_name(path)
    is_package = path.name == "__init__.py"
    found: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names if a.name.startswith("dexdash"))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")
                    base = base if is_package else base[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    target = ".".join([*base, node.module] if node.module else base)
                else:
                    target = node.module or ""
                if target.startswith("dexdash"):
                    found.add(target)
            elif isinstance(node, ast.If) and not _is_type_checking(node):
                visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
                for handler in node.handlers:
                    visit(handler.body)
                visit(node.orelse)
                visit(node.finalbody)
            elif isinstance(node, ast.With):
                visit(node.body)

    visit(ast.parse(path.read_text()).body)
    return found


def _layer_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for path in _modules():
        source = _module_name(path)
        if source == "dexdash":  # the facade re-exports lazily; every layer is below it
            continue
        for target in _module_level_imports(path):
            a, b = _unit(source), _unit(target)
            if a != b and b != "dexdash":
                graph[a].add(b)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one layer (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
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
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return components


def _paths_between(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """Which modules make each edge of a cycle, so the failure says where to look."""
    members = set(component)
    edges = []
    for path in _modules():
        source = _module_name(path)
        if _unit(source) not in members:
            continue
        for target in sorted(_module_level_imports(path)):
            if _unit(target) in members and _unit(target) != _unit(source):
                edges.append(f"{source} -> {target}")
    return edges


def test_no_module_is_longer_than_the_bound():
    long = {
        str(p.relative_to(PACKAGE.parent)): n
        for p in _modules()
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_the_policy_package_has_a_handful_of_top_level_modules():
    top = sorted(p.name for p in (PACKAGE / "policy").glob("*.py"))
    assert len(top) <= MAX_POLICY_TOP_MODULES, top


def test_no_two_layers_import_each_other_at_module_level():
    graph = _layer_graph()
    cycles = _cycles(graph)
    assert not cycles, {" / ".join(c): _paths_between(graph, c) for c in cycles}


def test_the_cycle_check_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
