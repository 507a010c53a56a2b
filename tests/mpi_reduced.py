"""Under mpirun: rvehom.reduced.ReducedSystem equals K.ptap(P), -P^T K u_E and u_E^T K u_E on this
rank count (a committed 3D mesh with off-rank periodic pairs, or a tagged box). Prints OK."""

import sys

import numpy as np

import dolfinx_solver  # noqa: F401
import dolfinx
import dolfinx.fem.petsc
from mpi4py import MPI
from petsc4py import PETSc

from rvehom import elastic as el
from rvehom import mesh as rmesh
from rvehom.materials import MaterialSet
from rvehom.periodic import PeriodicMap, box_rve
from rvehom.reduced import ReducedSystem


def main(argv) -> int:
    comm = MPI.COMM_WORLD
    path = argv[0] if argv else None
    degree = int(argv[1]) if len(argv) > 1 else 1
    rve = rmesh.load(path) if path else box_rve((5, 4, 3), (0.01, 0.012, 0.008), ceramic=lambda m: m[0] < 0.005)
    cell = el._Cell(rve, MaterialSet(), degree)
    K = dolfinx.fem.petsc.assemble_matrix(cell.a)
    K.assemble()
    pm = PeriodicMap(cell.V, cell.rve, tol=cell.tol)
    A0 = K.ptap(pm.P)
    for keep in (False, True):
        rs = ReducedSystem(cell.a, pm, keep_block=keep)
        for M in [rs.A] + ([rs.B] if keep else []):
            D = A0.copy()
            D.axpy(-1.0, M if M.getType().endswith("aij") else _aij(M),
                   structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
            assert D.norm() <= 1e-14 * A0.norm(), (D.norm(), A0.norm())
        assert rs.A.getBlockSize() == cell.dim
        E = el.unit_tensors(cell.dim, 0.5)
        u = dolfinx.fem.Function(cell.V)
        Ku = K.createVecLeft()
        U = []
        for e in E:
            cell.affine(e, u)
            U.append(u.x.petsc_vec.copy())
            K.mult(u.x.petsc_vec, Ku)
            Ku.scale(-1.0)
            b0 = pm.reduce(Ku)
            b1, _ = rs.rhs(e)
            b1.axpy(-1.0, b0)
            # relative to |K u_E| (a case whose reduced load nearly cancels has a tiny |b0|)
            assert b1.norm() <= 1e-13 * Ku.norm(), (b1.norm(), Ku.norm())
        G0 = np.array([[U[i].dot(_mult(K, U[j])) for j in range(len(E))] for i in range(len(E))])
        G = rs.voigt_energy(E)
        assert np.abs(G - G0).max() <= 1e-13 * np.abs(G0).max()
        rs.destroy()
    if comm.rank == 0:
        print("OK", comm.size, pm.n_offrank_pairs_global, flush=True)
    return 0


def _mult(K, x):
    y = K.createVecLeft()
    K.mult(x, y)
    return y


def _aij(M):
    out = PETSc.Mat()
    M.convert("aij", out=out)
    return out


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
