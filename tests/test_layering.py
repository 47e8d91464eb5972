"""Imports run one way (DESIGN.md, issue 18): ``usd_plugin <- flowschema <- planner``, ``flowschema
<- gpu`` (``gpu`` may use ``usd_plugin``), ``examples`` (shot authoring, on ``usd_plugin``) and
``tools`` on top; ``planner`` and ``gpu`` never import each other or ``tools``; no import cycle
between modules. Read from the modules' own source (every import, function-level ones too)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: what each top-level package may import from the project
ALLOWED = {
    "usd_plugin": {"usd_plugin"},
    "flowschema": {"flowschema", "usd_plugin"},
    "planner": {"planner", "flowschema", "usd_plugin"},
    "gpu": {"gpu", "flowschema", "usd_plugin"},
    "examples": {"examples", "usd_plugin"},
    "tools": {"tools", "gpu", "planner", "flowschema", "usd_plugin", "examples"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for package in ALLOWED:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                found.add(".".join(base + ([node.module] if node.module else [])))
            else:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
    return {f for f in found if f and f.split(".")[0] in ALLOWED}


def _graph() -> dict[str, set[str]]:
    mods = _modules()

    def resolve(target: str) -> str | None:
        while target and target not in mods:
            target = target.rpartition(".")[0]
        return target or None

    return {name: {m for m in map(resolve, _imports(name, path)) if m and m != name}
            for name, path in mods.items()}


def test_no_import_from_a_higher_layer():
    bad = [f"{a} imports {b}" for a, targets in _graph().items() for b in sorted(targets)
           if b.split(".")[0] not in ALLOWED[a.split(".")[0]]]
    assert not bad, "\n".join(bad)


#: cycles that exist and are known (issue 18): the CPU executor's tile pass (gpu.warp) reuses kernels
#: of the reference executor (gpu.cpu), which calls the pass. The fix is the §5.3 module both share.
KNOWN_CYCLES = [["gpu.cpu", "gpu.warp"]]


def test_no_import_cycle():
    """No cycle but the known ones (which may only go away)."""
    graph = _graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert [c for c in cycles if c not in KNOWN_CYCLES] == [], cycles


def test_the_graph_reads_function_level_and_module_imports():
    """The graph reads function-level and ``from package import module`` imports (else the tests
    above prove nothing)."""
    graph = _graph()
    assert "flowschema.usd_io" in graph["tools.bake"]  # a function-level import in tools.bake
    assert "usd_plugin.register" in graph["usd_plugin.validators"]  # 'from usd_plugin import register as reg'
