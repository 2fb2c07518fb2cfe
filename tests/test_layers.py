"""No import circles between any two collide modules (issue 12, item 4).

lint-imports (the [tool.importlinter] contracts in pyproject.toml) holds the layers between the
top-level modules; a circle inside one layer or one package (io.fastpath <-> io.mcap_reader)
slips through a layers contract, so this test looks at every module. Module-level,
function-local and TYPE_CHECKING imports count alike (grimp reads them all from the source).
"""

from __future__ import annotations

from collections.abc import Mapping, Set

import pytest

grimp = pytest.importorskip("grimp", reason="grimp comes with import-linter: pip install '.[dev]'")


def circles(edges: Mapping[str, Set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def test_circles_finds_a_hidden_circle_and_only_it():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert circles(edges) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles_between_collide_modules():
    graph = grimp.build_graph("collide", cache_dir=None)
    modules = {m for m in graph.modules if m.startswith("collide")}
    assert len(modules) > 40, "the graph should hold every collide module"
    edges = {m: {i for i in graph.find_modules_directly_imported_by(m) if i in modules} for m in modules}
    found = circles(edges)
    assert found == [], "import circles (break them with a module both sides import): " + "; ".join(
        " <-> ".join(g) for g in found
    )


def test_only_the_cli_imports_rich_and_typer():
    """Every module, new ones too (lint-imports' forbidden contract lists its modules by name)."""
    graph = grimp.build_graph("collide", include_external_packages=True, cache_dir=None)
    core = sorted(m for m in graph.modules if m.startswith("collide") and not m.startswith("collide.cli"))
    assert len(core) > 30
    wrong = [
        (m, i)
        for m in core
        for i in sorted(graph.find_modules_directly_imported_by(m))
        if i.split(".")[0] in ("rich", "typer")
    ]
    assert wrong == [], f"outside collide.cli (the core returns data; collide.cli.render draws it): {wrong}"
