"""Loading .msh files into DOLFINx: contract checks, foreign meshes, MPI consistency, CLI."""

import json

import gmsh
import numpy as np
import pytest
from mpi4py import MPI

from rvehom import mesh
from rvehom.cli import main as cli_main
from rvehom.errors import InputError, MeshCheckError

from conftest import MESHES


def foreign_mesh(path, a=1.0, b=0.8, inner=(0.3, 0.2, 0.4, 0.3), tags=(1, 2, 11, 12, 13, 14),
                 periodic=True, h=0.1, h_right=None, fold=False):
    """An independent gmsh (built-in kernel) square with a rectangular inclusion.

    Follows the tag contract unless asked otherwise: drop tags, skip setPeriodic (with a
    different size on the right edge), or fold one interior node over its neighbours.
    """
    x0, y0, w, hh = inner
    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("foreign")
    g = gmsh.model.geo
    P = [g.addPoint(0, 0, 0, h), g.addPoint(a, 0, 0, h), g.addPoint(a, b, 0, h_right or h),
         g.addPoint(0, b, 0, h)]
    if h_right:
        g.mesh.setSize([(0, P[1])], h_right)
    Q = [g.addPoint(x0, y0, 0, h), g.addPoint(x0 + w, y0, 0, h),
         g.addPoint(x0 + w, y0 + hh, 0, h), g.addPoint(x0, y0 + hh, 0, h)]
    bottom, right, top, left = (g.addLine(P[0], P[1]), g.addLine(P[1], P[2]),
                                g.addLine(P[2], P[3]), g.addLine(P[3], P[0]))
    inn = [g.addLine(Q[i], Q[(i + 1) % 4]) for i in range(4)]
    outer = g.addCurveLoop([bottom, right, top, left])
    hole = g.addCurveLoop(inn)
    s_in = g.addPlaneSurface([hole])
    s_out = g.addPlaneSurface([outer, hole])
    g.synchronize()
    if periodic:
        gmsh.model.mesh.setPeriodic(1, [right], [left], [1, 0, 0, a, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
        gmsh.model.mesh.setPeriodic(1, [top], [bottom], [1, 0, 0, 0, 0, 1, 0, b, 0, 0, 1, 0, 0, 0, 0, 1])
    want = {1: (2, [s_in]), 2: (2, [s_out]), 11: (1, [left]), 12: (1, [right]),
            13: (1, [bottom]), 14: (1, [top])}
    for t in tags:
        gmsh.model.addPhysicalGroup(want[t][0], want[t][1], t)
    gmsh.model.mesh.generate(2)
    if fold:  # push an interior node of the inclusion far across its neighbours
        ntags, xyz, _ = gmsh.model.mesh.getNodes(2, s_in)
        p = xyz.reshape(-1, 3)[0]
        gmsh.model.mesh.setNode(int(ntags[0]), [p[0] + 3 * h, p[1] + 3 * h, 0], [])
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.write(str(path))
    gmsh.finalize()
    return (w * hh) / (a * b)


def test_load_committed_rectangular():
    """A committed mesh loads with its tags, cell lengths and measured VF."""
    rve = mesh.load(MESHES / "rectangular_95.msh", MPI.COMM_SELF)
    assert rve.lengths == pytest.approx((0.0204, 0.0204), rel=1e-12)
    assert rve.x0 == pytest.approx((0.0, 0.0), abs=1e-15)
    assert set(np.unique(rve.cell_tags.values)) == {1, 2}
    assert set(np.unique(rve.facet_tags.values)) == {11, 12, 13, 14}
    assert rve.report["vf"] == pytest.approx(0.95, rel=1e-9)
    assert rve.report["periodic_mismatch"] < 1e-12 * 0.0204
    assert rve.report["min_angle_deg"] > 15
    assert len(rve.sha256) == 64
    facets = rve.report["distributed"]["facets_per_tag"]
    assert facets[11] == facets[12] and facets[13] == facets[14]


def test_foreign_contract_mesh_loads(tmp_path):
    """Any contract-following .msh loads: an independent built-in-kernel square with an inclusion."""
    path = tmp_path / "foreign.msh"
    vf = foreign_mesh(path)
    rve = mesh.load(path, MPI.COMM_SELF)
    assert rve.lengths == pytest.approx((1.0, 0.8))
    assert rve.report["vf"] == pytest.approx(vf, rel=1e-12)
    assert rve.report["periodic_mismatch"] < 1e-12
    area = rve.report["distributed"]["area_per_tag"]
    assert area[1] + area[2] == pytest.approx(0.8, rel=1e-12)


def test_missing_tag_rejected(tmp_path):
    """A mesh without physical curve 14 is rejected, naming the file and the tag."""
    path = tmp_path / "no14.msh"
    foreign_mesh(path, tags=(1, 2, 11, 12, 13))
    with pytest.raises(MeshCheckError, match=r"missing physical curve tag\(s\) 14 \(top\)") as e:
        mesh.load(path, MPI.COMM_SELF)
    assert "no14.msh" in str(e.value)


def test_missing_phase_rejected(tmp_path):
    """A mesh without the polymer phase tag is rejected (surface untagged too)."""
    path = tmp_path / "no2.msh"
    foreign_mesh(path, tags=(1, 11, 12, 13, 14))
    with pytest.raises(MeshCheckError, match=r"2 \(polymer\)"):
        mesh.inspect_msh(path)


def test_non_periodic_rejected(tmp_path):
    """Opposite edges meshed independently (no setPeriodic) fail, with the worst mismatch."""
    path = tmp_path / "nonper.msh"
    foreign_mesh(path, periodic=False, h=0.1, h_right=0.037)
    with pytest.raises(MeshCheckError, match=r"do not match under translation: worst mismatch "
                                             r"[0-9.e+-]+ m") as e:
        mesh.load(path, MPI.COMM_SELF)
    assert "nonper.msh" in str(e.value)
    rep = mesh.inspect_msh(path, check=False)
    assert rep["periodic_mismatch"] > 1e-3


def test_folded_mesh_rejected(tmp_path):
    """Inverted cells (a node folded over its neighbours) are rejected."""
    path = tmp_path / "fold.msh"
    foreign_mesh(path, fold=True, h=0.05)
    with pytest.raises(MeshCheckError, match="inverted cells"):
        mesh.load(path, MPI.COMM_SELF)


def test_missing_file_rejected(tmp_path):
    """A missing file is a MeshCheckError, not a traceback from gmsh."""
    with pytest.raises(MeshCheckError, match="file not found"):
        mesh.load(tmp_path / "nope.msh", MPI.COMM_SELF)


def test_same_mesh_on_1_and_2_ranks(tmp_path, mpi):
    """Global cell count, area per tag and facet counts agree on 1 and 2 ranks."""
    path = MESHES / "rectangular_95.msh"
    serial = mesh.load(path, MPI.COMM_SELF).report["distributed"]
    out = tmp_path / "two.json"
    mpi(2, ["tests/mpi_mesh_load.py", str(path), str(out)])
    two = json.loads(out.read_text())
    assert two["ranks"] == 2 and min(two["local_cells"]) > 0
    assert two["cells_global"] == serial["cells_global"]
    for t, a in serial["area_per_tag"].items():
        assert two["area_per_tag"][str(t)] == pytest.approx(a, rel=1e-12)
    for t, n in serial["facets_per_tag"].items():
        assert two["facets_per_tag"][str(t)] == n


def test_from_config_on_2_ranks(tmp_path, mpi):
    """from_config builds once on rank 0 into the cache, then every rank loads it."""
    out = tmp_path / "fc.json"
    mpi(2, ["tests/mpi_mesh_load.py", "--config", "laminate", "--vf", "0.9",
            "--cache", str(tmp_path / "cache"), str(out)])
    two = json.loads(out.read_text())
    assert two["vf"] == pytest.approx(0.9, rel=1e-12)
    files = list((tmp_path / "cache").glob("*.msh"))
    assert len(files) == 1 and files[0].name.startswith("laminate_90_")
    rve = mesh.from_config("laminate", 0.9, MPI.COMM_SELF, cache=tmp_path / "cache",
                           h_ceramic=0.004)
    assert rve.path == two["path"] and rve.sha256 == two["sha256"]   # cache hit, same file
    assert rve.report["distributed"]["cells_global"] == two["cells_global"]


def test_cli_build_and_check(tmp_path, capsys):
    """`rvehom mesh` writes the mesh + JSON; `--check` passes on it and fails on a broken one."""
    out, js = tmp_path / "d.msh", tmp_path / "d.json"
    assert cli_main(["mesh", "diamond", "--vf", "0.9", "--h-ceramic", "0.003", "-o", str(out),
                     "--json", str(js)]) == 0
    text = capsys.readouterr().out
    for word in ("nodes", "cells", "measured vf", "periodic mismatch", "min angle"):
        assert word in text
    data = json.loads(js.read_text())
    assert data["inputs"]["config"] == "diamond" and len(data["inputs"]["mesh_sha256"]) == 64
    assert abs(data["summary"]["vf"] - 0.9) < 1e-9
    assert cli_main(["mesh", "--check", str(out)]) == 0
    bad = tmp_path / "bad.msh"
    foreign_mesh(bad, tags=(1, 2, 11, 12, 13))
    assert cli_main(["mesh", "--check", str(bad)]) == 2
    assert "missing physical curve" in capsys.readouterr().err
    assert cli_main(["mesh", "hexagonal", "--vf", "1.2", "-o", str(tmp_path / "x.msh")]) == 2
    assert "vf = 1.2" in capsys.readouterr().err


def test_expected_vf_checked(tmp_path):
    """A wrong expected volume fraction is reported with both numbers."""
    path = tmp_path / "f.msh"
    vf = foreign_mesh(path)
    assert mesh.inspect_msh(path, expected_vf=vf)["vf_rel_error"] < 1e-12
    with pytest.raises(MeshCheckError, match=r"differs from the expected 0\.2"):
        mesh.load(path, MPI.COMM_SELF, expected_vf=0.2)


def test_units_and_implausible_cell_size(tmp_path):
    """A mesh file in millimetres is refused in metres (naming --units) and equals the metre mesh
    once read with --units mm: same C* to round-off."""
    from rvehom.elastic import homogenise
    from rvehom.source import MeshSource
    src = MESHES / "rectangular_95.msh"
    mm = tmp_path / "cell_mm.msh"
    mm.write_text(scaled_msh(src.read_text(), 1e3))
    assert cli_main(["elastic", "--mesh", str(mm)]) == 2
    with pytest.raises(InputError, match="--units mm"):
        MeshSource(file=str(mm)).load()
    a = homogenise(MeshSource(file=str(src)).load()).C
    b = homogenise(MeshSource(file=str(mm), units="mm").load()).C
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.abs(a).max())


def scaled_msh(text: str, f: float) -> str:
    """An ASCII .msh 4.1 with every node coordinate (and entity bounding box) times f."""
    lines = text.splitlines()
    out, i = [], 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        i += 1
        if line == "$Nodes":
            n_blocks = int(lines[i].split()[0])
            out.append(lines[i])
            i += 1
            for _ in range(n_blocks):
                dim, tag, param, n = map(int, lines[i].split())
                out.append(lines[i])
                out.extend(lines[i + 1: i + 1 + n])
                for c in lines[i + 1 + n: i + 1 + 2 * n]:
                    v = c.split()
                    out.append(" ".join(repr(float(x) * f) for x in v[:3]) + (" " + " ".join(v[3:]) if v[3:] else ""))
                i += 1 + 2 * n
        elif line.startswith("16 ") and out[-2:-1] and len(line.split()) == 17:   # $Periodic affine
            v = line.split()
            out[-1] = " ".join(v[:1] + [repr(float(x) * f) if k in (3, 7, 11) else x for k, x in enumerate(v[1:])])
        elif line == "$Entities":
            counts = list(map(int, lines[i].split()))
            out.append(lines[i])
            i += 1
            for d, cnt in enumerate(counts):
                for _ in range(cnt):
                    v = lines[i].split()
                    k = 4 if d == 0 else 7
                    out.append(" ".join([v[0]] + [repr(float(x) * f) for x in v[1:k]] + v[k:]))
                    i += 1
    return "\n".join(out) + "\n"


def test_corner_size_through_the_mesh_source(tmp_path):
    """h_corner reaches the generator from a scene table and the cache key (a different file),
    and a mesh file with --h-corner is refused naming the option."""
    from rvehom.source import MeshSource
    a = MeshSource.from_table({"config": "rectangular", "vf": 0.9, "h_ceramic": 1e-3})
    b = MeshSource.from_table({"config": "rectangular", "vf": 0.9, "h_ceramic": 1e-3, "h_corner": 1e-4})
    assert b.geometry_kw()["h_corner"] == 1e-4 and "h_corner" not in a.geometry_kw()
    ra, rb = a.load(MPI.COMM_SELF), b.load(MPI.COMM_SELF)
    assert rb.path != ra.path
    assert rb.mesh.topology.index_map(2).size_local > ra.mesh.topology.index_map(2).size_local
    with pytest.raises(InputError, match="--h-corner = -1.0"):
        MeshSource(config="rectangular", vf=0.9, h_corner=-1.0)
    assert cli_main(["strength", "--mesh", str(MESHES / "rectangular_95.msh"), "--h-corner", "1e-5",
                     "--static", "--json", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()
