"""The package layout's rules (docs/design.md §1, §11): who may import whom, and no import cycles.

Imports are read from the source (every ``import`` statement, the lazy ones inside functions too), so a
cycle or a forbidden dependency fails here even when no test happens to execute that import.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("quav_sitl", "firmware_bridge", "predictor_service")
# quav_sitl's command dispatcher starts each subcommand's package lazily (docs/design.md §1); so does
# `quav paper` (quav_sitl.tools.paper), by name through importlib, which this graph does not see: it runs
# firmware_bridge's step and then predictor_service's and hands the flight between them as a file
DISPATCHER = "quav_sitl.tools.cli"


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = path
    return mods


def _owner(name: str, mods: dict[str, Path]) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                owner = _owner(target, mods)
                if owner is not None and owner != name:
                    deps.add(owner)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
    return found


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    assert cycles(import_graph()) == []


def test_each_package_imports_only_what_the_design_allows() -> None:
    allowed = {
        "quav_sitl": {"quav_sitl"},
        "firmware_bridge": {"firmware_bridge", "quav_sitl"},
        "predictor_service": {"predictor_service", "quav_sitl"},
    }
    wrong = []
    for module, deps in import_graph().items():
        if module == DISPATCHER:
            continue
        package = module.partition(".")[0]
        wrong += [
            f"{module} -> {dep}" for dep in sorted(deps) if dep.partition(".")[0] not in allowed[package]
        ]
    assert wrong == []


def test_the_lockstep_link_is_found_by_name() -> None:
    for folder in ("quav_sitl/lockstep", "firmware_bridge/lockstep"):
        assert (ROOT / folder / "__init__.py").is_file(), folder
    assert "HIL_ACTUATOR_CONTROLS" in (ROOT / "quav_sitl/lockstep/README.md").read_text()
