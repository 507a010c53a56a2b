"""rvehom's periodic C* against the committed sfepy reference of every committed mesh (no sfepy needed).

tests/data/sfepy_C.json was written by `python bench/sfepy_periodic.py --reference
tests/data/sfepy_C.json meshes/*.msh` in a venv with sfepy (docs/elastic.md, "Peer reference").
"""

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from rvehom.materials import Material, MaterialSet
from rvehom.provenance import file_sha256

REFERENCE = json.loads((ROOT / "tests" / "data" / "sfepy_C.json").read_text())
ROWS = {Path(r["mesh"]).name: r for r in REFERENCE["meshes"]}


def reference_materials() -> MaterialSet:
    """The phases the reference was computed with (only E and nu enter C*)."""
    m = REFERENCE["materials"]
    return MaterialSet(*(Material(name=ph, E=m[ph]["E"], nu=m[ph]["nu"], rho=m[ph]["rho"])
                         for ph in ("ceramic", "polymer")))


def test_the_reference_covers_every_committed_mesh():
    assert sorted(ROWS) == sorted(p.name for p in (ROOT / "meshes").glob("*.msh"))
    assert REFERENCE["peer"].startswith("sfepy ")


@pytest.mark.parametrize("name", sorted(ROWS))
def test_periodic_C_equals_the_sfepy_reference(name):
    from rvehom.elastic import homogenise
    from rvehom.mesh import load
    row = ROWS[name]
    path = ROOT / row["mesh"]
    assert file_sha256(path) == row["mesh_sha256"], (
        f"{row['mesh']} changed since the reference was made: re-run bench/sfepy_periodic.py --reference")
    C_ref = np.asarray(row["C_Pa"])
    C = np.asarray(homogenise(load(path), reference_materials(), bc="periodic").C)
    assert np.abs(C - C_ref).max() / np.abs(C_ref).max() < 1e-8
