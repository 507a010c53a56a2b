"""The periodic operator assembled directly (rvehom.reduced) and CG stopped on the energy error."""

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES

M3 = MESHES / "3d"


@pytest.mark.parametrize("args", [[], [str(M3 / "hexagonal_3d_80.msh")], [str(M3 / "laminate_3d_80.msh"), "2"]])
def test_reduced_system_equals_ptap_one_rank(args):
    """P^T K P, -P^T K u_E and u_E^T K u_E without PETSc's K: the same to round-off (box, P1, P2)."""
    import mpi_reduced
    assert mpi_reduced.main(args) == 0


def test_reduced_system_equals_ptap_two_ranks(mpi):
    """The same on 2 ranks, with periodic pairs split across ranks (ghost rows and off-rank masters
    are sent to their owners)."""
    r = mpi(2, ["tests/mpi_reduced.py", str(M3 / "hexagonal_3d_80.msh")], timeout=300)
    ok = [ln for ln in r.stdout.splitlines() if ln.startswith("OK")]
    assert ok and ok[0].split()[1] == "2" and int(ok[0].split()[2]) > 0


def test_energy_cg_estimate_and_energy():
    """energy_cg on an SPD system with a known solution: the energy a(u, u) = e0 - w.A w it tracks
    converges from above; the true squared A-norm error at the stop is below tol x energy (within
    a factor 3), the stop comes earlier for a looser tol; and a non-SPD operator is refused."""
    from petsc4py import PETSc

    from rvehom.errors import SimulationError
    from rvehom.reduced import energy_cg
    n = 400
    rng = np.random.default_rng(0)
    # a 1D Laplacian-like SPD matrix with a spread spectrum, Jacobi preconditioner
    d = 2.0 + rng.random(n)
    A = PETSc.Mat().createAIJ((n, n), nnz=3, comm=PETSc.COMM_SELF)
    for i in range(n):
        A[i, i] = d[i] * (1 + i)
        if i:
            A[i, i - 1] = A[i - 1, i] = -0.9 * min(d[i] * (1 + i), d[i - 1] * i) / 2
    A.assemble()
    pc = PETSc.PC().create(PETSc.COMM_SELF)
    pc.setOperators(A)
    pc.setType("jacobi")
    pc.setUp()
    b = A.createVecLeft()
    b.setArray(rng.standard_normal(n))
    x = b.duplicate()
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.solve(b, x)
    xAx = x.dot(b)
    e0 = 2.0 * xAx          # any affine energy above the fluctuation's: a(u, u) = e0 - xAx at the solution
    its = []
    for tol in (1e-4, 1e-8):
        w, k, est = energy_cg(A, pc, b, tol, e0)
        e = x.copy()
        e.axpy(-1.0, w)
        Ae = e.duplicate()
        A.mult(e, Ae)
        true = e.dot(Ae) / (e0 - xAx)
        assert est <= tol and true <= 3 * tol
        its.append(k)
    assert its[0] < its[1]
    N = A.copy()
    N.scale(-1.0)
    with pytest.raises(SimulationError):
        energy_cg(N, pc, b, 1e-8, e0)
