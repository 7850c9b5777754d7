"""The project's import graph, read from the source with ast (nothing is imported): which package stands on
which, that it has no cycles, and that only the simulator's own users import the simulator (testbed).

Run as a script to print the graph: ``python tests/test_import_graph.py``.
"""
from __future__ import annotations

import ast
import functools
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rigdata", "cosserat", "shape", "learned", "compare", "softforce", "testbed")
#: the simulator and the code that exists to drive it: the generator and second source (inside testbed), the
#: benchmarks of the generator, of the renderer and of the second source, and the tests
SIMULATOR_USERS = {"testbed", "benchmarks.bench_testbed", "benchmarks.bench_shape", "benchmarks.bench_free_space"}
#: the one call of the simulator outside its users: the embedded default dataset, made on first use
DEFAULT_DATA_CALL = ("rigdata.default", "testbed.default")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> list[str]:
    """The absolute module names an ``from X import a, b`` names (X, or X.a where a may be a module)."""
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[:len(base) - node.level + 1]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    return [target] + [f"{target}.{a.name}" for a in node.names]


def imports(path: Path) -> tuple[set[str], set[str]]:
    """(module-level imports, imports inside functions) of one source file, as absolute module names."""
    module = _module_name(path)
    tree = ast.parse(path.read_text(), str(path))
    top, lazy = set(), set()

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                names = _resolve(module, path.name == "__init__.py", child)
            (lazy if in_function else top).update(names)
            visit(child, inner)

    visit(tree, False)
    return top, lazy


def sources() -> list[Path]:
    """Every Python file of the packages, the benchmarks and the examples."""
    out = []
    for folder in PACKAGES + ("benchmarks", "examples"):
        out += sorted((ROOT / folder).rglob("*.py"))
    return out


def package_of(module: str) -> str | None:
    head = module.split(".")[0]
    return head if head in PACKAGES else None


@functools.lru_cache(maxsize=1)
def graph() -> dict:
    """{"top": {module: modules}, "lazy": {module: modules}} over the project's own modules."""
    known = {_module_name(p) for p in sources()}
    top, lazy = {}, {}
    for p in sources():
        m = _module_name(p)
        t, z = imports(p)
        own = {".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 2)}   # m and its packages: Python
        top[m] = {n for n in t if n in known and n not in own}               # imports those first anyway
        lazy[m] = {n for n in z if n in known and n not in own}
    return {"top": top, "lazy": lazy}


def package_edges(edges: dict) -> dict:
    """Module edges -> package edges {package: packages it imports} (benchmarks/examples left out)."""
    out = {p: set() for p in PACKAGES}
    for m, targets in edges.items():
        a = package_of(m)
        if a is None:
            continue
        out[a] |= {package_of(t) for t in targets if package_of(t) not in (None, a)}
    return out


def cycles(edges: dict) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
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

    sys.setrecursionlimit(10000)
    for v in list(edges):
        if v not in index:
            strong(v)
    return out


def simulator_imports(g: dict) -> list[tuple[str, str, str]]:
    """(module, "top" | "lazy", testbed module) for every import of the simulator by a module outside its users."""
    out = []
    for kind in ("top", "lazy"):
        for m, targets in g[kind].items():
            if m.split(".")[0] == "testbed" or m in SIMULATOR_USERS:
                continue
            out += [(m, kind, t) for t in sorted(targets) if t.split(".")[0] == "testbed"]
    return out


def test_no_package_imports_the_simulator_but_its_users_and_the_one_default_data_call():
    found = simulator_imports(graph())
    assert [(m, t) for m, _, t in found] == [DEFAULT_DATA_CALL], found
    assert found[0][1] == "lazy"                       # made on first use: `import rigdata` never loads it


def test_package_graph_and_module_graph_have_no_cycles():
    g = graph()
    assert cycles(package_edges(g["top"])) == []
    assert cycles(g["top"]) == []


def test_rigdata_stands_on_no_other_package_at_import_time_and_compare_metrics_not_on_learned():
    g = graph()
    assert package_edges(g["top"])["rigdata"] == set()
    assert not any(t.split(".")[0] == "learned" for t in g["top"]["compare.metrics"] | g["lazy"]["compare.metrics"])


def test_importing_the_packages_and_their_commands_does_not_load_the_simulator():
    """The graph above as Python runs it: a fresh interpreter imports every package but testbed, and the
    commands that default to the embedded dataset, without loading testbed."""
    import os
    import subprocess
    code = ("import sys, rigdata, cosserat, shape, learned, compare, softforce, compare.run, compare.study, "
            "learned.train, learned.evaluate, shape.train_segmentation; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'testbed'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


def test_the_graph_reader_sees_relative_absolute_and_function_level_imports():
    """The checks above can fail: the reader finds the imports it must find in files of the project."""
    g = graph()
    assert "rigdata.storage" in g["top"]["rigdata.dataset"]              # from .storage import DatasetError
    assert "rigdata.geometry" in g["top"]["shape.alignment"]             # from rigdata.geometry import ...
    assert "testbed.default" in g["lazy"]["rigdata.default"]            # inside default_dataset()
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def main() -> int:
    """Print the package graph (imports at import time, and inside functions), its cycles and the simulator's
    importers outside its users."""
    g = graph()
    top, lazy = package_edges(g["top"]), package_edges(g["lazy"])
    print("package -> packages it imports at import time [+ inside functions only]")
    for p in PACKAGES:
        extra = sorted(lazy[p] - top[p])
        print(f"  {p:10s} -> {', '.join(sorted(top[p])) or '-'}" + (f"  [+ {', '.join(extra)}]" if extra else ""))
    print(f"package cycles (import time): {cycles(top)}")
    print(f"package cycles (with imports inside functions): {cycles({p: top[p] | lazy[p] for p in PACKAGES})}")
    print(f"module cycles (import time): {cycles(g['top'])}")
    print("imports of the simulator outside its users:")
    for m, kind, t in simulator_imports(g):
        print(f"  {m} -> {t} ({'inside a function' if kind == 'lazy' else 'at import time'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
