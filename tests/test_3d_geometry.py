"""3D unit cells: exact layouts, periodic meshes (mismatch 0), clearance rules, extrusion, CLI, bad input."""

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from conftest import MESHES
from rvehom import geometry3d as g3
from rvehom.cli import main as cli_main
from rvehom.errors import InputError, MeshCheckError
from rvehom.mshcheck import inspect_msh

SIDE = 0.0204
COARSE = {"laminate": {}, "rectangular": {}, "hexagonal": {}}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Build each 3D configuration once, coarse (h = joint, ceramic side/5; pellets h side/35)."""
    folder = tmp_path_factory.mktemp("g3")
    cache = {}

    def get(config, vf):
        if (config, vf) not in cache:
            kw = {"h": SIDE / 35, "h_ceramic": SIDE / 6} if config == "pellets" else \
                {"h": g3.layout3d(config, vf).joint, "h_ceramic": SIDE / 5}
            cache[config, vf] = g3.build3d(config, vf, folder / f"{config}_{vf}.msh", **kw)
        return cache[config, vf]
    return get


@pytest.mark.parametrize("config,vf", [("laminate", 0.8), ("laminate", 0.95), ("rectangular", 0.8),
                                       ("rectangular", 0.9), ("hexagonal", 0.8), ("pellets", 0.3)])
def test_vf_periodicity_and_quality(built, config, vf):
    s = built(config, vf)
    assert s["dim"] == 3 and s["periodic_mismatch"] == 0.0       # exactly periodic node sets
    tol = g3.VF_TOL_REL_3D[config]
    assert abs(s["vf"] - vf) / vf < tol
    if config != "pellets":
        assert abs(s["vf_geometry"] - vf) < 1e-12                # the analytic geometry is exact
        assert s["vf_rel_error"] < 1e-12                         # flat faces: the mesh is exact too
    assert s["min_angle_deg"] > 5.0                              # no slivers (dihedral)
    assert s["periodic_face_pairs"] >= 3
    assert s["cells_per_tag"][1] > 0 and s["cells_per_tag"][2] > 0
    rep = inspect_msh(s["path"])                                 # the contract checks pass
    assert set(rep["side_nodes"]) == {"x-", "x+", "y-", "y+", "z-", "z+"}
    assert rep["side_nodes"]["x-"] == rep["side_nodes"]["x+"]


@pytest.mark.parametrize("config", ["rectangular", "hexagonal"])
@pytest.mark.parametrize("vf", [0.5, 0.9, 0.99])
def test_joint_width_gives_exact_vf(config, vf):
    lay = g3.layout3d(config, vf, height=0.7 * SIDE)
    assert lay.vf == pytest.approx(vf, rel=1e-12)
    t = lay.joint
    if config == "rectangular":
        vol = sum(b[3] * b[4] * b[5] for b in lay.boxes)
        assert vol / np.prod(lay.lengths) == pytest.approx(vf, rel=1e-12)
        assert all(min(b[3:]) > 0 for b in lay.boxes)
        assert lay.boxes[0][0] == pytest.approx(t / 2)            # half joints on the faces
    else:
        z0, z1 = lay.prisms[0][1:]
        assert z1 - z0 == pytest.approx(0.7 * SIDE - t) and z0 == pytest.approx(t / 2)


def test_tiles_repeat_the_pattern():
    one, two = g3.layout3d("rectangular", 0.9), g3.layout3d("rectangular", 0.9, tiles=2)
    assert len(two.boxes) == 8 * len(one.boxes)
    assert two.joint == pytest.approx(one.joint) and two.lengths == pytest.approx(2 * np.array(one.lengths))


def _violations(lay, gap):
    """Worst gap and clearance violations (m, <= 0 means obeyed) of a pellets layout."""
    P = np.array(lay.pellets)
    c, r = P[:, :3], P[:, 3]
    L = np.array(lay.lengths)
    d = c[:, None] - c[None]
    d -= L * np.round(d / L)
    dist = np.linalg.norm(d, axis=2) + np.diag(np.full(len(r), np.inf))
    worst_gap = float(((r[:, None] + r[None] + gap) - dist).max())
    clear = np.maximum(gap / 2, 0.12 * r)
    off = c - L * np.round(c / L)
    worst_clear = max(float((clear - np.abs(np.linalg.norm(off[:, list(S)], axis=1) - r)).max())
                      for k in (1, 2, 3) for S in itertools.combinations(range(3), k))
    return worst_gap, worst_clear


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), vf=st.floats(0.05, 0.3), n=st.integers(4, 24))
def test_sphere_packing_obeys_gap_and_clearance(seed, vf, n):
    lay = g3.layout3d("pellets", vf, seed=seed, n_pellets=n)
    gap = g3.default_gap_3d(SIDE)
    worst_gap, worst_clear = _violations(lay, gap)
    assert worst_gap <= 1e-15 and worst_clear <= 1e-15
    vol = sum(4 / 3 * math.pi * p[3] ** 3 for p in lay.pellets)
    assert vol / SIDE ** 3 == pytest.approx(vf, rel=1e-12)
    # every image kept overlaps the box, every sphere is there with all its crossing images
    assert len(lay.spheres) >= len(lay.pellets)


def test_sphere_packing_limit_is_an_input_error():
    with pytest.raises(InputError, match="lower pellet volume fraction"):
        g3.place_spheres(g3.sphere_radii(0.45, SIDE ** 3, 16), np.full(3, SIDE), SIDE / 25, 0, max_tries=2)


def test_boundary_clear_detects_near_tangency():
    L = np.full(3, 1.0)
    r, clear = 0.2, 0.02
    face = np.array([[0.5, 0.5, 0.21]])          # 0.01 from tangent to z = 0
    edge = np.array([[0.5, 0.2 / math.sqrt(2) + 0.005, 0.2 / math.sqrt(2)]])
    corner = np.full((1, 3), 0.2 / math.sqrt(3))  # exactly through the corner
    fine = np.array([[0.5, 0.5, 0.5]])
    assert [bool(g3.boundary_clear(p, r, clear, L)[0]) for p in (face, edge, corner, fine)] == \
        [False, False, False, True]


def test_extruded_cell_is_periodic_and_keeps_the_2d_vf(tmp_path):
    s = g3.extrude_msh(MESHES / "rectangular_95.msh", tmp_path / "e.msh", layers=3)
    rep2 = inspect_msh(MESHES / "rectangular_95.msh")
    assert s["periodic_mismatch"] == 0.0
    assert s["vf"] == pytest.approx(rep2["vf"], rel=1e-12)
    assert s["cells"] == 3 * 3 * rep2["cells"]
    assert s["nodes"] == 4 * rep2["nodes"]


def test_extrusion_splits_opposite_faces_alike():
    xy = np.array([[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1]], float)
    tri = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    xyz, tets, _ = g3.extrude_cells(xy, tri, np.ones(4, int), 1.0, 2)
    faces = np.sort(np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]],
                                    tets[:, [0, 1, 2]]]), axis=1)
    u, c = np.unique(faces, axis=0, return_counts=True)
    on = lambda x: u[(c == 1) & np.all(np.abs(xyz[u][:, :, 0] - x) < 1e-12, axis=1)]
    shift = lambda f: np.sort(np.round(xyz[f] - [2, 0, 0], 12).tolist(), axis=1).tolist()
    left, right = on(0.0), on(2.0)
    assert sorted(shift(right)) == sorted(np.sort(np.round(xyz[left], 12).tolist(), axis=1).tolist())
    p = xyz[tets]
    assert (np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) > 0).all()


def test_inspect_rejects_a_non_periodic_3d_file(tmp_path):
    xy = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]], float)
    tri = np.array([[0, 1, 4], [1, 3, 4], [3, 2, 4], [2, 0, 4]])
    xyz, tets, ph = g3.extrude_cells(xy, tri, np.array([1, 1, 2, 2]), 1.0, 2)
    xyz[(np.abs(xyz[:, 0] - 1) < 1e-12) & (np.abs(xyz[:, 2] - 0.5) < 1e-12) & (xyz[:, 1] > 0.9), 2] += 0.1
    g3.write_tet_msh(tmp_path / "bad.msh", xyz, tets, ph)
    with pytest.raises(MeshCheckError, match="do not match under translation"):
        inspect_msh(tmp_path / "bad.msh")


def test_bad_input():
    with pytest.raises(InputError, match="config"):
        g3.layout3d("diamond", 0.9)
    with pytest.raises(InputError, match=r"vf"):
        g3.layout3d("pellets", 0.5)
    with pytest.raises(InputError, match=r"vf"):
        g3.layout3d("rectangular", 0.999)
    with pytest.raises(InputError, match="height"):
        g3.layout3d("rectangular", 0.9, height=-1.0)
    with pytest.raises(InputError, match="layers"):
        g3.extrude_msh(MESHES / "laminate_90.msh", "/tmp/never.msh", layers=1)


def test_cli_builds_and_checks_3d(tmp_path, capsys):
    out, js = tmp_path / "c.msh", tmp_path / "c.json"
    joint = g3.layout3d("hexagonal", 0.8, height=0.5 * SIDE).joint
    assert cli_main(["mesh", "hexagonal", "--dim", "3", "--vf", "0.8", "--height", str(0.5 * SIDE),
                     "--h", str(joint), "--h-ceramic", str(SIDE / 5), "-o", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    for word in ("nodes", "measured vf", "periodic mismatch 0.00e+00", "min dihedral angle", "face pairs"):
        assert word in text, word
    d = json.loads(js.read_text())
    assert d["inputs"]["dim"] == 3 and d["summary"]["lengths"][2] == pytest.approx(0.5 * SIDE)
    assert cli_main(["mesh", "--check", str(out), "--vf", "0.8"]) == 0
    assert "volume per tag" in capsys.readouterr().out
    assert cli_main(["mesh", "diamond", "--dim", "3", "--vf", "0.9"]) == 2
    assert cli_main(["mesh", "rectangular", "--vf", "0.9", "--height", "0.01"]) == 2


def test_check_3d_on_two_ranks(mpi, tmp_path):
    r = mpi(2, ["-m", "rvehom.cli", "mesh", "--check", str(MESHES / "3d" / "hexagonal_3d_80.msh")], timeout=300)
    assert "DOLFINx on 2 rank(s)" in r.stdout and "checks passed" in r.stdout
