"""The packages' imports run one way: protocols at the bottom, sitl_plant and vessel_agent above it
(neither importing the other), fleet_gcs on top; and no module imports itself back through others.

Every import statement counts, wherever it is: at module level, inside a function, or under
``if TYPE_CHECKING`` (a type-only import is still a dependency of the design). The graph is read
from the source with ``ast``, so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocols", "sitl_plant", "vessel_agent", "fleet_gcs")
# What each package may import of the others.
ALLOWED = {
    "protocols": set(),
    "sitl_plant": {"protocols"},
    "vessel_agent": {"protocols"},
    "fleet_gcs": {"protocols", "sitl_plant", "vessel_agent"},
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _resolve(name: str) -> str | None:
    """The project module a dotted name refers to (the longest prefix that is a module)."""
    parts = name.split(".")
    while parts:
        base = ROOT.joinpath(*parts)
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            return ".".join(parts)
        parts.pop()
    return None


def import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mod = _module_name(path)
            package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
            targets: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
                names: list[str] = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    base = node.module or ""
                    if node.level:
                        anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                        base = ".".join(anchor + ([base] if base else []))
                    names = [f"{base}.{a.name}" for a in node.names] + [base]
                for name in names:
                    if name.split(".")[0] in PACKAGES and (target := _resolve(name)) and target != mod:
                        targets.add(target)
            graph[mod] = targets
    # "from pkg import mod" adds both pkg and pkg.mod; the package itself is only a real edge
    # when it is imported for its own sake, which the project never does (its __init__ files are empty).
    for mod, targets in graph.items():
        graph[mod] = {t for t in targets if not (t in PACKAGES and any(u.startswith(t + ".") for u in targets))}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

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
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_every_kind_of_import():
    graph = import_graph()
    assert "protocols.vessel" in graph["sitl_plant.hull"]  # module level, absolute
    assert "sitl_plant.plant" in graph["fleet_gcs.engine"]
    assert "vessel_agent.law_state" in graph["vessel_agent.realistic"]  # under TYPE_CHECKING, relative
    assert "protocols.mavlink" in graph["fleet_gcs.commands"]  # inside a function
    assert len(graph) > 40


def test_packages_import_only_downwards():
    wrong = [
        f"{mod} imports {target}"
        for mod, targets in sorted(import_graph().items())
        for target in sorted(targets)
        if (a := mod.split(".")[0]) != (b := target.split(".")[0]) and b not in ALLOWED[a]
    ]
    assert not wrong, "imports against the layers (protocols < sitl_plant, vessel_agent < fleet_gcs):\n" + "\n".join(wrong)


def test_no_import_cycles_between_modules():
    cycles = _cycles(import_graph())
    assert not cycles, "import cycles: " + "; ".join(" ↔ ".join(c) for c in cycles)


def test_a_cycle_would_be_found():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
