"""Periodic reduction of a blocked vector Lagrange space (P1/P2, bs=2) on a rectangular RVE.

Written by hand with petsc4py: dolfinx_mpc/scifem cannot be built against the DOLFINx
wheel (no C++ headers), so the prolongation is ours. SI units (m).

API
---
``pm = PeriodicMap(V, rve, tol=None)``
    Pairs every node (dof coordinate, so P2 edge midpoints too) on the right edge with
    its image on the left edge, top with bottom, and maps all four corners *directly* to
    the lower-left corner. Works under MPI when a node and its image live on different
    ranks (boundary coordinates are gathered; matched with a KD-tree).

``pm.P`` : PETSc.Mat (MPI AIJ, bs=2)
    Prolongation full -> reduced: rows are V's global dofs (2*node + comp, the ordering of
    ``dolfinx.fem.petsc.assemble_matrix``), columns the reduced dofs. A slave row holds a
    single 1 in its master's column, every independent node maps to itself.
    Reduced system: ``A_r = K.ptap(P)`` (= P^T K P), ``b_r = P^T b``, ``u = P u_r``.

Sizes and maps (blocked: multiply by ``bs = 2`` for scalar dofs)
    ``n_reduced_global``   number of reduced *nodes* over all ranks
    ``n_reduced_local``    reduced nodes owned by this rank (contiguous range
                           ``reduced_range = (start, stop)`` in node numbering)
    ``reduced_of``         for each LOCAL node (owned+ghost) of V: GLOBAL reduced node index
                           of its master (itself if independent)
    ``master_of``          for each LOCAL node (owned+ghost): GLOBAL full node index of its
                           master (itself if independent)
    ``is_slave``           bool per LOCAL node: the node is an image (right/top edge)
    ``reduced_coordinates`` (n_reduced_local, 2) coordinates of the owned reduced nodes, m

Helpers
    ``create_reduced_vec()``     PETSc.Vec of reduced size (2*n_reduced_local local)
    ``reduce(b_full)``           P^T b (b_full: assembled, ghost contributions already added)
    ``expand(u_red, u_full)``    u_full = P u_red, then ghost values updated (Vec or Function)
    ``lump(m_full)``             diag(P^T M P) for a diagonal M given as its diagonal Vec:
                                 P^T M P stays diagonal (each full row has one entry), and its
                                 diagonal is P^T m; this is the reduced lumped mass.
    ``rigid_modes()``            near-null space vectors (2 translations + rotation) on the
                                 reduced space, for GAMG.
``box_rve(...)`` builds a tagged structured rectangle wrapped as an RVEMesh-like object (for
tests and development when no .msh is at hand).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
from mpi4py import MPI
from petsc4py import PETSc
from scipy.spatial import cKDTree

from .errors import InputError, MeshCheckError

#: default matching tolerance as a fraction of the smallest cell diameter
TOL_FRACTION_OF_H = 1e-4


def rve_box(rve, coords_local: np.ndarray, comm) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left corner x0 and side lengths (a, b) of the cell, m; from rve or the mesh bbox."""
    x0 = getattr(rve, "x0", None)
    lengths = getattr(rve, "lengths", None)
    if x0 is not None and lengths is not None:
        return np.asarray(x0, float)[:2], np.asarray(lengths, float)[:2]
    c = coords_local[:, :2]
    lo, hi = np.empty(2), np.empty(2)
    comm.Allreduce(c.min(axis=0) if len(c) else np.full(2, np.inf), lo, op=MPI.MIN)
    comm.Allreduce(c.max(axis=0) if len(c) else np.full(2, -np.inf), hi, op=MPI.MAX)
    return lo, hi - lo


def min_cell_size(mesh) -> float:
    """Smallest cell diameter over all ranks, m."""
    tdim = mesh.topology.dim
    n = mesh.topology.index_map(tdim).size_local
    h = dolfinx.cpp.mesh.h(mesh._cpp_object, tdim, np.arange(n, dtype=np.int32))
    return mesh.comm.allreduce(float(h.min()) if n else np.inf, op=MPI.MIN)


class PeriodicMap:
    """Periodic reduction of a blocked vector P1/P2 space V (bs=2) on an RVEMesh.

    Two constructors feed one build path (`_build`, from a master per local node):
    ``PeriodicMap(V, rve)`` pairs the nodes by coordinates; ``PeriodicMap.from_masters(V,
    rve, master_of)`` takes the masters as given (the crack module's node classes, where
    two copies of a split periodic point share one coordinate).
    """

    def __init__(self, V, rve, tol: float | None = None, *, master_of: np.ndarray | None = None):
        mesh = V.mesh
        comm = mesh.comm
        imap = V.dofmap.index_map
        if V.dofmap.index_map_bs != 2:
            raise InputError("function space block size", V.dofmap.index_map_bs, "2 (a 2D vector space)")
        n_loc = imap.size_local + imap.num_ghosts
        X = V.tabulate_dof_coordinates()[:n_loc, :2]
        x0, L = rve_box(rve, X, comm)
        if master_of is not None:
            self._build(V, x0, L, np.asarray(master_of, dtype=np.int64)[:n_loc], 1e-8 * float(np.max(L)), 0.0)
            return
        if tol is None:
            tol = TOL_FRACTION_OF_H * min_cell_size(mesh)
        master, mism = self._pair_by_coordinates(V, rve, X, x0, L, tol)
        self._build(V, x0, L, master, tol, mism)

    @classmethod
    def from_masters(cls, V, rve, master_of: np.ndarray) -> "PeriodicMap":
        """The map with given masters: master_of[i] = GLOBAL V node index of local node i's master
        (itself for an independent node); no coordinate pairing."""
        return cls(V, rve, master_of=master_of)

    @staticmethod
    def _pair_by_coordinates(V, rve, X, x0, L, tol) -> tuple[np.ndarray, float]:
        """Global master node of every local node: right/top images to the left/bottom edges, every
        corner straight to the lower-left one; and the largest image distance (m)."""
        comm = V.mesh.comm
        imap = V.dofmap.index_map
        n_owned, n_loc = imap.size_local, len(X)
        glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
        path = getattr(rve, "path", None) or "<in-memory mesh>"
        on_left = np.abs(X[:, 0] - x0[0]) < tol
        on_right = np.abs(X[:, 0] - (x0[0] + L[0])) < tol
        on_bot = np.abs(X[:, 1] - x0[1]) < tol
        on_top = np.abs(X[:, 1] - (x0[1] + L[1])) < tol
        slave = on_right | on_top
        # both shifts at once: every corner goes straight to the lower-left corner
        image = X - np.column_stack([on_right * L[0], on_top * L[1]])
        # masters live on the left/bottom edges: gather those (owned) from all ranks
        cand = (np.arange(n_loc) < n_owned) & ~slave & (on_left | on_bot)
        cx = np.concatenate(comm.allgather(X[cand]))
        cg = np.concatenate(comm.allgather(glob[cand]))
        master = glob.copy()
        si = np.flatnonzero(slave)
        mism = 0.0
        if len(si):
            if len(cx) == 0:
                raise MeshCheckError(path, "no nodes on the left/bottom edges to pair with")
            dist, j = cKDTree(cx).query(image[si])
            bad = dist > tol
            if bad.any():
                k = si[np.argmax(bad)]
                raise MeshCheckError(
                    path, f"boundary node at ({X[k, 0]:.9g}, {X[k, 1]:.9g}) m has no periodic image "
                          f"within {tol:.3g} m (nearest {dist.max():.3g} m): the mesh is not periodic")
            mism = float(dist.max())
            master[si] = cg[j]
        return master, mism

    def _build(self, V, x0, L, master_of: np.ndarray, tol: float, mismatch: float) -> None:
        """Reduced numbering, maps and P from the global master node of every local node."""
        comm = V.mesh.comm
        self.V, self.comm = V, comm
        imap = V.dofmap.index_map
        self.bs = 2
        n_owned = imap.size_local
        n_loc = n_owned + imap.num_ghosts
        glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
        X = V.tabulate_dof_coordinates()[:n_loc, :2]
        self.x0, self.lengths, self.tol = np.asarray(x0, float), np.asarray(L, float), tol
        slave = master_of != glob
        # reduced numbering: owned independent nodes, in local order, rank by rank
        owned = np.arange(n_loc) < n_owned
        indep_owned = owned & ~slave
        n_red_loc = int(indep_owned.sum())
        start = comm.exscan(n_red_loc) or 0
        n_red = comm.allreduce(n_red_loc)
        red_own = np.full(n_loc, -1, dtype=np.int64)
        red_own[indep_owned] = start + np.arange(n_red_loc)
        red_all = self._ghost_forward(imap, red_own)  # ghosts get their owner's number
        # the reduced number of each slave's master, answered by the master's owner
        si = np.flatnonzero(slave)
        req = np.concatenate(comm.allgather(master_of[si]))
        lo, hi = imap.local_range
        mine = (req >= lo) & (req < hi)
        ans = np.full(req.size, -1, dtype=np.int64)
        ans[mine] = red_all[(req[mine] - lo).astype(np.int64)]
        if comm.size > 1:
            comm.Allreduce(MPI.IN_PLACE, ans, op=MPI.MAX)
        off = np.cumsum([0] + comm.allgather(si.size))[comm.rank]
        reduced_of = red_all.copy()
        reduced_of[si] = ans[off: off + si.size]
        if (reduced_of < 0).any():
            raise MeshCheckError(getattr(V.mesh, "name", "mesh"),
                                 "internal: a node's master is not an independent node")
        self.master_of = master_of
        self.max_mismatch = comm.allreduce(mismatch, op=MPI.MAX)  # m, largest image distance
        self.reduced_of = reduced_of
        self.is_slave = slave
        self.n_reduced_local = n_red_loc
        self.n_reduced_global = int(n_red)
        self.reduced_range = (int(start), int(start + n_red_loc))
        self.reduced_coordinates = X[indep_owned].copy()
        self.n_slaves_global = comm.allreduce(int((slave & owned).sum()))
        off = slave & owned & ((master_of < lo) | (master_of >= hi))
        self.n_offrank_pairs_global = comm.allreduce(int(off.sum()))  # slave and master on different ranks
        self.P = self._build_P(n_owned, imap.size_global, reduced_of[:n_owned])

    @staticmethod
    def _ghost_forward(imap, values: np.ndarray) -> np.ndarray:
        """Copy owned int values to the ghost entries (owner's value) via a scatter."""
        vec = dolfinx.la.vector(imap, 1, dtype=np.float64)
        vec.array[:] = values.astype(np.float64)
        vec.scatter_forward()
        return np.rint(vec.array).astype(np.int64)  # exact below 2^53

    def _build_P(self, n_owned: int, n_global: int, red_owned: np.ndarray) -> PETSc.Mat:
        """MPI AIJ prolongation, one unit entry per owned full row, global column indices."""
        bs = self.bs
        cols = (bs * red_owned[:, None] + np.arange(bs)[None, :]).ravel().astype(PETSc.IntType)
        indptr = np.arange(len(cols) + 1, dtype=PETSc.IntType)
        data = np.ones(len(cols), dtype=PETSc.ScalarType)
        P = PETSc.Mat().createAIJ(
            size=((bs * n_owned, bs * n_global), (bs * self.n_reduced_local, bs * self.n_reduced_global)),
            csr=(indptr, cols, data), comm=self.comm)
        P.setBlockSizes(bs, bs)
        P.assemble()
        return P

    # --- vectors -------------------------------------------------------------------------
    def create_reduced_vec(self) -> PETSc.Vec:
        """A zeroed PETSc.Vec on the reduced space."""
        v = self.P.createVecRight()
        v.set(0.0)
        return v

    def reduce(self, b_full: PETSc.Vec) -> PETSc.Vec:
        """P^T b: sum slave entries into their masters (b_full's owned part must be final)."""
        r = self.create_reduced_vec()
        self.P.multTranspose(b_full, r)
        return r

    def expand(self, u_red: PETSc.Vec, u_full) -> None:
        """u_full = P u_red and update its ghosts; u_full is a PETSc.Vec or a dolfinx Function."""
        if hasattr(u_full, "x"):  # dolfinx Function
            self.P.mult(u_red, u_full.x.petsc_vec)
            u_full.x.scatter_forward()
            return
        self.P.mult(u_red, u_full)
        try:
            u_full.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        except PETSc.Error:
            pass  # not a ghosted vector: nothing to update

    def lump(self, m_full: PETSc.Vec) -> PETSc.Vec:
        """Diagonal of P^T diag(m) P (still diagonal): the reduced lumped mass, P^T m."""
        return self.reduce(m_full)

    def rigid_modes(self) -> PETSc.NullSpace:
        """Near-null space on the reduced dofs: x/y translations and the in-plane rotation."""
        return rigid_body_nullspace(self.reduced_coordinates - self.x0, self.create_reduced_vec)


# ----------------------------------------------------------------------------------------
# A tagged structured rectangle, for tests and development without a .msh file.

@dataclass
class BoxRVE:
    """Fields of rvehom.mesh.RVEMesh for an in-memory structured mesh."""

    mesh: object
    cell_tags: object
    facet_tags: object
    path: str | None = None
    sha256: str | None = None
    x0: tuple = (0.0, 0.0)
    lengths: tuple = (1.0, 1.0)
    report: dict = field(default_factory=dict)


def box_rve(n=(8, 8), lengths=(0.0204, 0.0204), x0=(0.0, 0.0), ceramic=None,
            comm=MPI.COMM_WORLD, diagonal="right") -> BoxRVE:
    """Structured triangle mesh of the cell with tags (1 ceramic, 2 polymer; 11-14 edges).

    ceramic(midpoints (3, N) in m) -> bool mask of ceramic cells; None: all ceramic.
    """
    diag = {"right": dolfinx.mesh.DiagonalType.right, "left": dolfinx.mesh.DiagonalType.left,
            "crossed": dolfinx.mesh.DiagonalType.crossed}[diagonal]
    p0 = np.array(x0, float)
    p1 = p0 + np.array(lengths, float)
    mesh = dolfinx.mesh.create_rectangle(comm, [p0, p1], list(n), diagonal=diag)
    tdim = mesh.topology.dim
    nc = mesh.topology.index_map(tdim).size_local + mesh.topology.index_map(tdim).num_ghosts
    cells = np.arange(nc, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(mesh, tdim, cells).T
    is_cer = np.ones(nc, bool) if ceramic is None else np.asarray(ceramic(mid), bool)
    ct = dolfinx.mesh.meshtags(mesh, tdim, cells, np.where(is_cer, 1, 2).astype(np.int32))
    mesh.topology.create_connectivity(tdim - 1, tdim)
    tol = 1e-9 * max(lengths)
    fac, val = [], []
    for tag, (ax, v) in {11: (0, p0[0]), 12: (0, p1[0]), 13: (1, p0[1]), 14: (1, p1[1])}.items():
        f = dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, lambda x, ax=ax, v=v: np.abs(x[ax] - v) < tol)
        fac.append(f)
        val.append(np.full(len(f), tag, np.int32))
    fac, val = np.concatenate(fac), np.concatenate(val)
    order = np.argsort(fac)
    ft = dolfinx.mesh.meshtags(mesh, tdim - 1, fac[order], val[order])
    return BoxRVE(mesh, ct, ft, None, None, tuple(x0), tuple(lengths),
                  {"cells": mesh.topology.index_map(tdim).size_global, "structured": True})


def rigid_body_nullspace(coords, new_vec) -> PETSc.NullSpace:
    """Orthonormal x/y translations and in-plane rotation about the origin of coords (n, 2) m.

    new_vec() returns an empty blocked (bs 2) PETSc Vec whose owned part matches coords.
    """
    c = np.asarray(coords)[:, :2]
    vecs = []
    for k in range(3):
        v = new_vec()
        a = np.zeros((c.shape[0], 2))
        if k < 2:
            a[:, k] = 1.0
        else:
            a[:, 0], a[:, 1] = -c[:, 1], c[:, 0]
        v.setArray(a.ravel())
        vecs.append(v)
    # orthonormalise (Gram-Schmidt) as PETSc.NullSpace requires
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.scale(1.0 / v.norm())
    return PETSc.NullSpace().create(vectors=vecs, comm=vecs[0].getComm())
