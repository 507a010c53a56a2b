"""The binary copy of a .msh (rvehom.meshcache): the same mesh, report and C* as the .msh path."""

import json
import shutil

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import mesh, meshcache
from rvehom.elastic import homogenise
from rvehom.errors import MeshCheckError

SRC = MESHES / "3d" / "hexagonal_3d_80.msh"   # 18089 tetrahedra: below the automatic threshold


def copies(folder):
    """The cache files in folder."""
    return sorted(p.name for p in folder.glob("*.npz"))


@pytest.fixture
def cell(tmp_path):
    p = tmp_path / SRC.name
    shutil.copy(SRC, p)
    return p


def test_cached_read_is_the_same_mesh_report_and_C(cell):
    plain = mesh.load(cell, cache=False)
    assert plain.report["cache"] == "off" and copies(cell.parent) == []
    first = mesh.load(cell, cache=True)
    assert first.report["cache"] == "written"
    assert copies(cell.parent) == [f"{cell.name}.{first.sha256[:16]}.npz"]
    hit = mesh.load(cell, cache=True)
    assert hit.report["cache"] == "hit" and hit.sha256 == plain.sha256
    for r in (first, hit):
        assert np.array_equal(r.mesh.geometry.x, plain.mesh.geometry.x)
        assert np.array_equal(r.mesh.geometry.dofmaps[0], plain.mesh.geometry.dofmaps[0])
        for a, b in ((r.cell_tags, plain.cell_tags), (r.facet_tags, plain.facet_tags)):
            assert np.array_equal(a.indices, b.indices) and np.array_equal(a.values, b.values)
    strip = {"cache", "cache_partition"}
    assert {k: v for k, v in hit.report.items() if k not in strip} == \
        {k: v for k, v in plain.report.items() if k not in strip}
    assert set(hit.report["volume_per_tag"]) == {1, 2}   # integer tags survive the JSON report
    C0 = homogenise(plain, solver="direct").C
    C1 = homogenise(hit, solver="direct").C
    assert np.abs(C1 - C0).max() <= 1e-12 * np.abs(C0).max()
    # auto mode reads an existing copy; a small file gets none written
    assert mesh.load(cell).report["cache"] == "hit"


def test_auto_mode_leaves_small_files_alone_and_misses_are_safe(cell, tmp_path):
    assert mesh.load(cell).report["cache"] == "off" and copies(tmp_path) == []
    mesh.load(cell, cache=True)
    (f,) = tmp_path.glob("*.npz")
    # other check thresholds: a miss (the copy is rewritten with them, its partitions dropped)
    part = meshcache.partition_file(cell, mesh.load(cell, cache=True).sha256, 2)
    part.write_bytes(b"stale")
    assert mesh.load(cell, cache=True, min_angle_deg=2.0).report["cache"] == "written"
    assert not part.exists()
    assert mesh.load(cell, cache=True).report["cache"] == "written"
    # a damaged copy: a miss, the .msh is read and the copy rewritten
    f.write_bytes(b"not an npz")
    assert mesh.load(cell, cache=True).report["cache"] == "written"
    # an edited file hashes differently: a miss; the stale copy of the old version is deleted
    text = cell.read_text().replace("$EndMeshFormat", "$EndMeshFormat\n$Comment\nedited\n$EndComment", 1)
    cell.write_text(text)
    r = mesh.load(cell, cache=True)
    assert r.report["cache"] == "written" and copies(tmp_path) == [f"{cell.name}.{r.sha256[:16]}.npz"]
    # the checks still apply on a hit (the expected VF is not part of the copy)
    with pytest.raises(MeshCheckError, match="volume fraction"):
        mesh.load(cell, cache=True, expected_vf=0.5)
    assert mesh.load(cell, cache=False).report["cache"] == "off"


def test_auto_mode_writes_a_copy_of_a_large_3d_file(cell, monkeypatch):
    monkeypatch.setattr(meshcache, "CACHE_MIN_CELLS", 18089)   # this file's tetrahedra
    assert mesh.load(cell).report["cache"] == "written"
    assert mesh.load(cell).report["cache"] == "hit"
    assert mesh.load(MESHES / "rectangular_90.msh").report["cache"] == "off"   # 2D: never automatic


def test_two_ranks_cached_partition_gives_the_same_mesh_and_C(cell, mpi, tmp_path):
    out = tmp_path / "r.json"
    mpi(2, ["tests/mpi_meshcache.py", str(cell), str(out)], timeout=300)
    d = json.loads(out.read_text())
    assert d["ranks"] == 2 and d["same_mesh"]
    assert d["cache"] == ["off", "written", "hit"]
    assert d["partition"] == [None, "computed", "stored"]
    C = np.array(d["C"])
    assert np.abs(C - C[0]).max() <= 1e-12 * np.abs(C[0]).max()


def test_cli_mesh_cache_flags_and_energy_tol(cell, tmp_path):
    """`rvehom elastic --mesh-cache` writes the copy for a small file, `--no-mesh-cache` neither reads
    nor writes one; --energy-tol reaches the solver and the JSON."""
    from rvehom.cli import main
    out = tmp_path / "r.json"
    assert main(["elastic", "--mesh", str(cell), "--mesh-cache", "--solver", "iterative", "--energy-tol", "1e-8",
                 "--json", str(out), "--quiet"]) == 0
    assert len(copies(tmp_path)) == 1
    d = json.loads(out.read_text())
    assert d["inputs"]["options"]["energy_tol"] == 1e-8 and d["checks"]["stop"] == "energy"
    for p in tmp_path.glob("*.npz"):
        p.unlink()
    assert main(["elastic", "--mesh", str(cell), "--no-mesh-cache", "--quiet"]) == 0
    assert copies(tmp_path) == []
    assert main(["elastic", "--mesh", str(cell), "--solver", "iterative", "--energy-tol", "2", "--quiet"]) == 2
