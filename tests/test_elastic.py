"""Implicit homogenisation cross-checks of C*, E*, nu* on the committed meshes."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401
import dolfinx

from conftest import MESHES
from mpi_elastic import load_msh
from rvehom import bounds
from rvehom.elastic import BC_KINDS, homogenise
from rvehom.errors import InputError
from rvehom.materials import MaterialSet, ceramic, polymer
from rvehom.periodic import box_rve

ALL_MESHES = sorted(p.name for p in MESHES.glob("*.msh"))
CONFIG_95 = ["rectangular_95.msh", "diamond_95.msh", "hexagonal_95.msh", "pellets_70.msh"]
SIDE = 0.0204

_cache = {}


def rve_of(name):
    """Load a committed mesh once per test session (rvehom.mesh.load, with its checks)."""
    if name not in _cache:
        _cache[name] = load_msh(MESHES / name, project_loader=True)
    return _cache[name]


def result(name, bc="periodic", **kw):
    """Homogenise a committed mesh once per option set."""
    key = (name, bc, tuple(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = homogenise(rve_of(name), bc=bc, **kw)
    return _cache[key]


def test_committed_meshes_present():
    for name in ("rectangular_95.msh", "laminate_95.msh", "hexagonal_95.msh"):
        assert (MESHES / name).exists(), name


@pytest.mark.parametrize("name", ALL_MESHES)
def test_single_material_cell_returns_its_E_nu(name):
    m = polymer(E=70e9, nu=0.3)
    r = homogenise(rve_of(name), MaterialSet(m, m))
    assert r.E_star == pytest.approx(m.E, rel=1e-10)
    assert r.nu_star == pytest.approx(m.nu, rel=1e-10)
    assert np.allclose(r.C, m.C_plane_strain(), rtol=0, atol=1e-10 * m.E)


@pytest.mark.parametrize("bc", BC_KINDS)
@pytest.mark.parametrize("degree", [1, 2])
def test_single_material_every_bc_kind(bc, degree):
    m = ceramic()
    r = homogenise(rve_of("hexagonal_90.msh"), MaterialSet(m, m), bc=bc, degree=degree)
    assert r.E_star == pytest.approx(m.E, rel=1e-10)
    assert r.nu_star == pytest.approx(m.nu, rel=1e-10)


def _layer_normal(rve) -> int:
    """Axis normal to the laminate's layers: polymer cells leave gaps along it, not across it."""
    mid = dolfinx.mesh.compute_midpoints(rve.mesh, 2, rve.cell_tags.find(2))[:, :2]
    x0, L = np.asarray(rve.x0), np.asarray(rve.lengths)
    empty = [np.sum(np.histogram(mid[:, k], bins=40, range=(x0[k], x0[k] + L[k]))[0] == 0) for k in (0, 1)]
    return int(np.argmax(empty))


@pytest.mark.parametrize("name", ["laminate_90.msh", "laminate_95.msh", "laminate_99.msh"])
def test_laminate_matches_exact_C(name):
    r = result(name)
    n = _layer_normal(rve_of(name))
    exact = bounds.laminate_C(ceramic(), polymer(), r.vf, normal=n)
    assert np.abs(r.C - exact).max() / np.abs(exact).max() < 1e-8
    # anisotropy is reported: the laminate is far from square-symmetric
    assert abs(r.anisotropy["C22_over_C11"] - exact[1, 1] / exact[0, 0]) < 1e-8


@pytest.mark.parametrize("name", ["hexagonal_90.msh", "hexagonal_95.msh", "hexagonal_99.msh",
                                  "rectangular_95.msh", "pellets_70.msh"])
def test_periodic_E_inside_HS_bounds(name):
    # the hexagonal cell is isotropic in the plane: the 2D HS bounds are rigorous for it
    r = result(name)
    assert r.bounds["hs_lower"]["E"] < r.E_star < r.bounds["hs_upper"]["E"]
    assert r.bounds["reuss"]["E"] < r.E_star < r.bounds["voigt"]["E"]


@pytest.mark.parametrize("name", CONFIG_95 + ["laminate_95.msh"])
def test_periodic_bulk_modulus_inside_HS_bounds(name):
    # E* from C11, C12 alone is not bounded for anisotropic cells (diamond: soft C11, stiff
    # C66; laminate); the response to equibiaxial strain (2D bulk modulus) is
    r = result(name)
    lo, hi = bounds.hashin_shtrikman(ceramic(), polymer(), r.vf)
    k = r.C[:2, :2].sum() / 4
    assert lo.C[:2, :2].sum() / 4 < k < hi.C[:2, :2].sum() / 4


@pytest.mark.parametrize("name", CONFIG_95 + ["laminate_95.msh"])
def test_kinematic_periodic_traction_ordering(name):
    kin, per, tra = (result(name, bc) for bc in ("kinematic", "periodic", "traction"))
    scale = np.abs(per.C).max()
    # the stiffness matrices are ordered in the energy (positive semidefinite) sense
    assert np.linalg.eigvalsh(kin.C - per.C).min() > -1e-10 * scale
    assert np.linalg.eigvalsh(per.C - tra.C).min() > -1e-10 * scale
    assert kin.C[0, 0] > per.C[0, 0] > tra.C[0, 0]
    if not name.startswith("laminate"):
        # E* (C11, C12 only) inherits the order for these nearly isotropic cells; for the
        # strongly anisotropic laminate it need not (E* uses C11 and C12 only), so it is not asserted there
        assert kin.E_star > per.E_star > tra.E_star


@pytest.mark.parametrize("bc", ["periodic", "kinematic", "traction"])
def test_C_is_symmetric(bc):
    r = result("hexagonal_95.msh", bc)
    assert np.abs(r.C - r.C.T).max() / np.abs(r.C).max() < 1e-10
    assert max(r.residuals) < 1e-10


def test_square_symmetric_cell_C11_equals_C22():
    # a structured mesh with crossed diagonals is exactly symmetric under a 90 degree rotation
    tile = lambda m: (np.abs(m[0] - SIDE / 2) < 0.45 * SIDE) & (np.abs(m[1] - SIDE / 2) < 0.45 * SIDE)
    r = homogenise(box_rve((20, 20), ceramic=tile, diagonal="crossed"))
    assert abs(r.C[0, 0] - r.C[1, 1]) / r.C[0, 0] < 1e-12
    assert abs(r.anisotropy["E_star_22"] / r.E_star - 1) < 1e-12
    # the committed (unstructured) square cells to discretisation accuracy
    for name in ("rectangular_95.msh", "diamond_95.msh"):
        q = result(name)
        assert abs(q.C[0, 0] - q.C[1, 1]) / q.C[0, 0] < 1e-3


def test_simplified_matches_periodic_on_mirror_symmetric_cell():
    per, sim = result("rectangular_95.msh"), result("rectangular_95.msh", "simplified")
    assert sim.E_star == pytest.approx(per.E_star, rel=1e-3)
    assert sim.nu_star == pytest.approx(per.nu_star, rel=1e-3)
    assert np.isnan(sim.C[2, 2])  # no shear case in the paper's method
    d = sim.to_dict()
    assert d["C"][2][2] is None
    json.dumps(d)


def test_iterative_equals_direct():
    d, i = result("hexagonal_95.msh"), result("hexagonal_95.msh", solver="iterative")
    assert np.abs(d.C - i.C).max() / np.abs(d.C).max() < 1e-8
    assert all(it > 1 for it in i.checks["iterations"])


@pytest.mark.parametrize("name", ["rectangular_95.msh", "hexagonal_95.msh"])
def test_one_vs_two_ranks_same_C(name, mpi, tmp_path):
    serial = result(name)
    out = tmp_path / "r.json"
    mpi(2, ["tests/mpi_elastic.py", str(MESHES / name), str(out), "--project-loader"], timeout=180)
    d = json.loads(out.read_text())
    assert d["ranks"] == 2
    assert np.abs(np.array(d["C"]) - serial.C).max() / np.abs(serial.C).max() < 1e-10


def test_P2_and_finer_P1_converge_with_observed_order():
    tile = lambda m: (np.abs(m[0] - SIDE / 2) < 0.375 * SIDE) & (np.abs(m[1] - SIDE / 2) < 0.375 * SIDE)
    E = {}
    for deg, ns in ((1, (8, 16, 32)), (2, (8, 16, 32))):
        E[deg] = np.array([homogenise(box_rve((n, n), ceramic=tile, diagonal="crossed"), degree=deg).E_star
                           for n in ns])
    ext, order = {}, {}
    for deg, e in E.items():
        d = np.diff(e)
        assert np.all(d < 0)  # monotone convergence from above (stiffer on coarse meshes)
        order[deg] = np.log2(d[0] / d[1])
        ext[deg] = e[-1] + d[-1] / (2 ** order[deg] - 1)  # Richardson
    # re-entrant tile corners limit the order below 2 for both P1 and P2
    assert 1.0 < order[1] < 2.2 and 1.0 < order[2] < 2.2, order
    assert abs(ext[1] / ext[2] - 1) < 2e-4
    assert abs(E[2][1] - ext[2]) < abs(E[1][1] - ext[2])  # P2 more accurate on the same mesh


def test_bad_options():
    rve = box_rve((2, 2))
    with pytest.raises(InputError, match="bc"):
        homogenise(rve, bc="mixed")
    with pytest.raises(InputError, match="degree"):
        homogenise(rve, degree=3)
    with pytest.raises(InputError, match="solver"):
        homogenise(rve, solver="cholesky")


def test_result_json_schema(tmp_path):
    from rvehom.provenance import write_json
    r = result("rectangular_95.msh")
    d = r.to_dict()
    for k in ("C", "E_star", "nu_star", "bc", "degree", "solver", "ndofs", "ranks", "timings",
              "bounds", "anisotropy", "inputs"):
        assert k in d, k
    for k in ("assemble_s", "solve_s", "total_s"):
        assert d["timings"][k] >= 0
    for k in ("rule_of_mixtures", "voigt", "reuss", "hs_lower", "hs_upper"):
        assert set(d["bounds"][k]) >= {"E", "nu"}
    assert d["inputs"]["mesh"]["sha256"] and d["inputs"]["mesh"]["file"].endswith("rectangular_95.msh")
    json.loads(write_json(tmp_path / "r.json", d).read_text())


def test_command_line_writes_json(tmp_path, capsys):
    from rvehom.cli import main
    out = tmp_path / "e.json"
    assert main(["elastic", "--mesh", str(MESHES / "rectangular_95.msh"), "--bc", "kinematic",
                 "--polymer-E", "30e9", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["bc"] == "kinematic" and d["inputs"]["materials"]["polymer"]["E"] == 30e9
    assert d["inputs"]["mesh"]["sha256"]
    assert "E* =" in capsys.readouterr().out
    assert main(["elastic", "--config", "rectangular"]) == 2  # --vf missing: a clear error


@pytest.mark.filterwarnings("ignore")
def test_sfepy_peer_gives_the_same_C(tmp_path):
    """Optional (benchmark extra): sfepy's periodic HomogenizationApp on the same mesh."""
    pytest.importorskip("sfepy")
    import sys
    sys.path.insert(0, str(MESHES.parent / "bench"))
    from sfepy_periodic import sfepy_C
    Cs, _ = sfepy_C(MESHES / "hexagonal_90.msh", MaterialSet(), tmp_path)
    C = result("hexagonal_90.msh").C
    assert np.abs(C - Cs).max() / np.abs(Cs).max() < 1e-8


def test_hexagonal_cell_is_isotropic_in_plane():
    # six-fold symmetry: C11 = C22 and C66 = (C11 - C12)/2 up to discretisation error
    a = result("hexagonal_95.msh").anisotropy
    assert abs(a["C22_over_C11"] - 1) < 3e-3
    assert abs(a["shear_ratio"] - 1) < 3e-3
