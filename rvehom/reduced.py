"""The periodic reduced operator assembled directly, and CG stopped on the energy (C*) error.

Two pieces of the periodic elastic solve (rvehom.elastic._run_periodic), SI units:

``ReducedSystem(a, pm)``
    Assembles the bilinear form ``a`` into DOLFINx's own CSR matrix (blocked, each rank's cell
    contributions with their ghost rows, before any accumulation), then maps every 3x3 (2x2)
    node block through the periodic map's ``reduced_of`` and sums the blocks that land on the
    same reduced (row, column) pair: this *is* P^T K P (P has one unit entry per full row), built
    without PETSc's MatSetValues (3/4 of a PETSc assembly's time at 330k dofs) and without the
    symbolic MatPtAP. Rows whose reduced node another rank owns are sent to it (one alltoall).
    ``A`` is the reduced PETSc AIJ matrix (block size gdim); ``rhs(E)`` gives -P^T K u_E for the
    affine fields u_E = E (x - x0) from the local blocks (no full K in PETSc); ``voigt_energy``
    the products u_Ei^T K u_Ej (= V <C>_ij, the Voigt average).

``energy_cg(A, pc, b, tol, energy0)``
    Preconditioned CG from x = 0 that stops on the error of the energy. For the periodic cell
    problem the discrete energy of u = u_E + P w is a(u, u) = u_E^T K u_E - 2 b.w + w^T A w; at
    the k-th iterate it exceeds the converged one by exactly ||w - w_k||_A^2, and C*_jj = a(u, u)
    / V: so the error of C*_jj is the squared A-norm error, quadratic in the solution error.
    CG gives ||w - w_k||_A^2 = sum_{i >= k} alpha_i gamma_i (gamma_i = r_i . z_i), whose tail is
    estimated from the last computed term and the largest of the last three ratios of
    consecutive terms (geometric tail); the solve stops when that estimate is below ``tol``
    times the current energy a(u_k, u_k). With the energy form C*_ij = a(u_i, u_j) / V the
    off-diagonal errors a(e_i, e_j) / V are bounded by sqrt(err_ii err_jj) (Cauchy-Schwarz), so
    the relative algebraic error of the whole C* is about ``tol`` (measured: bench/RESULTS.md
    "3D elastic", docs/3d.md).
"""

from __future__ import annotations

import time

import numpy as np

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
from mpi4py import MPI
from petsc4py import PETSc

from .errors import SimulationError


def _merge_blocks(k0: np.ndarray, b0: np.ndarray, k1: np.ndarray, b1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique (k0, b0) plus (k1, b1) (any order, repeats allowed): the sums per key; the
    few received blocks are added to b0 in place (b0 is changed) or inserted (no re-sort)."""
    k1, b1 = _sum_blocks(k1, b1)
    if len(k0) == 0:
        return k1, b1
    j = np.searchsorted(k0, k1)
    hit = (j < len(k0)) & (k0[np.minimum(j, len(k0) - 1)] == k1)
    b0[j[hit]] += b1[hit]          # in place: b0 is the caller's temporary
    new = ~hit
    return np.insert(k0, j[new], k1[new]), np.insert(b0, j[new], b1[new], axis=0)


def _sum_blocks(keys: np.ndarray, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique keys and the sums of the blocks (n, bs*bs) sharing each key."""
    if len(keys) == 0:
        return keys, blocks
    order = np.argsort(keys, kind="stable")
    k, b = keys[order], blocks[order]
    first = np.concatenate(([True], k[1:] != k[:-1]))
    if first.all():
        return k, b
    out = b[first]
    rest = ~first
    np.add.at(out, np.cumsum(first)[rest] - 1, b[rest])
    return k[first], out


class ReducedSystem:
    """P^T K P of the bilinear form ``a`` on V (blocked vector Lagrange) for a PeriodicMap ``pm``."""

    def __init__(self, a, pm, keep_block: bool = False):
        comm = pm.comm
        self.comm, self.pm, self.bs = comm, pm, pm.bs
        bs = pm.bs
        self.times: dict = {}
        t = time.perf_counter()
        M = dolfinx.fem.create_matrix(a)
        t = self._tick("sparsity_s", t)
        dolfinx.fem.assemble_matrix(M, a)
        t = self._tick("local_assembly_s", t)
        self._M = M                       # keeps the arrays the scipy view shares alive
        self.K_local = M.to_scipy(ghosted=True)   # this rank's cell contributions, local numbering
        indptr, cols = self.K_local.indptr, self.K_local.indices
        n_loc = len(indptr) - 1
        red = np.asarray(pm.reduced_of, dtype=np.int64)[:n_loc]
        n_v = pm.V.dofmap.index_map.size_local + pm.V.dofmap.index_map.num_ghosts
        if n_loc != n_v:
            raise SimulationError(f"internal: {n_loc} matrix rows for {n_v} local nodes")
        self._col_v = self._column_map(M, pm.V)    # matrix column -> V's local node (-1: not local to V)
        col_red = np.where(self._col_v >= 0, red[np.maximum(self._col_v, 0)], -1)
        rows = np.repeat(np.arange(n_loc, dtype=np.int64), np.diff(indptr))
        R, Cc = red[rows], col_red[cols]
        data = self.K_local.data.reshape(-1, bs * bs)
        if (Cc < 0).any():   # columns the pattern holds for other ranks' rows: no local values
            if np.abs(data[Cc < 0]).max() > 0:
                raise SimulationError("internal: a local matrix entry in a column outside this rank's nodes")
            keep = Cc >= 0
            R, Cc, data = R[keep], Cc[keep], data[keep]
        N = np.int64(pm.n_reduced_global)
        keys, blocks = _sum_blocks(R * N + Cc, data)
        t = self._tick("reduce_s", t)
        # send the rows another rank owns (ghost rows, slaves whose master is off-rank)
        lo, hi = pm.reduced_range
        if comm.size > 1:
            # keys are sorted by reduced row and each rank owns a contiguous row range: slices
            starts = np.array(comm.allgather(lo) + [N], dtype=np.int64)
            cut = np.searchsorted(keys, starts * N)
            out = [(keys[cut[p]:cut[p + 1]], blocks[cut[p]:cut[p + 1]]) if p != comm.rank else None
                   for p in range(comm.size)]
            got = [g for g in comm.alltoall(out) if g is not None]
            me = slice(cut[comm.rank], cut[comm.rank + 1])
            keys, blocks = _merge_blocks(keys[me], blocks[me], np.concatenate([g[0] for g in got]),
                                         np.concatenate([g[1] for g in got]))
        t = self._tick("exchange_s", t)
        brow = keys // N - lo             # local reduced block row (sorted)
        bcol = (keys % N).astype(PETSc.IntType)   # global reduced block column
        n_own = hi - lo
        bptr = np.zeros(n_own + 1, dtype=PETSc.IntType)
        bptr[1:] = np.cumsum(np.bincount(brow, minlength=n_own))
        nr, Ng = bs * n_own, bs * int(N)
        B = PETSc.Mat().createBAIJ(size=((nr, Ng), (nr, Ng)), bsize=bs, csr=(bptr, bcol, blocks.ravel()), comm=comm)
        B.assemble()
        if keep_block:                    # a block (BAIJ) copy for fast products, and the AIJ for GAMG
            A = PETSc.Mat()
            B.convert("aij", out=A)
            self.B = B
        else:
            A = B.convert("aij")          # in place
            self.B = None
        self.A = A
        self._tick("petsc_matrix_s", t)

    def _tick(self, name: str, t0: float) -> float:
        """Record the seconds since t0 under name (this rank); returns now."""
        t = time.perf_counter()
        self.times[name] = t - t0
        return t

    @staticmethod
    def _column_map(M, V) -> np.ndarray:
        """V's local node of every local column of M (the matrix's column map extends V's ghosts
        by the columns of other ranks' rows); -1 for a column that is not one of V's local nodes."""
        cmap, vmap = M.index_map(1), V.dofmap.index_map
        nc = cmap.size_local + cmap.num_ghosts
        n_loc = vmap.size_local + vmap.num_ghosts
        if nc == n_loc and np.array_equal(cmap.ghosts, vmap.ghosts):
            return np.arange(nc, dtype=np.int64)
        gc = cmap.local_to_global(np.arange(nc, dtype=np.int32)).astype(np.int64)
        gv = vmap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
        order = np.argsort(gv)
        j = np.clip(np.searchsorted(gv[order], gc), 0, n_loc - 1)
        hit = gv[order][j] == gc
        out = np.full(nc, -1, dtype=np.int64)
        out[hit] = order[j[hit]]
        return out

    def affine_local(self, E: np.ndarray) -> np.ndarray:
        """u_E = E (x - x0) at the local matrix columns (V's local nodes; 0 at the columns of other
        ranks' rows, whose local entries are zero), flattened (bs per node), m."""
        pm, bs = self.pm, self.bs
        if not hasattr(self, "_Xc"):
            X = pm.V.tabulate_dof_coordinates()[:, :bs] - pm.x0[None, :]
            v = self._col_v
            self._Xc = np.where((v >= 0)[:, None], X[np.maximum(v, 0)], 0.0)
        return (self._Xc @ np.asarray(E, float).T).ravel()

    def rhs(self, E: np.ndarray) -> tuple[PETSc.Vec, np.ndarray]:
        """-P^T K u_E (reduced PETSc Vec) and this rank's local K u_E contributions."""
        ku = self.K_local @ self.affine_local(E)
        return self.reduce_local(-ku), ku

    def reduce_local(self, y_local: np.ndarray) -> PETSc.Vec:
        """P^T of a vector given as this rank's local contributions (owned and ghost rows)."""
        pm, bs = self.pm, self.bs
        b = pm.create_reduced_vec()
        idx = (bs * np.asarray(pm.reduced_of[: len(y_local) // bs], np.int64)[:, None] + np.arange(bs)).ravel()
        b.setValues(idx.astype(PETSc.IntType), y_local, addv=PETSc.InsertMode.ADD_VALUES)
        b.assemble()
        return b

    def voigt_energy(self, strains) -> np.ndarray:
        """u_Ei^T K u_Ej over the whole cell (sum of every rank's cell contributions), J/m^0 per unit
        strains: the cell volume times the Voigt average <C>_ij."""
        U = np.array([self.affine_local(E) for E in strains]).T            # at the columns
        X = self.pm.V.tabulate_dof_coordinates()[: self.K_local.shape[0] // self.bs, :self.bs] - self.pm.x0[None, :]
        Ur = np.array([(X @ np.asarray(E, float).T).ravel() for E in strains]).T   # at the rows
        G = Ur.T @ (self.K_local @ U)
        return self.comm.allreduce(G, op=MPI.SUM)

    def release_local(self):
        """Drop this rank's local blocks (DOLFINx's CSR matrix): rhs and voigt_energy need them."""
        self._M = self.K_local = None

    def destroy(self):
        """Free the PETSc matrices."""
        self.A.destroy()
        if self.B is not None:
            self.B.destroy()


#: the largest ratio of consecutive energy terms taken as geometric (no estimate above it)
RATIO_CAP = 0.98


def energy_cg(A: PETSc.Mat, pc: PETSc.PC, b: PETSc.Vec, tol: float, energy0: float, max_it: int = 5000):
    """Preconditioned CG for A w = b from w = 0, stopped when the estimated A-norm error squared of
    w is below tol * (energy0 - 2 b.w + w^T A w) (the current energy of u_E + P w; energy0 =
    u_E^T K u_E). Returns (w, iterations, estimated relative energy error)."""
    x = b.duplicate()
    x.set(0.0)
    r = b.copy()
    z = b.duplicate()
    q = b.duplicate()
    pc.apply(r, z)
    p = z.copy()
    gamma = r.dot(z)
    wAw = 0.0                    # w_k^T A w_k = b . w_k (CG from 0): the sum of the terms so far
    terms: list[float] = []
    est = np.inf
    for k in range(1, max_it + 1):
        A.mult(p, q)
        pq = p.dot(q)
        if not pq > 0:
            raise SimulationError(f"energy CG: p.Ap = {pq:.3g} at iteration {k} (matrix or preconditioner not SPD)")
        alpha = gamma / pq
        x.axpy(alpha, p)
        r.axpy(-alpha, q)
        t = alpha * gamma
        wAw += t
        terms.append(t)
        energy = energy0 - wAw      # a(u_k, u_k) = energy0 - 2 b.w_k + w_k^T A w_k
        if len(terms) >= 4:
            rho = max(terms[-i] / terms[-i - 1] for i in (1, 2, 3))
            if rho < RATIO_CAP:
                est = terms[-1] * rho / (1.0 - rho) / abs(energy)
                if est <= tol:
                    return x, k, est
        pc.apply(r, z)
        gamma_new = r.dot(z)
        if gamma_new == 0.0:
            return x, k, 0.0
        p.aypx(gamma_new / gamma, z)
        gamma = gamma_new
    raise SimulationError(f"energy CG: no convergence in {max_it} iterations (estimated energy error {est:.3g})")
