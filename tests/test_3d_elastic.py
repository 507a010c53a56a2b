"""3D periodic homogenisation: isotropic, laminate, symmetry, bounds, plane strain, bc kinds, solvers, ranks."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import bounds, geometry, geometry3d as g3, mesh
from rvehom.anisotropy3d import isotropic_C3
from rvehom.elastic import BC_KINDS, homogenise
from rvehom.materials import MaterialSet, ceramic, polymer
from rvehom.periodic import box_rve

M3 = MESHES / "3d"
SIDE = 0.0204
IN_PLANE = [0, 1, 5]            # Voigt 11, 22, 12 of the 6x6
_cache = {}


def rve3(name):
    """A committed 3D mesh, loaded once (rvehom.mesh.load with its checks)."""
    if name not in _cache:
        _cache[name] = mesh.load(M3 / name)
    return _cache[name]


def result(name, **kw):
    """Homogenise a committed 3D mesh once per option set."""
    key = (name, tuple(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = homogenise(rve3(name), **kw)
    return _cache[key]


COMMITTED = ["laminate_3d_80.msh", "rectangular_3d_80.msh", "hexagonal_3d_80.msh", "rectangular_90_extruded.msh"]


@pytest.mark.parametrize("name", COMMITTED)
def test_single_material_3d_cell_returns_its_isotropic_C(name):
    m = polymer(E=70e9, nu=0.3)
    r = homogenise(rve3(name), MaterialSet(m, m))
    assert r.C.shape == (6, 6) and r.dim == 3
    assert np.abs(r.C - isotropic_C3(m.E, m.nu)).max() < 1e-10 * m.E
    assert r.symmetry["class"] == "isotropic"
    assert r.engineering["E2"] == pytest.approx(m.E, rel=1e-10)
    assert r.engineering["nu23"] == pytest.approx(m.nu, rel=1e-10)
    assert r.engineering["G13"] == pytest.approx(m.E / 2.6, rel=1e-10)


@pytest.mark.parametrize("bc", BC_KINDS)
@pytest.mark.parametrize("degree", [1, 2])
def test_single_material_every_bc_kind_and_degree(bc, degree):
    m = ceramic()
    r = homogenise(rve3("hexagonal_3d_80.msh"), MaterialSet(m, m), bc=bc, degree=degree)
    exact = isotropic_C3(m.E, m.nu)
    if bc == "simplified":   # normal block only, by the paper's definition
        assert np.isnan(r.C[3:, :]).all() and np.isnan(r.C[:, 3:]).all()
        assert np.abs(r.C[:3, :3] - exact[:3, :3]).max() < 1e-10 * m.E
        assert r.engineering["G12"] is None and r.symmetry["class"] is None
    else:
        assert np.abs(r.C - exact).max() < 1e-10 * m.E
    assert r.engineering["E3"] == pytest.approx(m.E, rel=1e-10)


@pytest.mark.parametrize("degree", [1, 2])
def test_laminate_matches_the_exact_3d_C(degree):
    r = result("laminate_3d_80.msh", degree=degree)
    exact = bounds.laminate_C3(ceramic(), polymer(), r.vf, normal=2)
    assert np.abs(r.C - exact).max() / np.abs(exact).max() < 1e-8
    assert r.symmetry["class"] == "transversely_isotropic" and r.symmetry["axis"] == "z"


@pytest.mark.parametrize("bc", ["periodic", "kinematic", "traction"])
def test_C_is_symmetric(bc):
    r = result("hexagonal_3d_80.msh", bc=bc)
    assert np.abs(r.C - r.C.T).max() / np.abs(r.C).max() < 1e-10
    assert max(r.residuals) < 1e-10


def test_kinematic_periodic_traction_ordering():
    kin, per, tra = (result("rectangular_3d_80.msh", bc=b) for b in ("kinematic", "periodic", "traction"))
    scale = np.abs(per.C).max()
    assert np.linalg.eigvalsh(kin.C - per.C).min() > -1e-10 * scale
    assert np.linalg.eigvalsh(per.C - tra.C).min() > -1e-10 * scale
    assert kin.C[2, 2] > per.C[2, 2] > tra.C[2, 2]


def test_cubic_cells_give_C11_C22_C33():
    # a structured box (six tetrahedra per hexahedron around the main diagonal) is exactly
    # invariant under axis permutations: with a centred cube tile C11 = C22 = C33 to round-off
    tile = lambda m: np.all(np.abs(m - SIDE / 2) < 0.4 * SIDE, axis=0)
    r = homogenise(box_rve((8, 8, 8), (SIDE,) * 3, ceramic=tile))
    d = np.diag(r.C)
    assert np.ptp(d[:3]) / d[0] < 1e-12 and np.ptp(d[3:]) / d[3] < 1e-12
    # the unstructured brick cell to discretisation accuracy, classified cubic
    q = result("rectangular_3d_80.msh")
    assert np.ptp(np.diag(q.C)[:3]) / q.C[0, 0] < 1e-3
    assert q.symmetry["class"] == "cubic"
    assert q.symmetry["distances"]["isotropic"] > 0.05     # far from isotropic: not trivially cubic


def test_hexagonal_prisms_are_transversely_isotropic_about_z():
    # the committed mesh has one element across the joints: transverse isotropy to ~0.5 %
    r = result("hexagonal_3d_80.msh")
    sym = r.symmetry
    assert sym["distances"]["transversely_isotropic_z"] < 3e-3
    assert sym["distances"]["transversely_isotropic_x"] > 10 * sym["distances"]["transversely_isotropic_z"]
    e = r.engineering
    assert e["E1"] == pytest.approx(e["E2"], rel=1e-2) and e["G13"] == pytest.approx(e["G23"], rel=1e-2)
    assert e["G12"] == pytest.approx(e["E1"] / (2 * (1 + e["nu12"])), rel=1e-2)


@pytest.mark.parametrize("name", ["rectangular_3d_80.msh", "hexagonal_3d_80.msh"])
def test_bulk_and_E_inside_3d_bounds(name):
    r = result(name)
    lo, hi = bounds.hashin_shtrikman_3d(ceramic(), polymer(), r.vf)
    bulk = r.C[:3, :3].sum() / 9
    assert lo.C[:3, :3].sum() / 9 < bulk < hi.C[:3, :3].sum() / 9
    assert r.bounds["reuss"]["E"] < r.E_star < r.bounds["voigt"]["E"]


def test_structured_extrusion_equals_plane_strain_exactly():
    # identical element layers, periodic in z: the discrete 3D problem is invariant under a
    # one-layer shift, so (convexity + uniqueness) its solution is z-constant and equals the
    # 2D P1 solution; the in-plane block is the plane-strain C* to round-off
    r2 = homogenise(mesh.load(MESHES / "rectangular_90.msh"))
    r3 = result("rectangular_90_extruded.msh")
    assert np.abs(r3.C[np.ix_(IN_PLANE, IN_PLANE)] - r2.C).max() / np.abs(r2.C).max() < 1e-10


@pytest.mark.parametrize("degree,tol", [(1, 1.5e-3), (2, 1.5e-4)])
def test_unstructured_z_prisms_approach_plane_strain_with_h(tmp_path, degree, tol):
    # a 2D cell as prisms through the height, meshed unstructured: the in-plane block of the
    # 3D C* and the 2D C* differ by their discretisation errors, which shrink with h
    lay = geometry.layout("rectangular", 0.8)
    diff = []
    for f in (1, 2, 4):
        h, hc = lay.strip / f, SIDE / (4 * f)
        s3 = g3.build_columns("rectangular", 0.8, tmp_path / f"c{f}.msh", height=0.002, h=h, h_ceramic=hc)
        s2 = geometry.build("rectangular", 0.8, tmp_path / f"s{f}.msh", h=h, h_ceramic=hc)
        assert s3["periodic_mismatch"] == 0.0
        C3 = homogenise(mesh.load(s3["path"]), degree=degree).C[np.ix_(IN_PLANE, IN_PLANE)]
        C2 = homogenise(mesh.load(s2["path"]), degree=degree).C
        diff.append(np.abs(C3 - C2).max() / np.abs(C2).max())
    assert diff[2] < 0.5 * diff[0], diff
    assert diff[2] < tol, diff


def test_iterative_equals_direct():
    d, i = result("hexagonal_3d_80.msh"), result("hexagonal_3d_80.msh", solver="iterative", rtol=1e-12)
    assert np.abs(d.C - i.C).max() / np.abs(d.C).max() < 1e-8
    assert all(it > 1 for it in i.checks["iterations"])


def test_iterative_default_3d_stops_on_energy():
    """3D periodic CG stops on the energy error (ENERGY_TOL_3D) unless an rtol is given; C* from the
    energy form is symmetric and within a few ENERGY_TOL_3D of direct, in fewer iterations than the
    residual test at ITERATIVE_RTOL_3D; a given rtol is a residual test (the tight-solve flag)."""
    from rvehom.elastic import DEFAULT_RTOL, ENERGY_TOL_3D, ITERATIVE_RTOL_3D, default_rtol, energy_res_max
    assert default_rtol(3, "iterative") == ITERATIVE_RTOL_3D > DEFAULT_RTOL == default_rtol(2, "iterative")
    d, i = result("hexagonal_3d_80.msh"), result("hexagonal_3d_80.msh", solver="iterative")
    res = result("hexagonal_3d_80.msh", solver="iterative", rtol=ITERATIVE_RTOL_3D)
    tight = result("hexagonal_3d_80.msh", solver="iterative", rtol=1e-12)
    assert i.inputs["options"]["energy_tol"] == ENERGY_TOL_3D and i.inputs["options"]["rtol"] is None
    assert i.checks["stop"] == "energy" and "stop" not in res.checks
    assert res.inputs["options"]["rtol"] == ITERATIVE_RTOL_3D and "energy_tol" not in res.inputs["options"]
    assert sum(i.checks["iterations"]) < sum(res.checks["iterations"]) < sum(tight.checks["iterations"])
    assert np.abs(d.C - i.C).max() / np.abs(d.C).max() < 3 * ENERGY_TOL_3D
    assert np.array_equal(i.C, i.C.T)
    assert max(i.residuals) <= energy_res_max(ENERGY_TOL_3D) < 0.5
    assert max(res.residuals) <= 10 * ITERATIVE_RTOL_3D
    assert np.abs(d.C - res.C).max() / np.abs(d.C).max() < 1e-5


@pytest.mark.parametrize("tol", [1e-4, 1e-6, 1e-8])
def test_energy_tol_bounds_the_C_error(tol):
    """The energy stopping test's estimate holds: the algebraic error of C* (against direct) stays
    below 3 x energy_tol over four decades (measured 0.3-1.0 x on the benchmark cells), and a tighter
    tolerance costs more iterations."""
    d = result("hexagonal_3d_80.msh")
    r = result("hexagonal_3d_80.msh", solver="iterative", energy_tol=tol)
    loose = result("hexagonal_3d_80.msh", solver="iterative", energy_tol=tol * 100)
    assert np.abs(d.C - r.C).max() / np.abs(d.C).max() < 3 * tol
    assert min(r.checks["iterations"]) > max(loose.checks["iterations"])
    assert max(r.checks["energy_estimates"]) <= tol


@pytest.mark.parametrize("name,degree,solver", [("hexagonal_3d_80.msh", 1, "direct"),
                                               ("laminate_3d_80.msh", 2, "direct"),
                                               ("hexagonal_3d_80.msh", 1, "iterative")])
def test_one_vs_two_ranks_same_C(name, degree, solver, mpi, tmp_path):
    serial = result(name, degree=degree, solver=solver, rtol=1e-12)
    out = tmp_path / "r.json"
    mpi(2, ["tests/mpi_elastic.py", str(M3 / name), str(out), "--degree", str(degree),
            "--solver", solver, "--project-loader", "--rtol", "1e-12"], timeout=600)
    d = json.loads(out.read_text())
    assert d["ranks"] == 2 and d["checks"]["n_offrank_pairs"] > 0
    tol = 1e-12 if solver == "direct" else 1e-9   # CG stops at rtol 1e-12 on each rank count
    assert np.abs(np.array(d["C"]) - serial.C).max() / np.abs(serial.C).max() < tol
    assert d["symmetry"]["class"] == serial.symmetry["class"]


def test_result_json_and_cli(tmp_path, capsys):
    from rvehom.cli import main
    out, card = tmp_path / "e.json", tmp_path / "card.inp"
    assert main(["elastic", "--mesh", str(M3 / "rectangular_3d_80.msh"), "--json", str(out),
                 "--card", str(card)]) == 0
    text = capsys.readouterr().out
    for word in ("Voigt [11, 22, 33, 23, 13, 12]", "engineering constants", "symmetry class: cubic", "hs_upper"):
        assert word in text, word
    d = json.loads(out.read_text())
    assert np.array(d["C"]).shape == (6, 6) and d["dim"] == 3
    assert set(d["engineering"]) == {"E1", "E2", "E3", "nu12", "nu13", "nu23", "G23", "G13", "G12"}
    assert d["symmetry"]["class"] == "cubic" and d["symmetry"]["tolerance"] > 0
    assert d["inputs"]["mesh"]["sha256"] and len(d["inputs"]["mesh"]["lengths"]) == 3
    assert "TYPE=ENGINEERING CONSTANTS" in card.read_text()
    assert main(["elastic", "--mesh", str(MESHES / "laminate_90.msh"), "--card", str(tmp_path / "x.inp")]) == 2
