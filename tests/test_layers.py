"""The packages' layers, read from the sources (ast; nothing is imported or run).

``fjm_gym`` (the plant, FJM-v0, its vector env) is the bottom layer: it must not import the
controllers (``fjm_agents``, the repository's ``agents/`` folder). The sub-packages of
``fjm_agents`` are layers in the order of :data:`AGENT_LAYERS`: a module imports only from its own
layer and those before it, and none imports the package root (the public names users import).
And no module may take part in an import cycle. Imports inside functions count as much as those at the top of a module: deferring
an import hides a cycle from the interpreter's start-up, not from the design.

The edges are the imports written in the sources: ``import a.b`` and ``from a.b import c`` give
``a.b`` (and ``a.b.c`` when that is a module); the implicit import of a parent package that
Python performs first is not an edge (every module of a package would otherwise depend on its
``__init__``, and an ``__init__`` that re-exports its modules would be in a cycle with each).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"fjm_gym": "fjm_gym", "agents": "fjm_agents"}  # folder -> installed package name
#: The sub-packages of fjm_agents, lowest first.
AGENT_LAYERS = ("common", "blocks", "controllers", "runners", "residual", "commands")


def _modules() -> dict[str, Path]:
    modules = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = [package, *path.relative_to(ROOT / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


MODULES = _modules()


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(name: str, path: Path) -> set[str]:
    """The project modules ``name`` imports anywhere in its source (top level and in functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = _package_of(name, path).split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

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
            if len(component) > 1 or v in graph[v]:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_sources_are_found():
    # The walk must see both packages, or the tests below would pass on nothing.
    assert {"fjm_gym.env", "fjm_gym.step_kernel", "fjm_agents.controllers.policy", "fjm_agents.controllers.rbcfc",
            "fjm_agents.runners.closed_loop"} <= set(MODULES)
    assert "fjm_agents.controllers.registry" in GRAPH["fjm_agents.runners.closed_loop_step"]
    assert "fjm_gym.step_kernel" in GRAPH["fjm_gym.env"]


def test_the_env_package_does_not_import_the_controllers():
    upward = {name: sorted(m for m in deps if m.startswith("fjm_agents"))
              for name, deps in GRAPH.items() if name.startswith("fjm_gym")}
    assert {name: deps for name, deps in upward.items() if deps} == {}


def _layer(name: str) -> int | None:
    parts = name.split(".")
    return AGENT_LAYERS.index(parts[1]) if len(parts) > 1 else None


def test_every_agents_module_sits_in_a_layer():
    # a new folder or a module at the root is a layer nobody ordered: name it in AGENT_LAYERS
    loose = [name for name in MODULES if name.startswith("fjm_agents.") and name.split(".")[1] not in AGENT_LAYERS]
    assert loose == []


def test_the_agents_layers_import_downward_only():
    upward = {}
    for name, deps in GRAPH.items():
        if not name.startswith("fjm_agents."):
            continue
        bad = sorted(m for m in deps if m.startswith("fjm_agents") and (_layer(m) is None or _layer(m) > _layer(name)))
        if bad:
            upward[name] = bad
    assert upward == {}


def test_the_layer_check_sees_an_upward_import(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("from fjm_agents.residual.residual_env import FJMResidualEnv\n")
    deps = _imports("fjm_agents.controllers.rbcfc", source)
    assert "fjm_agents.residual.residual_env" in deps
    assert _layer("fjm_agents.residual.residual_env") > _layer("fjm_agents.controllers.rbcfc")


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize("graph, expected", [
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": set()}, []),
    ({"a": {"a"}}, [["a"]]),
])
def test_the_cycle_finder_finds_cycles(graph, expected):
    assert _cycles(graph) == expected


def test_a_function_level_import_counts(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from fjm_agents.controllers import policy\n    import fjm_gym.env\n")
    assert _imports("fjm_gym.step_kernel", source) == {"fjm_agents.controllers", "fjm_agents.controllers.policy", "fjm_gym.env"}
