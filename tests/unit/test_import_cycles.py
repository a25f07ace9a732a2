"""No import cycles among the project's modules, counting every import (inside functions
too): the layers contract in pyproject.toml orders the packages, this scan the modules."""

from __future__ import annotations

import grimp


def import_cycles(edges: dict[str, list[str]]) -> list[list[str]]:
    """The cycles of a module graph (Tarjan's strongly connected components of more than one
    module, or a module that imports itself), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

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
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                found.append(sorted(comp))

    for m in sorted(edges):
        if m not in index:
            visit(m)
    return found


def test_the_scan_finds_a_cycle_through_three_modules_and_not_a_chain():
    assert import_cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert import_cycles({"a": ["b"], "b": ["c"], "c": []}) == []


def test_the_project_has_no_import_cycle():
    graph = grimp.build_graph("daemon", "drivers", "sim", include_external_packages=False, cache_dir=None)
    edges = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    assert len(edges) > 100  # the whole project was read
    assert import_cycles(edges) == []
