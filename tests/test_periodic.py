"""PeriodicMap: pairing, corners, prolongation, affine exactness, periodic fluctuation, 2 ranks."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401
import dolfinx

from mpi_elastic import edge_periodicity_error, gmsh_square, load_msh
from rvehom.elastic import homogenise, periodic_fields
from rvehom.errors import MeshCheckError
from rvehom.materials import MaterialSet, ceramic
from rvehom.periodic import PeriodicMap, box_rve

SIDE = 0.0204
E_MACRO = np.array([[1.3e-3, 0.4e-3], [0.4e-3, -0.7e-3]])


@pytest.fixture(scope="module")
def tile_msh(tmp_path_factory):
    """Unstructured periodic cell with a tilted ceramic tile in polymer."""
    return gmsh_square(tmp_path_factory.mktemp("m") / "tile.msh", side=SIDE, tile=0.6, tilt=0.3)


@pytest.fixture(scope="module")
def plain_msh(tmp_path_factory):
    """Unstructured periodic single-material cell."""
    return gmsh_square(tmp_path_factory.mktemp("m") / "plain.msh", side=SIDE, tile=0.0)


def _space(rve, degree):
    return dolfinx.fem.functionspace(rve.mesh, ("Lagrange", degree, (2,)))


@pytest.mark.parametrize("degree", [1, 2])
def test_pairing_counts_and_corners(degree):
    nx, ny = 5, 4
    rve = box_rve((nx, ny), lengths=(0.03, 0.02), x0=(0.01, -0.005))
    V = _space(rve, degree)
    pm = PeriodicMap(V, rve)
    N = V.dofmap.index_map.size_global
    n_right, n_top = degree * ny + 1, degree * nx + 1
    # right and top node rows are slaves; the top-right corner is counted once
    assert pm.n_slaves_global == n_right + n_top - 1
    assert pm.n_reduced_global == N - pm.n_slaves_global == (degree * nx) * (degree * ny)
    # every full row holds exactly one unit entry
    rs = pm.P.createVecLeft()
    one = pm.create_reduced_vec()
    one.set(1.0)
    pm.P.mult(one, rs)
    assert np.allclose(rs.getArray(), 1.0)
    # all four corners share one master, the lower-left corner
    X = V.tabulate_dof_coordinates()[:, :2]
    x0, L = np.array(rve.x0), np.array(rve.lengths)
    corners = [x0, x0 + [L[0], 0], x0 + [0, L[1]], x0 + L]
    idx = [np.flatnonzero(np.linalg.norm(X - c, axis=1) < 1e-12)[0] for c in corners]
    masters = {int(pm.master_of[i]) for i in idx}
    glob = V.dofmap.index_map.local_to_global(np.array(idx, dtype=np.int32))
    assert masters == {int(glob[0])}
    assert pm.max_mismatch < 1e-15


def test_lump_conserves_mass():
    rve = box_rve((6, 6))
    V = _space(rve, 2)
    pm = PeriodicMap(V, rve)
    m = pm.P.createVecLeft()
    m.setArray(np.random.default_rng(0).uniform(1, 2, m.getLocalSize()))
    mr = pm.lump(m)
    assert mr.sum() == pytest.approx(m.sum(), rel=1e-14)
    assert mr.min()[1] > 0


def test_non_periodic_mesh_is_rejected():
    rve = box_rve((4, 4))
    x = rve.mesh.geometry.x
    k = np.flatnonzero((np.abs(x[:, 0] - SIDE) < 1e-12) & (x[:, 1] > 0.3 * SIDE) & (x[:, 1] < 0.7 * SIDE))[0]
    x[k, 1] += 0.01 * SIDE
    with pytest.raises(MeshCheckError, match="no periodic image"):
        PeriodicMap(_space(rve, 1), rve)


@pytest.mark.parametrize("degree", [1, 2])
def test_homogeneous_cell_gives_exact_affine_field(plain_msh, degree):
    rve = load_msh(plain_msh)
    hom = MaterialSet(ceramic(), ceramic())
    out = periodic_fields(rve, [E_MACRO, np.zeros((2, 2))], hom, degree)
    u = out[0]["u"]
    V = u.function_space
    X = V.tabulate_dof_coordinates()[:, :2]
    U = u.x.array.reshape(-1, 2)
    aff = X @ E_MACRO.T
    scale = np.abs(E_MACRO).max() * SIDE
    assert np.abs(U - aff).max() / scale < 1e-13
    assert np.allclose(out[0]["eps"], [E_MACRO[0, 0], E_MACRO[1, 1], 2 * E_MACRO[0, 1]], rtol=0, atol=1e-15)
    C = ceramic().C_plane_strain()
    s_exp = C @ np.array([E_MACRO[0, 0], E_MACRO[1, 1], 2 * E_MACRO[0, 1]])
    assert np.allclose(out[0]["sigma"], s_exp, rtol=1e-12, atol=1e-12 * np.abs(s_exp).max())
    # zero macro strain: zero field, zero average stress
    assert np.abs(out[1]["u"].x.array).max() == 0.0
    assert np.abs(out[1]["sigma"]).max() == 0.0


def test_fluctuation_is_periodic_on_opposite_edges(tile_msh):
    rve = load_msh(tile_msh)
    out = periodic_fields(rve, [E_MACRO], degree=2)
    scale = np.abs(E_MACRO).max() * SIDE
    assert edge_periodicity_error(out[0]["u"], rve) / scale < 1e-13
    # the averaged strain is the imposed one, the fluctuation is not trivial
    assert np.allclose(out[0]["eps"], [E_MACRO[0, 0], E_MACRO[1, 1], 2 * E_MACRO[0, 1]], atol=1e-15)
    V = out[0]["u"].function_space
    X = V.tabulate_dof_coordinates()[:, :2]
    w = out[0]["u"].x.array.reshape(-1, 2) - X @ E_MACRO.T
    assert np.abs(w).max() / scale > 1e-3


def test_two_ranks_same_C_and_periodic(tile_msh, mpi, tmp_path):
    rve = load_msh(tile_msh)
    serial = homogenise(rve)
    out = tmp_path / "r2.json"
    mpi(2, ["tests/mpi_elastic.py", tile_msh, str(out)], timeout=180)
    d = json.loads(out.read_text())
    assert d["ranks"] == 2
    assert d["checks"]["n_offrank_pairs"] > 0  # some slave/master pairs live on different ranks
    C2 = np.array(d["C"])
    assert np.abs(C2 - serial.C).max() / np.abs(serial.C).max() < 1e-10
    assert d["edge_periodicity_error_m"] < 1e-15


@pytest.mark.parametrize("bc", ["periodic", "traction"])
def test_two_ranks_P2(tile_msh, mpi, tmp_path, bc):
    rve = load_msh(tile_msh)
    serial = homogenise(rve, bc=bc, degree=2)
    out = tmp_path / "r2.json"
    mpi(2, ["tests/mpi_elastic.py", tile_msh, str(out), "--degree", "2", "--bc", bc], timeout=180)
    d = json.loads(out.read_text())
    assert np.abs(np.array(d["C"]) - serial.C).max() / np.abs(serial.C).max() < 1e-10
    if bc == "periodic":
        assert d["edge_periodicity_error_m"] < 1e-15
