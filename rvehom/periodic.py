"""Periodic reduction of a blocked vector Lagrange space (P1/P2; bs = 2 in 2D, 3 in 3D) on a box RVE.

Written by hand with petsc4py: dolfinx_mpc/scifem cannot be built against the DOLFINx
wheel (no C++ headers), so the prolongation is ours. SI units (m). Any dimension: the cell
is an axis-aligned rectangle (2D) or box (3D) ``x0 + [0, L]``.

API
---
``pm = PeriodicMap(V, rve, tol=None)``
    Pairs every node (dof coordinate, so P2 edge midpoints too) on a high side (x+, y+,
    z+) with its image on the low sides. A node on several high sides (an edge or corner
    node) is shifted along all of them at once, so every orbit (the 2 edge copies in 2D;
    the 4 copies of an edge node, the 8 corners in 3D) maps *directly* to one master, the
    copy on no high side: face interiors to the low face, edges to their root edge, every
    corner to the x0 corner; no node is constrained twice and nothing chains. Works under
    MPI when a node and its image live on different ranks (low-side coordinates are
    gathered; matched with a KD-tree).
``pm = PeriodicMap.from_masters(V, rve, master_of)``
    The same map with the masters given (the crack module's node classes).

``pm.P`` : PETSc.Mat (MPI AIJ, bs = gdim)
    Prolongation full -> reduced: rows are V's global dofs (bs*node + comp, the ordering of
    ``dolfinx.fem.petsc.assemble_matrix``), columns the reduced dofs. A slave row holds a
    single 1 in its master's column, every independent node maps to itself.
    Reduced system: ``A_r = K.ptap(P)`` (= P^T K P), ``b_r = P^T b``, ``u = P u_r``.

Sizes and maps (blocked: multiply by ``bs`` for scalar dofs)
    ``bs``                 block size = geometric dimension (2 or 3)
    ``n_reduced_global``   number of reduced *nodes* over all ranks
    ``n_reduced_local``    reduced nodes owned by this rank (contiguous range
                           ``reduced_range = (start, stop)`` in node numbering)
    ``reduced_of``         for each LOCAL node (owned+ghost) of V: GLOBAL reduced node index
                           of its master (itself if independent)
    ``master_of``          for each LOCAL node (owned+ghost): GLOBAL full node index of its
                           master (itself if independent)
    ``is_slave``           bool per LOCAL node: the node is an image (on a high side)
    ``reduced_coordinates`` (n_reduced_local, bs) coordinates of the owned reduced nodes, m

Helpers
    ``create_reduced_vec()``     PETSc.Vec of reduced size (bs*n_reduced_local local)
    ``reduce(b_full)``           P^T b (b_full: assembled, ghost contributions already added)
    ``expand(u_red, u_full)``    u_full = P u_red, then ghost values updated (Vec or Function)
    ``lump(m_full)``             diag(P^T M P) for a diagonal M given as its diagonal Vec:
                                 P^T M P stays diagonal (each full row has one entry), and its
                                 diagonal is P^T m; this is the reduced lumped mass.
    ``rigid_modes()``            near-null space vectors on the reduced space (2D: 2
                                 translations + rotation; 3D: 3 + 3), for GAMG.
``box_rve(...)`` builds a tagged structured rectangle (n = (nx, ny)) or box (n = (nx, ny,
nz), tetrahedra) wrapped as an RVEMesh-like object (tests, development without a .msh).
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


def rve_box(rve, coords_local: np.ndarray, comm, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Low corner x0 and side lengths of the cell (dim entries each), m; from rve or the mesh bbox."""
    x0 = getattr(rve, "x0", None)
    lengths = getattr(rve, "lengths", None)
    if x0 is not None and lengths is not None and len(x0) >= dim and len(lengths) >= dim:
        return np.asarray(x0, float)[:dim], np.asarray(lengths, float)[:dim]
    c = coords_local[:, :dim]
    lo, hi = np.empty(dim), np.empty(dim)
    comm.Allreduce(c.min(axis=0) if len(c) else np.full(dim, np.inf), lo, op=MPI.MIN)
    comm.Allreduce(c.max(axis=0) if len(c) else np.full(dim, -np.inf), hi, op=MPI.MAX)
    return lo, hi - lo


def min_cell_size(mesh) -> float:
    """Smallest cell diameter over all ranks, m."""
    tdim = mesh.topology.dim
    n = mesh.topology.index_map(tdim).size_local
    h = dolfinx.cpp.mesh.h(mesh._cpp_object, tdim, np.arange(n, dtype=np.int32))
    return mesh.comm.allreduce(float(h.min()) if n else np.inf, op=MPI.MIN)


def space_dim(V) -> int:
    """Block size of a vector space V, which must equal its mesh's geometric dimension (2 or 3)."""
    bs = V.dofmap.index_map_bs
    gdim = V.mesh.geometry.dim
    if bs not in (2, 3) or bs != gdim:
        raise InputError("function space block size", bs,
                         f"the geometric dimension {gdim} (a 2D or 3D vector space)")
    return bs


class PeriodicMap:
    """Periodic reduction of a blocked vector P1/P2 space V (bs = gdim, 2 or 3) on an RVEMesh.

    Two constructors feed one build path (`_build`, from a master per local node):
    ``PeriodicMap(V, rve)`` pairs the nodes by coordinates; ``PeriodicMap.from_masters(V,
    rve, master_of)`` takes the masters as given (the crack module's node classes, where
    two copies of a split periodic point share one coordinate).
    """

    def __init__(self, V, rve, tol: float | None = None, *, master_of: np.ndarray | None = None):
        mesh = V.mesh
        comm = mesh.comm
        imap = V.dofmap.index_map
        dim = space_dim(V)
        n_loc = imap.size_local + imap.num_ghosts
        X = V.tabulate_dof_coordinates()[:n_loc, :dim]
        x0, L = rve_box(rve, X, comm, dim)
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
        """Global master node of every local node: a node on high sides is shifted back along all
        of them at once onto its orbit's master (on no high side); and the largest image distance (m)."""
        comm = V.mesh.comm
        imap = V.dofmap.index_map
        n_owned, n_loc = imap.size_local, len(X)
        glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
        path = getattr(rve, "path", None) or "<in-memory mesh>"
        on_low = np.abs(X - x0[None, :]) < tol
        on_high = np.abs(X - (x0 + L)[None, :]) < tol
        slave = on_high.any(axis=1)
        image = X - on_high * L[None, :]
        # masters lie on low sides only: gather those (owned) from all ranks
        cand = (np.arange(n_loc) < n_owned) & ~slave & on_low.any(axis=1)
        cx = np.concatenate(comm.allgather(X[cand]))
        cg = np.concatenate(comm.allgather(glob[cand]))
        master = glob.copy()
        si = np.flatnonzero(slave)
        mism = 0.0
        if len(si):
            if len(cx) == 0:
                raise MeshCheckError(path, "no nodes on the low sides (x-, y-, z-) to pair with")
            dist, j = cKDTree(cx).query(image[si])
            bad = dist > tol
            if bad.any():
                k = si[np.argmax(bad)]
                where = ", ".join(f"{v:.9g}" for v in X[k])
                raise MeshCheckError(
                    path, f"boundary node at ({where}) m has no periodic image "
                          f"within {tol:.3g} m (nearest {dist.max():.3g} m): the mesh is not periodic")
            mism = float(dist.max())
            master[si] = cg[j]
        return master, mism

    def _build(self, V, x0, L, master_of: np.ndarray, tol: float, mismatch: float) -> None:
        """Reduced numbering, maps and P from the global master node of every local node."""
        comm = V.mesh.comm
        self.V, self.comm = V, comm
        imap = V.dofmap.index_map
        self.bs = space_dim(V)
        n_owned = imap.size_local
        n_loc = n_owned + imap.num_ghosts
        glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
        X = V.tabulate_dof_coordinates()[:n_loc, :self.bs]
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
        """Near-null space on the reduced dofs: translations and rotations (2D: 3 modes, 3D: 6)."""
        return rigid_body_nullspace(self.reduced_coordinates - self.x0, self.create_reduced_vec)


# ----------------------------------------------------------------------------------------
# A tagged structured rectangle or box, for tests and development without a .msh file.

@dataclass
class BoxRVE:
    """Fields of rvehom.mesh.RVEMesh for an in-memory structured mesh."""

    mesh: object
    cell_tags: object
    facet_tags: object
    path: str | None = None
    sha256: str | None = None
    x0: tuple = (0.0, 0.0)             # low corner (m), 2 or 3 entries
    lengths: tuple = (1.0, 1.0)        # cell side lengths (m), 2 or 3 entries
    report: dict = field(default_factory=dict)


#: side tag -> (axis, low (0) or high (1) side) for the box cells
SIDE_AXES = {11: (0, 0), 12: (0, 1), 13: (1, 0), 14: (1, 1), 15: (2, 0), 16: (2, 1)}


def _box_mesh(comm, p0: np.ndarray, p1: np.ndarray, n, diagonal: str):
    """Structured triangle (2 entries in n) or tetrahedron (3 entries) mesh of [p0, p1], m."""
    if len(n) == 3:
        return dolfinx.mesh.create_box(comm, [p0, p1], list(n), dolfinx.mesh.CellType.tetrahedron)
    diag = {"right": dolfinx.mesh.DiagonalType.right, "left": dolfinx.mesh.DiagonalType.left,
            "crossed": dolfinx.mesh.DiagonalType.crossed}[diagonal]
    return dolfinx.mesh.create_rectangle(comm, [p0, p1], list(n), diagonal=diag)


def box_rve(n=(8, 8), lengths=(0.0204, 0.0204), x0=None, ceramic=None,
            comm=MPI.COMM_WORLD, diagonal="right") -> BoxRVE:
    """Structured mesh of the cell with tags (1 ceramic, 2 polymer; sides 11-14, and 15-16 in 3D).

    n = (nx, ny): triangles (diagonal right/left/crossed); n = (nx, ny, nz): tetrahedra (six
    per hexahedron around its main diagonal, invariant under axis permutations). lengths
    and x0 (default the origin) have len(n) entries, m. ceramic(midpoints (3, N) in m) ->
    bool mask of ceramic cells; None: all ceramic.
    """
    dim = len(n)
    if dim not in (2, 3) or len(lengths) != dim or (x0 is not None and len(x0) != dim):
        raise InputError("box_rve n/lengths/x0", (n, lengths, x0), "2 or 3 entries each, the same number")
    x0 = (0.0,) * dim if x0 is None else tuple(x0)
    p0 = np.array(x0, float)
    p1 = p0 + np.array(lengths, float)
    mesh = _box_mesh(comm, p0, p1, n, diagonal)
    tdim = mesh.topology.dim
    nc = mesh.topology.index_map(tdim).size_local + mesh.topology.index_map(tdim).num_ghosts
    cells = np.arange(nc, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(mesh, tdim, cells).T
    is_cer = np.ones(nc, bool) if ceramic is None else np.asarray(ceramic(mid), bool)
    ct = dolfinx.mesh.meshtags(mesh, tdim, cells, np.where(is_cer, 1, 2).astype(np.int32))
    mesh.topology.create_connectivity(tdim - 1, tdim)
    tol = 1e-9 * max(lengths)
    fac, val = [], []
    for tag, (ax, high) in SIDE_AXES.items():
        if ax >= dim:
            continue
        v = p1[ax] if high else p0[ax]
        f = dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, lambda x, ax=ax, v=v: np.abs(x[ax] - v) < tol)
        fac.append(f)
        val.append(np.full(len(f), tag, np.int32))
    fac, val = np.concatenate(fac), np.concatenate(val)
    order = np.argsort(fac, kind="stable")
    ft = dolfinx.mesh.meshtags(mesh, tdim - 1, fac[order], val[order])
    return BoxRVE(mesh, ct, ft, None, None, tuple(x0), tuple(lengths),
                  {"cells": mesh.topology.index_map(tdim).size_global, "structured": True})


def rigid_body_nullspace(coords, new_vec) -> PETSc.NullSpace:
    """Orthonormal rigid-body modes about the origin of coords (n, d) m: 2D x/y translations and
    the in-plane rotation; 3D three translations and three rotations.

    new_vec() returns an empty blocked (bs d) PETSc Vec whose owned part matches coords.
    """
    c = np.asarray(coords)
    d = c.shape[1]
    vecs = []
    rotations = [(0, 1)] if d == 2 else [(0, 1), (1, 2), (2, 0)]
    for k in range(d + len(rotations)):
        v = new_vec()
        a = np.zeros((c.shape[0], d))
        if k < d:
            a[:, k] = 1.0
        else:
            i, j = rotations[k - d]
            a[:, i], a[:, j] = -c[:, j], c[:, i]
        v.setArray(a.ravel())
        vecs.append(v)
    # orthonormalise (Gram-Schmidt) as PETSc.NullSpace requires
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.scale(1.0 / v.norm())
    return PETSc.NullSpace().create(vectors=vecs, comm=vecs[0].getComm())
