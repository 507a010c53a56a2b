"""The Python API: rvehom.__all__ resolves to documented callables, and docs/api.md runs as written.

docs/api.md is a notebook: its ```python blocks run in order in one namespace (from a scratch
folder holding a link to the repository's meshes/), and a ```text block right after a python
block is that block's printed output, compared line by line.
"""

import contextlib
import inspect
import io
import re
import subprocess
import sys

import pytest

from conftest import ROOT

import rvehom

BLOCK = re.compile(r"```(python|text)\n(.*?)```", re.S)


def walkthrough_cells(text: str) -> list[tuple[str, str | None]]:
    """(code, expected output or None) of each python block of a Markdown text."""
    cells = []
    for kind, body in BLOCK.findall(text):
        if kind == "python":
            cells.append([body, None])
        elif cells and cells[-1][1] is None:
            cells[-1][1] = body
    return [tuple(c) for c in cells]


def test_all_names_resolve_and_are_documented():
    assert len(rvehom.__all__) == len(set(rvehom.__all__)) > 30
    for name in rvehom.__all__:
        obj = getattr(rvehom, name)
        if callable(obj) and not isinstance(obj, type(rvehom.CSV_COLUMNS)):
            assert inspect.getdoc(obj), f"rvehom.{name} has no docstring"
    assert set(rvehom.__all__) <= set(dir(rvehom))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        rvehom.nope  # noqa: B018


def test_public_functions_have_type_hints_on_their_main_inputs():
    for name in ("homogenise", "run_strength", "run_sweep", "analyse_cases", "run_study", "plan_study",
                 "load_study", "load_scene", "sweep_cases"):
        sig = inspect.signature(getattr(rvehom, name))
        hinted = [p for p in sig.parameters.values() if p.annotation is not inspect.Parameter.empty]
        assert hinted or sig.return_annotation is not inspect.Signature.empty, name


def test_importing_rvehom_loads_neither_dolfinx_nor_gmsh():
    code = "import sys, rvehom; print(sorted(m for m in ('dolfinx', 'gmsh', 'petsc4py') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_api_walkthrough_runs_as_written(tmp_path, monkeypatch):
    cells = walkthrough_cells((ROOT / "docs" / "api.md").read_text())
    assert len(cells) >= 6 and all(out is not None for _, out in cells)
    (tmp_path / "meshes").symlink_to(ROOT / "meshes")
    monkeypatch.chdir(tmp_path)
    ns = {"__name__": "walkthrough"}
    for i, (code, expected) in enumerate(cells):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, f"docs/api.md block {i + 1}", "exec"), ns)  # noqa: S102 - our own docs
        if expected is not None:
            assert out.getvalue().strip().splitlines() == expected.strip().splitlines(), \
                f"docs/api.md block {i + 1} printed:\n{out.getvalue()}"
