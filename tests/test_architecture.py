"""The package's shape: no import circle (function-level imports included), no argparse below the
command layer, no reference to files outside the repository."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "rvehom"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """rvehom module -> the rvehom modules it imports anywhere in its body."""
    mods = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(p.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rsplit(".", 1)[0] if "." in t else ""
                if t and t != m and t.startswith("rvehom"):
                    graph[m].add(t)
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    graph = import_graph()
    # a package's __init__ re-exporting its own modules is not a circle of concerns
    for m in list(graph):
        graph[m] = {t for t in graph[m] if not (m.startswith(t + ".") and (PKG / Path(*t.split(".")[1:]) / "__init__.py").exists())}
    assert _cycles(graph) == []


def test_argparse_only_in_the_command_layer():
    bad = []
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG).as_posix()
        if rel == "cli.py" or rel.startswith("commands/"):
            continue
        if re.search(r"^\s*(import argparse|from argparse)", p.read_text(), re.M):
            bad.append(rel)
    assert bad == []


def test_no_references_outside_the_repository():
    pat = re.compile(r"\.\./shared|NUMERICS\.md|shared DESIGN|DESIGN\.md")
    bad = [str(p.relative_to(ROOT)) for d in ("rvehom", "docs", "tests", "bench", "workflows")
           for p in (ROOT / d).rglob("*") if p.is_file() and p.suffix in (".py", ".md", ".toml")
           and p.name != "test_architecture.py" and pat.search(p.read_text(errors="ignore"))]
    if pat.search((ROOT / "README.md").read_text()):
        bad.append("README.md")
    assert bad == []
