"""No import circle through the mesh/geometry/periodic/elastic modules (function-level imports included)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "rvehom"
OWNED = ("mshcheck", "geometry", "geometry3d", "mesh", "periodic", "elastic", "bounds", "cards", "anisotropy3d")


def _modules() -> dict:
    """Dotted module name -> file for every module of the package."""
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def import_graph() -> dict:
    """Module -> set of rvehom modules it imports anywhere in its body (relative or absolute)."""
    mods = _modules()
    graph = {}
    for name, p in mods.items():
        pkg = name if p.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.ImportFrom):
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - max(n.level - 1, 0)] + ([n.module] if n.module else [])) \
                    if n.level else (n.module or "")
                for a in n.names:
                    hit = next((c for c in (f"{base}.{a.name}", base) if c in mods), None)
                    if hit:
                        deps.add(hit)
            elif isinstance(n, ast.Import):
                deps |= {a.name for a in n.names if a.name in mods}
        graph[name] = deps - {name, "rvehom"}
    return graph


def reaches(graph: dict, start: str, goal: str) -> bool:
    """Whether goal is reachable from start along import edges."""
    seen, todo = set(), [start]
    while todo:
        u = todo.pop()
        for v in graph.get(u, ()):
            if v == goal:
                return True
            if v not in seen:
                seen.add(v)
                todo.append(v)
    return False


@pytest.mark.parametrize("name", [f"rvehom.{m}" for m in OWNED])
def test_no_import_circle(name):
    g = import_graph()
    assert name in g
    assert not reaches(g, name, name), f"{name} imports itself through a circle"


def test_mesh_uses_geometry_and_mshcheck_and_nothing_imports_back():
    g = import_graph()
    assert {"rvehom.geometry", "rvehom.mshcheck"} <= g["rvehom.mesh"]
    assert "rvehom.mshcheck" in g["rvehom.geometry"]
    assert "rvehom.mesh" not in g["rvehom.geometry"] and not reaches(g, "rvehom.mshcheck", "rvehom.mesh")
    assert not reaches(g, "rvehom.mshcheck", "rvehom.geometry")
