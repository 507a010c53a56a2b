"""Reduced operators of the explicit RVE: assembly, reduced space, ghosts and scatters. SI units.

Kinematics u = E(t) (x - x0) + u~ with the fluctuation u~ = P u_r in a reduced space: the
periodic map (bc="periodic") or the free dofs of the paper's restrained-sides method
(bc="simplified": u_x fixed on left/right, u_y on bottom/top). Assembled once by DOLFINx:
the cell-strain operator B (P1 vector trial, DG0 (3,) test, inner([e11, e22, 2 e12], q) dx,
so B u = area * strain), B_r = B P (PETSc MatMatMult), and the lumped (row-sum) mass
m = int rho phi_i dx, reduced m_r = P^T m (still diagonal).

Storage layout (measured, bench/RESULTS.md "Explicit"): each rank keeps its rows of B_r as a
scipy CSR in component-major row order with local column indices into a ghosted PETSc Vec
(created on the same numpy buffer); the forward (displacement) and reverse (force) ghost
scatters are PETSc's. This was faster than PETSc AIJ mult/multTranspose and than a per-cell
gather/einsum/bincount on this machine, and it runs unchanged under mpirun.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
import dolfinx.fem.petsc  # noqa: F401
import ufl
from petsc4py import PETSc

from ..errors import InputError, SimulationError
from ..periodic import PeriodicMap


class FreeDofMap:
    """Free-dof selection of the restrained-sides kind: P (full -> free dofs) and the maps."""

    def __init__(self, V, x0, lengths):
        imap = V.dofmap.index_map
        n_own, n_loc = imap.size_local, imap.size_local + imap.num_ghosts
        X = V.tabulate_dof_coordinates()[:n_loc, :2]
        tol = 1e-8 * max(lengths)
        fix = np.zeros((n_loc, 2), bool)
        fix[:, 0] = (np.abs(X[:, 0] - x0[0]) < tol) | (np.abs(X[:, 0] - x0[0] - lengths[0]) < tol)
        fix[:, 1] = (np.abs(X[:, 1] - x0[1]) < tol) | (np.abs(X[:, 1] - x0[1] - lengths[1]) < tol)
        comm = V.mesh.comm
        free_own = ~fix[:n_own].ravel()
        n_red = int(free_own.sum())
        start = comm.exscan(n_red) or 0
        red = np.full(2 * n_own, -1.0)
        red[free_own] = start + np.arange(n_red)
        vec = dolfinx.la.vector(imap, 2, dtype=np.float64)
        vec.array[: 2 * n_own] = red
        vec.scatter_forward()
        self.red_of_dof = np.rint(vec.array).astype(np.int64)      # local full dof -> global reduced
        self.n_red_local, self.n_red_global = n_red, comm.allreduce(n_red)
        rows = np.arange(2 * n_own)
        indptr = np.concatenate([[0], np.cumsum(free_own)]).astype(PETSc.IntType)
        P = PETSc.Mat().createAIJ(size=((2 * n_own, 2 * imap.size_global), (n_red, self.n_red_global)),
                                  csr=(indptr, self.red_of_dof[rows[free_own]].astype(PETSc.IntType),
                                       np.ones(int(free_own.sum()))), comm=comm)
        P.assemble()
        self.P = P


def periodic_red_of_dof(pm: PeriodicMap, bs: int = 2) -> np.ndarray:
    """Local full scalar dof -> global reduced scalar dof of a PeriodicMap (block size bs = dim)."""
    r = np.asarray(pm.reduced_of, dtype=np.int64)
    return (bs * r[:, None] + np.arange(bs)[None, :]).ravel()


def voigt_size(dim: int) -> int:
    """Voigt components of a strain in dim dimensions: 3 in 2D, 6 in 3D."""
    return 3 if dim == 2 else 6


def voigt_names(dim: int) -> tuple:
    """Index names of the Voigt components: 11, 22, 12 (2D) or 11, 22, 33, 23, 13, 12 (3D)."""
    return ("11", "22", "12") if dim == 2 else ("11", "22", "33", "23", "13", "12")


def voigt_gradient(E, dim: int) -> np.ndarray:
    """The symmetric displacement gradient (dim x dim) of a Voigt strain with engineering shears
    ([11, 22, 12] in 2D, [11, 22, 33, 23, 13, 12] in 3D)."""
    E = np.asarray(E, float)
    if dim == 2:
        return np.array([[E[0], 0.5 * E[2]], [0.5 * E[2], E[1]]])
    return np.array([[E[0], 0.5 * E[5], 0.5 * E[4]], [0.5 * E[5], E[1], 0.5 * E[3]], [0.5 * E[4], 0.5 * E[3], E[2]]])


@dataclass
class NodeAccess:
    """Contributors' nodes: local extended reduced indices (k, 2), mask of free dofs, positions
    X - x0 (m), affine velocity (m/s), fluctuation u (m) and half-step velocity (m/s), last
    internal force (N/m) there; parts = [(contributor, slice)]."""

    idx: np.ndarray
    mask: np.ndarray
    X: np.ndarray
    parts: list
    aff_rate: np.ndarray
    uc: np.ndarray
    vc: np.ndarray
    f_int: np.ndarray

    @property
    def n(self) -> int:
        """Number of accessed nodes."""
        return len(self.X)


class GhostedVectors:
    """Reduced vectors (owned + ghost entries) on numpy buffers shared with PETSc ghosted Vecs:
    u (displacement), f (force), v (velocity), x (scratch)."""

    NAMES = ("u", "f", "v", "x")

    def __init__(self, comm, n_own: int, n_global: int, ghosts: np.ndarray):
        """Zeroed vectors of n_own owned entries (of n_global) plus the given global ghosts."""
        self.comm, self.n_own, self.n_global = comm, n_own, n_global
        self.parallel = comm.size > 1
        self._make(ghosts, {})

    def _make(self, ghosts, old: dict) -> None:
        """(Re)create the buffers for these ghosts; old buffers' leading entries are kept."""
        self.ghosts = np.asarray(ghosts, np.int64)
        n_ext = self.n_own + self.ghosts.size
        gi = self.ghosts.astype(PETSc.IntType)
        for name in self.NAMES:
            a = np.zeros(n_ext)
            if name in old:
                a[: min(old[name].size, n_ext)] = old[name][:n_ext]
            setattr(self, name, a)
            setattr(self, f"{name}_vec", PETSc.Vec().createGhostWithArray(
                gi, a, size=(self.n_own, self.n_global), comm=self.comm))

    @property
    def n_ext(self) -> int:
        """Owned + ghost entries."""
        return self.n_own + self.ghosts.size

    def grow(self, ghosts: np.ndarray) -> None:
        """Extend the ghost list (collective): existing local indices stay valid."""
        self._make(ghosts, {n: getattr(self, n) for n in self.NAMES})

    def forward(self, name: str) -> None:
        """Owner values to the ghost entries of vector `name`."""
        if self.parallel:
            getattr(self, f"{name}_vec").ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def reverse_add(self, name: str) -> None:
        """Ghost entries of vector `name` added to their owners."""
        if self.parallel:
            getattr(self, f"{name}_vec").ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


class ReducedOperators:
    """Everything a step needs from the mesh, assembled once per mesh (see the module docstring).

    Rows of the cell arrays follow the DG0 dof numbering (`cells[r]` is the mesh cell of row r).
    """

    def __init__(self, rve, materials: dict, bc: str, periodic_factory=None):
        self.rve = rve
        mesh = rve.mesh
        self.mesh, self.comm = mesh, mesh.comm
        self.bc = bc
        tdim = mesh.topology.dim
        self.dim, self.nv = tdim, voigt_size(tdim)
        if tdim == 3 and bc != "periodic":
            raise InputError("bc", bc, "'periodic' for a 3D cell", "the restrained-sides kind is 2D")
        self.x0 = np.asarray(rve.x0, float)[:tdim]
        self.lengths = np.asarray(rve.lengths, float)[:tdim]
        V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (tdim,)))
        W = dolfinx.fem.functionspace(mesh, ("DG", 0, (self.nv,)))
        Q = dolfinx.fem.functionspace(mesh, ("DG", 0))
        self.V, self.W, self.Q = V, W, Q
        cmap = mesh.topology.index_map(tdim)
        nc = cmap.size_local
        if W.dofmap.index_map.size_local != nc:
            raise InputError("mesh", "ghosted cells", "a mesh without ghost cells (GhostMode.none)")
        dof_of_cell = W.dofmap.list[:nc, 0]
        cells = np.empty(nc, np.int32)
        cells[dof_of_cell] = np.arange(nc, dtype=np.int32)
        self.cells, self.nc = cells, nc
        self.cell_global = cmap.local_to_global(cells).astype(np.int64)
        ct = rve.cell_tags
        tag_of_cell = np.zeros(cmap.size_local + cmap.num_ghosts, np.int32)
        tag_of_cell[ct.indices] = ct.values
        self.cell_tag = tag_of_cell[cells]
        qv = ufl.TestFunction(Q)
        a_vec = dolfinx.fem.assemble_vector(dolfinx.fem.form(qv * ufl.dx))
        self.cell_area = a_vec.array[Q.dofmap.list[cells, 0]].copy()
        self.inv_area = 1.0 / self.cell_area
        self.volume = self.comm.allreduce(float(self.cell_area.sum()))
        self.m_full = self._lumped_mass(materials, tag_of_cell)
        self.B = self._strain_matrix()
        if bc == "periodic":
            self.pm = periodic_factory(V, rve) if periodic_factory is not None else PeriodicMap(V, rve)
            self.P, red_of_dof = self.pm.P, periodic_red_of_dof(self.pm, tdim)
        else:
            self.pm = None
            fm = FreeDofMap(V, self.x0, self.lengths)
            self.P, red_of_dof = fm.P, fm.red_of_dof
        self._local_operators(red_of_dof)
        self._nodal_fields()

    # ------------------------------------------------------------------ assembly
    def _lumped_mass(self, materials: dict, tag_of_cell) -> PETSc.Vec:
        """Row-sum lumped mass int rho phi_i dx per full dof (kg per m thickness in 2D, kg in 3D),
        ghosts summed."""
        Q, V = self.Q, self.V
        rho = dolfinx.fem.Function(Q)
        rq = np.zeros(Q.dofmap.index_map.size_local + Q.dofmap.index_map.num_ghosts)
        for tag, m in materials.items():
            sel = tag_of_cell == tag
            rq[Q.dofmap.list[np.flatnonzero(sel), 0]] = m.rho
        rho.x.array[:] = rq
        bad = self.comm.allreduce(int(np.count_nonzero(rq[Q.dofmap.list[self.cells, 0]] <= 0)))
        if bad:
            raise InputError("cell tags", "cells without a material", f"tags in {sorted(materials)}")
        v = ufl.TestFunction(V)
        ones = ufl.as_vector([1.0] * self.dim)
        m = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(ufl.inner(rho * ones, v) * ufl.dx))
        m.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return m

    def _strain_matrix(self) -> PETSc.Mat:
        """B: measure * cell strain (Voigt, engineering shears: [e11, e22, g12] in 2D,
        [e11, e22, e33, g23, g13, g12] in 3D) from the P1 nodal displacement."""
        u = ufl.TrialFunction(self.V)
        q = ufl.TestFunction(self.W)
        e = ufl.sym(ufl.grad(u))
        comps = [e[0, 0], e[1, 1], 2 * e[0, 1]] if self.dim == 2 else \
            [e[0, 0], e[1, 1], e[2, 2], 2 * e[1, 2], 2 * e[0, 2], 2 * e[0, 1]]
        B = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(ufl.inner(ufl.as_vector(comps), q) * ufl.dx))
        B.assemble()
        return B

    def _local_operators(self, red_of_dof: np.ndarray) -> None:
        """Local CSR strain (Se) and force (ST) operators on the ghosted reduced vectors."""
        Br = self.B.matMult(self.P)
        r0, r1 = Br.getOwnershipRangeColumn()
        self.n_own = r1 - r0
        self.n_red_global = Br.getSize()[1]
        self.r0 = r0
        ip, ix, dat = Br.getValuesCSR()
        ix = np.asarray(ix, np.int64)
        need = red_of_dof[red_of_dof >= 0]
        ghosts = np.unique(np.concatenate([ix[(ix < r0) | (ix >= r1)], need[(need < r0) | (need >= r1)]]))
        self.base_ghosts = ghosts
        self.vec = GhostedVectors(self.comm, self.n_own, self.n_red_global, ghosts)
        nc, nv = self.nc, self.nv
        S = sp.csr_matrix((np.asarray(dat), self.to_local(ix), np.asarray(ip)), shape=(nv * nc, self.vec.n_ext))
        perm = (np.arange(nc)[None, :] * nv + np.arange(nv)[:, None]).ravel()   # component-major rows
        self.S = S[perm].tocsr()                          # area * strain (used for forces, B_r^T)
        # the assembled element blocks store exact zeros (e11 rows on y dofs, e22 rows on x dofs,
        # and zero gradients of right-angled cells): dropping them changes no sum and makes the
        # force mat-vec ~2x cheaper (the strain operator below drops them already)
        self.S.eliminate_zeros()
        self.ST = self.S.T.tocsr()
        self.Se = (sp.diags(np.tile(self.inv_area, nv)) @ self.S).tocsr()   # strain (1/measure folded in)
        self.dof_local = np.where(red_of_dof >= 0, self.to_local(np.maximum(red_of_dof, 0)), -1)
        self.red_of_dof = red_of_dof                      # local full dof -> global reduced (-1 fixed)
        mr = self.P.createVecRight()
        self.P.multTranspose(self.m_full, mr)
        self.m_r = mr.getArray().copy()
        if np.any(self.m_r <= 0):
            raise SimulationError("a reduced dof has no mass (isolated node?)")
        self.inv_m = 1.0 / self.m_r

    def to_local(self, g) -> np.ndarray:
        """Local extended indices of global reduced dofs g (owned first, then the base ghosts)."""
        g = np.asarray(g, np.int64)
        out = g - self.r0
        off = (g < self.r0) | (g >= self.r0 + self.n_own)
        out[off] = self.n_own + np.searchsorted(self.base_ghosts, g[off])
        return out

    def _nodal_fields(self) -> None:
        """Node positions, the affine velocity field's momentum terms, reaction dofs."""
        imap = self.V.dofmap.index_map
        self.n_nodes_local = imap.size_local + imap.num_ghosts
        self.n_nodes_owned = imap.size_local
        self.X = self.V.tabulate_dof_coordinates()[: self.n_nodes_local, : self.dim] - self.x0
        tol = 1e-8 * max(self.lengths)
        Xo = self.X[: self.n_nodes_owned]
        self.right_x = 2 * np.flatnonzero(np.abs(Xo[:, 0] - self.lengths[0]) < tol)
        self.top_y = 2 * np.flatnonzero(np.abs(Xo[:, 1] - self.lengths[1]) < tol) + 1

    def affine(self, E, X=None) -> np.ndarray:
        """Affine displacement E (x - x0) per node, (n, dim), for Voigt E (engineering shears);
        X: positions x - x0 (default the local nodes)."""
        X = self.X if X is None else X
        if self.dim == 2:       # written out: the same products as the 2D reference, bit for bit
            return np.column_stack([E[0] * X[:, 0] + 0.5 * E[2] * X[:, 1], 0.5 * E[2] * X[:, 0] + E[1] * X[:, 1]])
        H = voigt_gradient(E, 3)
        return np.column_stack([H[i, 0] * X[:, 0] + H[i, 1] * X[:, 1] + H[i, 2] * X[:, 2] for i in range(3)])

    def affine_momentum(self, Edot) -> tuple[np.ndarray, float]:
        """w = P^T M (dE/dt x) (kg m/s per m, owned reduced dofs) and the kinetic energy of the
        affine motion KE_aff = 1/2 (dE/dt x).M.(dE/dt x) (J/m, all ranks)."""
        mf = self.m_full.getArray()                       # owned full dofs
        aff_own = self.affine(Edot)[: self.n_nodes_owned].ravel()
        wv = self.P.createVecRight()
        tmp = self.m_full.duplicate()
        tmp.setArray(mf * aff_own)
        self.P.multTranspose(tmp, wv)
        return wv.getArray().copy(), 0.5 * self.comm.allreduce(float(np.dot(mf, aff_own * aff_own)))

    # ------------------------------------------------------------------ fields
    def full_from_red(self, red_ext) -> np.ndarray:
        """Local full (n_nodes_local, 2) field from an extended reduced array (0 on fixed dofs)."""
        out = np.zeros(self.dim * self.n_nodes_local)
        ok = self.dof_local >= 0
        out[ok] = red_ext[self.dof_local[ok]]
        return out.reshape(-1, self.dim)

    def nodal_mass(self) -> np.ndarray:
        """Lumped nodal mass at local nodes (owned+ghost), kg per m thickness."""
        vec = self.m_full.copy()
        vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with vec.localForm() as lf:
            return lf.array[0:: self.dim].copy()

    def reaction_stress(self, sig: np.ndarray) -> tuple[float, float]:
        """Reaction-based stresses (simplified kind): R_right,x / b and R_top,y / a, Pa."""
        s = PETSc.Vec().createWithArray(np.ascontiguousarray(sig.T).ravel(), comm=self.comm)
        f = self.B.createVecRight()
        self.B.multTranspose(s, f)
        fa = f.getArray()
        loc = np.array([fa[self.right_x].sum(), fa[self.top_y].sum()])
        g = self.comm.allreduce(loc) if self.comm.size > 1 else loc
        return float(g[0] / self.lengths[1]), float(g[1] / self.lengths[0])

    # ------------------------------------------------------------------ nodal access
    def node_access(self, node_lists: list, Edot) -> NodeAccess | None:
        """Index arrays for contributors' nodes (collective): node_lists[i] are the GLOBAL V node
        indices contributor i needs; their reduced dofs become ghosts of this rank's vectors where
        needed, so a step reads the total u, v there and adds their forces through the usual
        reverse ghost scatter (no extra communication). parts hold a slice per contributor; the
        caller fills uc, vc (the nodes' fluctuation displacement and half-step velocity)."""
        if not node_lists:
            return None
        glob = [np.asarray(g, np.int64).ravel() for g in node_lists]
        bounds = np.cumsum([0] + [g.size for g in glob])
        slices = [slice(int(bounds[i]), int(bounds[i + 1])) for i in range(len(glob))]
        g = np.concatenate(glob)
        comm = self.comm
        par = comm.size > 1
        n0 = self.V.dofmap.index_map.local_range[0]
        # owners answer for the requested global nodes: 2 reduced dofs (+1, 0 = fixed) and X - x0
        req = np.concatenate(comm.allgather(g)) if par else g
        ans = np.zeros((req.size, 4))
        mine = (req >= n0) & (req < n0 + self.n_nodes_owned)
        loc = (req[mine] - n0).astype(np.int64)
        rd = self.red_of_dof.reshape(-1, 2)
        ans[mine, :2] = rd[loc] + 1
        ans[mine, 2:] = self.X[loc]
        if par:
            ans = comm.allreduce(ans)
            off = np.cumsum([0] + comm.allgather(g.size))[comm.rank]
            ans = ans[off: off + g.size]
        red = np.rint(ans[:, :2]).astype(np.int64) - 1          # (k, 2) global reduced dof, -1 fixed
        mask = (red >= 0).astype(float)
        r = np.maximum(red, 0).ravel()
        r0, n_own = self.r0, self.n_own
        idx = np.where(r >= r0, r - r0, 0)
        off = ((r < r0) | (r >= r0 + n_own)) & (mask.ravel() > 0)
        idx[mask.ravel() == 0] = 0
        if par:
            rr = r[off]
            extra = np.setdiff1d(rr, self.vec.ghosts)
            if comm.allreduce(int(extra.size)):
                self._add_ghosts(extra)                  # collective (every rank, maybe nothing)
            allg = self.vec.ghosts
            order = np.argsort(allg, kind="stable")
            idx[off] = n_own + order[np.searchsorted(allg[order], rr)]
        idx = idx.reshape(-1, 2)
        X = ans[:, 2:].copy()
        E = Edot
        aff = np.column_stack([E[0] * X[:, 0] + 0.5 * E[2] * X[:, 1],
                               0.5 * E[2] * X[:, 0] + E[1] * X[:, 1]]) * mask
        return NodeAccess(idx=idx, mask=mask, X=X, parts=slices, aff_rate=aff,
                          uc=np.zeros_like(X), vc=np.zeros_like(X), f_int=np.zeros_like(X))

    def add_ghosts(self, dofs) -> None:
        """Ghost the global reduced dofs `dofs` on this rank (collective: every rank calls, maybe
        with none); existing local indices stay valid."""
        extra = np.setdiff1d(np.asarray(dofs, np.int64), self.vec.ghosts)
        if self.comm.allreduce(int(extra.size)):
            self._add_ghosts(extra)

    def _add_ghosts(self, extra) -> None:
        """Extend the ghosted reduced vectors by the global reduced dofs `extra` (collective through
        the PETSc Vec creation); existing local indices stay valid."""
        self.vec.grow(np.concatenate([self.vec.ghosts, np.setdiff1d(extra, self.vec.ghosts)]))
        n_ext = self.vec.n_ext
        for name in ("S", "Se"):
            getattr(self, name).resize((3 * self.nc, n_ext))
        self.ST.resize((n_ext, 3 * self.nc))
