"""The layers of growlib: every import of one growlib module by another, those inside functions too, read from the
sources (nothing imported), forms no cycle; and the layers the house is built on hold (shipping above reading)."""

from __future__ import annotations

import ast
from pathlib import Path

import growlib

PACKAGE = Path(growlib.__file__).parent
MODULES = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}


def imports_of(source: str, modules: set[str] = MODULES) -> set[str]:
    """The growlib modules (of `modules`) a module's `source` imports anywhere in it (top level, functions, guarded
    blocks)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[1] for a in node.names if a.name.startswith("growlib.")}
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            if node.module == "growlib":
                out |= {a.name for a in node.names if a.name in modules}
            elif node.module.startswith("growlib."):
                out.add(node.module.split(".")[1])
    return out


def graph() -> dict[str, set[str]]:
    return {m: imports_of((PACKAGE / f"{m}.py").read_text()) - {m} for m in MODULES}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `g` as its path (first node repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(g.get(m, ())):
            if state.get(n) == 1:
                return [*path[path.index(n):], n]
            if n not in state and (found := visit(n)) is not None:
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (found := visit(m)) is not None:
            return found
    return None


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import():
    a = "from growlib import b\n"
    b = "def f():\n    from growlib.c import x\n    return x\n"
    c = "import growlib.a\n"
    assert imports_of(b) == {"c"}
    g = {name: imports_of(src, {"a", "b", "c"}) for name, src in [("a", a), ("b", b), ("c", c)]}
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_growlib_has_no_import_cycle():
    assert find_cycle(graph()) is None, " -> ".join(find_cycle(graph()) or [])


def test_shipping_sits_above_reading():
    g = graph()
    assert "ship" in g["replicate"]  # a replication run is shipped the moment it finishes
    assert "ship" not in g["archive"] and "replicate" not in g["archive"]
    assert not {"ship", "replicate", "runner", "hpo"} & g["results"]  # the analysis reads, it never trains
