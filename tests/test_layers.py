"""The package's layers run one way: no import circle among its top-level units, none upward.

A *unit* is ``sketch2minsurf.X`` where ``X`` is a top-level module or subpackage. Every import
of every module is read with :mod:`ast`, function-local ones included (a lazy import is still a
dependency: it fails, or drags a heavy library in, the moment its function runs), and becomes an
edge between the importing module's unit and the imported one. The graph must have no cycle, and
no module of the package may import the pipeline's layers above it (``tasks``, ``flows``) or
the repository's test and benchmark code.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import sketch2minsurf

PACKAGE = Path(sketch2minsurf.__file__).resolve().parent
#: What sits above the package: the DVC stages, the Prefect flows, tests and benchmarks.
ABOVE = ("tasks", "flows", "tests", "benchmarks")


def units(root: Path = PACKAGE) -> set[str]:
    return {p.stem for p in root.glob("*.py") if p.stem != "__init__"} | {
        p.name for p in root.iterdir() if p.is_dir() and (p / "__init__.py").is_file()
    }


def _module_name(path: Path, root: Path) -> list[str]:
    parts = [root.name, *path.relative_to(root).with_suffix("").parts]
    return parts[:-1] if parts[-1] == "__init__" else parts


def imported_modules(path: Path, root: Path = PACKAGE) -> list[tuple[str, int]]:
    """``(dotted module name, line)`` of every import in ``path``, relative ones resolved."""
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name[:-1]
    out: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                if not base:
                    raise AssertionError(f"{path}:{node.lineno}: relative import above the package")
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, node.lineno))
            # `from pkg import sub` imports the submodule `pkg.sub` when there is one
            out += [(f"{mod}.{a.name}", node.lineno) for a in node.names if a.name != "*"]
    return out


def import_graph(root: Path = PACKAGE) -> tuple[dict[str, dict[str, str]], list[str]]:
    """``(graph, upward)``: ``graph[a][b]`` is one ``file:line`` where unit ``a`` imports unit ``b``;
    ``upward`` lists every import of a layer above the package, as ``file:line -> module``."""
    known = units(root)
    graph: dict[str, dict[str, str]] = {u: {} for u in known}
    upward: list[str] = []
    for path in sorted(root.rglob("*.py")):
        src = _module_name(path, root)
        if len(src) < 2:
            continue  # the package's own __init__ belongs to no unit
        where = path.relative_to(root.parent)
        for mod, line in imported_modules(path, root):
            parts = mod.split(".")
            if parts[0] in ABOVE:
                upward.append(f"{where}:{line} -> {mod}")
            elif parts[0] == root.name and len(parts) > 1 and parts[1] in known and parts[1] != src[1]:
                graph[src[1]].setdefault(parts[1], f"{where}:{line}")
    return graph, upward


def find_cycle(graph: dict[str, dict[str, str]] | dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or ``None`` (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1 on the current path, 2 finished
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def _explain(graph: dict[str, dict[str, str]], cycle: list[str]) -> str:
    return "; ".join(f"{a} -> {b} ({graph[a][b]})" for a, b in zip(cycle, cycle[1:]))


def test_the_package_has_no_import_cycle():
    graph, _ = import_graph()
    assert {"models", "training", "evaluation", "settings"} <= set(graph)
    # the layers the import test exists for: models below training below evaluation
    assert "models" in graph["training"] and "training" in graph["evaluation"]
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle {' -> '.join(cycle)}: {_explain(graph, cycle)}"


def test_the_package_imports_nothing_above_it():
    _, upward = import_graph()
    assert not upward, "the package imports the pipeline or tests above it: " + "; ".join(upward)


def test_find_cycle_finds_a_cycle_and_passes_a_dag():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b", "d"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"x": {"x"}}) == ["x", "x"]
    # a diamond is no cycle
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "sketch2minsurf"
    for rel, text in {"__init__.py": "", **files}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_the_graph_sees_function_local_relative_and_upward_imports(tmp_path):
    root = _package(tmp_path, {
        "models/__init__.py": "",
        "models/pretrain.py": "def f():\n    from ..training.data import X\n",
        "training/__init__.py": "",
        "training/run.py": "from sketch2minsurf.models import load\n",
        "training/data.py": "X = 1\n",
        "io.py": "def g():\n    import tasks._cli\n",
    })
    graph, upward = import_graph(root)
    assert set(graph["models"]) == {"training"} and set(graph["training"]) == {"models"}
    assert find_cycle(graph) in (["models", "training", "models"], ["training", "models", "training"])
    assert upward == ["sketch2minsurf/io.py:2 -> tasks._cli"]


@pytest.mark.parametrize("text", ["from . import io\n", "from sketch2minsurf import io\n", "import sketch2minsurf.io\n"])
def test_every_spelling_of_an_import_is_an_edge(tmp_path, text):
    root = _package(tmp_path, {"io.py": "from .skeleton import S\n", "skeleton.py": text})
    graph, _ = import_graph(root)
    assert graph["skeleton"] == {"io": "sketch2minsurf/skeleton.py:1"}
    assert find_cycle(graph) is not None
