"""3D PeriodicMap: face/edge/corner orbits to one master, counts, P, affine exactness, periodic fluctuation."""

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401
import dolfinx

from rvehom.elastic import periodic_fields
from rvehom.errors import InputError, MeshCheckError
from rvehom.materials import MaterialSet, ceramic
from rvehom.periodic import PeriodicMap, box_rve

L3 = (0.03, 0.02, 0.025)
X0 = (0.01, -0.005, 0.002)
E_MACRO = np.array([[1.3e-3, 0.4e-3, -0.2e-3], [0.4e-3, -0.7e-3, 0.3e-3], [-0.2e-3, 0.3e-3, 0.5e-3]])


def _space(rve, degree):
    return dolfinx.fem.functionspace(rve.mesh, ("Lagrange", degree, (3,)))


def _orbit_masters(pm, X, x0, L, point_sets):
    """Master global index of the local nodes at each group of points (all must exist locally)."""
    out = []
    for pts in point_sets:
        idx = [int(np.flatnonzero(np.linalg.norm(X - p, axis=1) < 1e-12)[0]) for p in pts]
        out.append({int(pm.master_of[i]) for i in idx})
    return out


@pytest.mark.parametrize("degree", [1, 2])
def test_counts_and_every_orbit_has_one_master(degree):
    n = (3, 2, 4)
    rve = box_rve(n, lengths=L3, x0=X0)
    V = _space(rve, degree)
    pm = PeriodicMap(V, rve)
    m = [degree * k for k in n]
    N = V.dofmap.index_map.size_global
    assert N == np.prod([k + 1 for k in m])
    assert pm.n_reduced_global == np.prod(m)
    assert pm.n_slaves_global == N - np.prod(m)
    X = V.tabulate_dof_coordinates()
    x0, L = np.array(X0), np.array(L3)
    e = np.eye(3)
    corners = [x0 + L * np.array(c) for c in np.ndindex(2, 2, 2)]
    # an x-edge node (interior of the edge, on the y and z sides): its four copies
    p = x0 + np.array([L[0] / n[0], 0, 0])
    xedge = [p + a * L[1] * e[1] + b * L[2] * e[2] for a in (0, 1) for b in (0, 1)]
    # a z-face node (interior of the face) and its image
    q = x0 + np.array([L[0] / n[0], L[1] / n[1], 0])
    zface = [q, q + L[2] * e[2]]
    glob = V.dofmap.index_map.local_to_global(np.arange(len(X), dtype=np.int32))
    masters = _orbit_masters(pm, X, x0, L, [corners, xedge, zface])
    assert all(len(s) == 1 for s in masters)
    # the master of every orbit is the copy on no high side, and masters are their own masters
    for pts, s in zip([corners, xedge, zface], masters):
        k = int(np.flatnonzero(np.linalg.norm(X - pts[0], axis=1) < 1e-12)[0])
        assert s == {int(glob[k])}
        assert pm.master_of[k] == glob[k] and not pm.is_slave[k]
    own = pm.master_of != glob
    assert np.all(np.isin(pm.master_of[own], glob[~pm.is_slave]))  # no chains: masters are independent
    rs = pm.P.createVecLeft()
    one = pm.create_reduced_vec()
    one.set(1.0)
    pm.P.mult(one, rs)
    assert np.allclose(rs.getArray(), 1.0)
    assert pm.bs == 3 and pm.max_mismatch < 1e-15
    assert len(pm.rigid_modes().getVecs()) == 6


def test_non_periodic_3d_mesh_is_rejected():
    rve = box_rve((3, 3, 3), lengths=L3)
    x = rve.mesh.geometry.x
    k = np.flatnonzero((np.abs(x[:, 2] - L3[2]) < 1e-12) & (x[:, 0] > 0.2 * L3[0]) & (x[:, 0] < 0.8 * L3[0])
                       & (x[:, 1] > 0.2 * L3[1]) & (x[:, 1] < 0.8 * L3[1]))[0]
    x[k, 0] += 0.01 * L3[0]
    with pytest.raises(MeshCheckError, match="no periodic image"):
        PeriodicMap(_space(rve, 1), rve)


def test_block_size_must_match_dimension():
    rve = box_rve((2, 2, 2), lengths=L3)
    V = dolfinx.fem.functionspace(rve.mesh, ("Lagrange", 1, (2,)))
    with pytest.raises(InputError, match="block size"):
        PeriodicMap(V, rve)


@pytest.mark.parametrize("degree", [1, 2])
def test_homogeneous_cell_gives_exact_affine_field(degree):
    rve = box_rve((3, 3, 2), lengths=L3, x0=X0)
    out = periodic_fields(rve, [E_MACRO, np.zeros((3, 3))], MaterialSet(ceramic(), ceramic()), degree)
    u = out[0]["u"]
    X = u.function_space.tabulate_dof_coordinates()
    aff = (X - np.array(X0)) @ E_MACRO.T
    scale = np.abs(E_MACRO).max() * max(L3)
    assert np.abs(u.x.array.reshape(-1, 3) - aff).max() / scale < 1e-13
    voigt = [E_MACRO[0, 0], E_MACRO[1, 1], E_MACRO[2, 2], 2 * E_MACRO[1, 2], 2 * E_MACRO[0, 2], 2 * E_MACRO[0, 1]]
    assert np.allclose(out[0]["eps"], voigt, rtol=0, atol=1e-15)
    assert np.abs(out[1]["u"].x.array).max() == 0.0


def face_periodicity_error(u, x0, L) -> float:
    """max over the three face pairs of |(u(high) - u(low)) - its mean| for matched nodes (m)."""
    X = u.function_space.tabulate_dof_coordinates()
    U = u.x.array.reshape(-1, 3)
    tol = 1e-9 * max(L)
    err = 0.0
    for ax in range(3):
        lo = np.flatnonzero(np.abs(X[:, ax] - x0[ax]) < tol)
        hi = np.flatnonzero(np.abs(X[:, ax] - x0[ax] - L[ax]) < tol)
        key = lambda i: np.round(np.delete(X[i], ax, axis=1) / tol).astype(np.int64)
        klo, khi = key(lo), key(hi)
        olo, ohi = np.lexsort(klo.T), np.lexsort(khi.T)
        assert len(lo) == len(hi) and np.array_equal(klo[olo], khi[ohi])
        jump = U[hi[ohi]] - U[lo[olo]]
        err = max(err, float(np.abs(jump - jump[0]).max()))
    return err


def test_fluctuation_is_periodic_on_every_face_pair_P2():
    x0, L = np.zeros(3), np.array([0.02, 0.02, 0.02])
    inclusion = lambda m: np.linalg.norm(m.T - [0.012, 0.009, 0.011], axis=1) < 0.006
    rve = box_rve((6, 6, 6), lengths=tuple(L), ceramic=inclusion)
    out = periodic_fields(rve, [E_MACRO], degree=2)
    u = out[0]["u"]
    scale = np.abs(E_MACRO).max() * L.max()
    assert face_periodicity_error(u, x0, L) / scale < 1e-13
    X = u.function_space.tabulate_dof_coordinates()
    w = u.x.array.reshape(-1, 3) - X @ E_MACRO.T
    assert np.abs(w).max() / scale > 1e-3  # a real fluctuation
