"""The layout's rules, checked over glovelabel/ and hpe_train/ (docs/architecture.md):

- no import circles between modules, counting imports inside functions too;
- no function over 80 lines (a nested function counts in its parent) unless the line right
  above its ``def`` (or first decorator) is a comment ``# long: <why>``;
- ``hpe_train.infer`` (runtime), ``hpe_train.fit`` and ``hpe_train.checkpoint`` import no
  training code.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("glovelabel", "hpe_train")
MAX_LINES = 80
TRAINING = ("hpe_train.engine", "hpe_train.seg.train", "hpe_train.pose.train", "hpe_train.pose.loo")


def _modules() -> dict[str, Path]:
    out = {}
    for root in ROOTS:
        for p in sorted((REPO / root).rglob("*.py")):
            parts = list(p.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def _imported(module: str, path: Path, node: ast.AST, mods: dict[str, Path]) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:
        pkg = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        pkg = pkg[:len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([base] if base else []))
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (anywhere in its body)."""
    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text())):
            for name in _imported(m, p, node, mods):
                r = resolve(name)
                if r and r != m:
                    graph[m].add(r)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm: the groups of modules that import each other (size > 1)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert strongly_connected(import_graph(_modules())) == []


def test_the_circle_finder_finds_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert strongly_connected(graph) == [["a", "b", "c"]]


def test_no_long_functions():
    long = []
    for p in _modules().values():
        lines = p.read_text().splitlines()
        for n in ast.walk(ast.parse(p.read_text())):
            if not isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            first = min([n.lineno] + [d.lineno for d in n.decorator_list])
            above = lines[first - 2].strip() if first >= 2 else ""
            if n.end_lineno - n.lineno + 1 > MAX_LINES and not above.startswith("# long:"):
                long.append(f"{p.relative_to(REPO)}:{n.lineno} {n.name}")
    assert long == []


@pytest.mark.parametrize("package", ["hpe_train.infer", "hpe_train.fit", "hpe_train.checkpoint"])
def test_runtime_packages_import_no_training_code(package):
    mods = _modules()
    graph = import_graph(mods)
    inside = [m for m in mods if m == package or m.startswith(package + ".")]
    if not inside:
        pytest.skip(f"{package} does not exist yet")
    seen, todo = set(), list(inside)
    while todo:  # everything the package reaches, directly or not
        m = todo.pop()
        for d in graph[m] - seen:
            seen.add(d)
            todo.append(d)
    assert sorted(seen & set(TRAINING)) == []
