"""The package's layers: imports only point down, and no modules import each other in a circle.

Layer order, lowest first (DEVELOPERS.md, "Layers"):
    core < rl < graph < bag < training < nodes < commands < cli
- core: the model in plain Python; rl: the learning algorithms (tensors only); graph: the ROS 2
  graph's nodes, topics, state machines and launch plan; bag: MCAP I/O; training: training over the
  graph's topics (it bags its transitions, so it sits above bag); nodes: one module per executable;
  commands and cli: the `v2g` command.
- The package root (v2g_ros/__init__.py: the version) is below every layer.
A module may import its own layer and the layers below. Every import counts, also one inside a
function or under TYPE_CHECKING: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "v2g_ros"
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE
LAYERS = ("core", "rl", "graph", "bag", "training", "nodes", "commands", "cli")
ORDER_TEXT = " < ".join(LAYERS)


@dataclass(frozen=True)
class Import:
    source: str  # importing module, e.g. v2g_ros.graph.agent_node
    target: str  # imported module (the package itself when the name is not a submodule)
    path: str  # file of the importing module, relative to the repository
    line: int


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    """Index into LAYERS; -1 for the package root. KeyError-like failure for an unplaced package."""
    parts = module.split(".")
    if len(parts) == 1:
        return -1
    if parts[1] not in LAYERS:
        raise AssertionError(f"{module}: package {parts[1]!r} has no place in the layer order {ORDER_TEXT}; "
                             "add it to LAYERS here and to DEVELOPERS.md")
    return LAYERS.index(parts[1])


def imports_of(sources: dict[str, tuple[str, str, bool]]) -> list[Import]:
    """Every import of a package module by a package module.

    sources: module name -> (file path for messages, source text, whether it is a package __init__).
    """
    modules = set(sources)
    found = []
    for module, (path, text, is_package) in sources.items():
        for node in ast.walk(ast.parse(text, filename=path)):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the module's own package upwards
                    package = module.split(".") if is_package else module.split(".")[:-1]
                    base = ".".join(package[:len(package) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                # `from a.b import c`: the module a.b.c when it exists, else a name of a.b
                names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
            else:
                continue
            for name in names:
                if name == PACKAGE or name.startswith(PACKAGE + "."):
                    while name not in modules and "." in name:  # `import a.b.c` of a name: its module
                        name = name.rsplit(".", 1)[0]
                    if name != module:
                        found.append(Import(module, name, path, node.lineno))
    return found


def upward_imports(found: list[Import]) -> list[str]:
    problems = []
    for imp in found:
        source_layer, target_layer = layer_of(imp.source), layer_of(imp.target)
        if target_layer > source_layer:
            problems.append(f"{imp.path}:{imp.line}: {imp.source} ({LAYERS[source_layer]}) imports {imp.target} "
                            f"({LAYERS[target_layer]}): imports only point down ({ORDER_TEXT})")
    return problems


def import_cycles(found: list[Import]) -> list[str]:
    """One message per circle of modules (a strongly connected component of the import graph)."""
    edges: dict[str, list[Import]] = {}
    for imp in found:
        edges.setdefault(imp.source, []).append(imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(module: str) -> None:  # Tarjan's algorithm
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for imp in edges.get(module, ()):
            if imp.target not in index:
                visit(imp.target)
                low[module] = min(low[module], low[imp.target])
            elif imp.target in on_stack:
                low[module] = min(low[module], index[imp.target])
        if low[module] == index[module]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == module:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for module in sorted(edges):
        if module not in index:
            visit(module)
    problems = []
    for component in components:
        members = set(component)
        lines = [f"{imp.path}:{imp.line}: {imp.source} imports {imp.target}"
                 for imp in found if imp.source in members and imp.target in members]
        problems.append(f"circular imports between {', '.join(component)}: " + "; ".join(lines))
    return problems


def package_sources() -> dict[str, tuple[str, str, bool]]:
    repo = PACKAGE_DIR.parent
    return {module_name(path, PACKAGE_DIR): (str(path.relative_to(repo)), path.read_text(), path.name == "__init__.py")
            for path in sorted(PACKAGE_DIR.rglob("*.py"))}


def test_no_module_imports_a_layer_above_its_own():
    problems = upward_imports(imports_of(package_sources()))
    assert not problems, "\n".join(problems)


def test_no_modules_import_each_other_in_a_circle():
    problems = import_cycles(imports_of(package_sources()))
    assert not problems, "\n".join(problems)


FAKE = {
    "v2g_ros": ("v2g_ros/__init__.py", "", True),
    "v2g_ros.core": ("v2g_ros/core/__init__.py", "", True),
    "v2g_ros.core.a": ("v2g_ros/core/a.py", "def f():\n    from v2g_ros.core import b\n", False),
    "v2g_ros.core.b": ("v2g_ros/core/b.py", "import numpy\nfrom . import a\n", False),
    "v2g_ros.graph": ("v2g_ros/graph/__init__.py", "", True),
    "v2g_ros.graph.n": ("v2g_ros/graph/n.py", "from v2g_ros.core.a import f\n", False),
    "v2g_ros.rl": ("v2g_ros/rl/__init__.py", "", True),
    "v2g_ros.rl.x": ("v2g_ros/rl/x.py", "import os\n\n\ndef g():\n    import v2g_ros.graph.n\n", False),
}


def test_the_checks_name_file_line_and_rule_of_a_bad_import():
    found = imports_of(FAKE)
    assert upward_imports(found) == [
        "v2g_ros/rl/x.py:5: v2g_ros.rl.x (rl) imports v2g_ros.graph.n (graph): imports only point down "
        f"({ORDER_TEXT})"]
    assert import_cycles(found) == [
        "circular imports between v2g_ros.core.a, v2g_ros.core.b: v2g_ros/core/a.py:2: v2g_ros.core.a imports "
        "v2g_ros.core.b; v2g_ros/core/b.py:2: v2g_ros.core.b imports v2g_ros.core.a"]


def test_a_package_outside_the_layer_order_is_reported():
    try:
        layer_of("v2g_ros.tools.x")
    except AssertionError as error:
        assert "'tools' has no place in the layer order" in str(error)
    else:
        raise AssertionError("an unplaced package passed")
