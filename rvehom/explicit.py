"""Explicit central-difference dynamics of the RVE with a lumped mass and rotating-crack cells.

Kinematics: u = E(t) (x - x0) + u~, with the macro strain E(t) of eq 27 (constant rate, so
the affine part has zero acceleration) and the fluctuation u~ = P u_r in a reduced space:
the periodic map (bc="periodic") or the free dofs of the paper's restrained-sides
method (bc="simplified": u_x fixed on left/right, u_y on bottom/top, tangential free).

Operators are assembled once by DOLFINx: the cell-strain operator B (P1 vector trial, DG0
(3,) test, inner([e11, e22, 2 e12], q) dx, so B u = area * strain), its reduced form
B_r = B P (PETSc MatMatMult), and the lumped (row-sum) mass m = int rho phi_i dx, reduced
m_r = P^T m (still diagonal). A step is then

    eps = E(t) + (B_r u_r) / area        (one sparse mat-vec, per rank, local CSR)
    sig = damage.stress(eps)             (vectorised numpy, rvehom.damage)
    f_r = B_r^T sig (+ extra forces)     (one sparse mat-vec; ghost sums by PETSc)
    v  += dt (-f_r / m_r)  (optionally mass-proportional damping on the fluctuation)
    u_r += dt v

Storage layout (measured, bench/RESULTS.md "Explicit"): each rank keeps its rows of B_r as
a scipy CSR in component-major row order with local column indices into a ghosted PETSc
Vec (created on the same numpy buffer); the forward (displacement) and reverse (force)
ghost scatters are PETSc's. This was faster than PETSc AIJ mult/multTranspose and than
a per-cell gather/einsum/bincount on this machine, and it runs unchanged under mpirun.

Critical step: dt_crit = 2/omega_max, omega_max^2 the largest eigenvalue of M_r^-1 K_r by
power iteration on the operator (deterministic start vector, a function of position,
so the same on any number of ranks); an element bound max_e lambda(K_e, M_e) >=
omega_max^2 is reported beside it. Energies (J/m, per unit thickness) are tracked every
step so that external = kinetic + elastic + dissipated + damping + contact.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
import dolfinx.fem.petsc  # noqa: F401
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import damage as dmg
from .errors import InputError, SimulationError, check_range
from .loading import StrainPath, check_bc

ENERGY_KEYS = ("kinetic", "elastic", "dissipated", "damping", "external", "contact")


@dataclass
class ExplicitOptions:
    """Options of the explicit pass (SI units)."""

    bc: str = "periodic"            # "periodic" or "simplified"
    dt: float | None = None         # requested step (s); None: dt_factor * dt_crit
    dt_factor: float = 0.9          # safety factor on dt_crit
    damping: float = 0.0            # mass-proportional damping alpha (1/s) on the fluctuation
    law: str = "linear"             # softening law: linear | exponential
    snap_margin: float = 0.05       # snap-back strength reduction margin (rvehom.damage)
    power_iterations: int = 100     # for dt_crit
    check_every: int = 20           # steps between NaN checks
    blowup_tol: float = 0.25        # energy created / external work that stops the run
    unchecked_dt: bool = False      # tests only: allow dt > dt_crit (to provoke instability)

    def __post_init__(self):
        check_bc(self.bc)
        check_range("dt_factor", self.dt_factor, 0.0, 1.0, lo_open=True)
        check_range("damping", self.damping, 0.0, None)
        if self.dt is not None:
            check_range("dt", self.dt, 0.0, None, lo_open=True)
        if self.law not in dmg.LAWS:
            raise InputError("law", self.law, f"one of {dmg.LAWS}")

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        return dict(self.__dict__)


@dataclass
class Remesh:
    """A new mesh from the fracture module: same cells, duplicated nodes (see explicit_api.md)."""

    rve: object
    node_parent: np.ndarray          # new local node (owned+ghost) -> old GLOBAL node index
    cell_parent: np.ndarray          # new local owned cell -> old GLOBAL cell index
    periodic_factory: object = None  # optional fn(V, rve) -> PeriodicMap-like


@runtime_checkable
class ForceContributor(Protocol):
    """Extra nodal forces with nodal access (e.g. penalty contact between crack faces); the model
    keeps the one ledger of their work (`energies["contact"]`)."""

    def nodes(self, model) -> np.ndarray:
        """GLOBAL V node indices whose total u, v this rank needs (collective)."""

    def force_at(self, model, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Forces on the body (k, 2), N/m, at those nodes for their total u (m), v (m/s) (k, 2)."""

    def omega2_bound(self, model) -> float:
        """Upper bound of the contributor's share of omega_max^2 (1/s^2), added for dt_crit."""

    def needs_dt_update(self, model) -> bool:
        """True when dt must be recomputed now (collective), e.g. a stiffer contact than reported."""


@dataclass
class _NodeAccess:
    """Nodal-access contributors' nodes: local extended reduced indices (k, 2), mask of free dofs,
    positions X - x0 (m), affine velocity (m/s), fluctuation u (m) and half-step velocity (m/s),
    last internal force (N/m) there; parts = [(contributor, slice)]."""

    idx: np.ndarray
    mask: np.ndarray
    X: np.ndarray
    parts: list
    aff_rate: np.ndarray = None
    uc: np.ndarray = None
    vc: np.ndarray = None
    f_int: np.ndarray = None

    @property
    def n(self) -> int:
        return len(self.X)


@dataclass
class History:
    """Output rows of a run (dicts with the CSV columns), peak and timings."""

    rows: list = field(default_factory=list)
    peak: dict | None = None
    timings: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# reduced spaces

class _FreeDofMap:
    """Free-dof selection for the restrained-sides kind, with the PeriodicMap interface we use."""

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
        self.fixed = fix
        rows = np.arange(2 * n_own)
        keep = free_own
        indptr = np.concatenate([[0], np.cumsum(keep)]).astype(PETSc.IntType)
        P = PETSc.Mat().createAIJ(size=((2 * n_own, 2 * imap.size_global), (n_red, self.n_red_global)),
                                  csr=(indptr, self.red_of_dof[rows[keep]].astype(PETSc.IntType),
                                       np.ones(int(keep.sum()))), comm=comm)
        P.assemble()
        self.P = P


def _periodic_red_of_dof(pm) -> np.ndarray:
    """Local full scalar dof -> global reduced scalar dof of a PeriodicMap (bs = 2)."""
    r = np.asarray(pm.reduced_of, dtype=np.int64)
    return (2 * r[:, None] + np.arange(2)[None, :]).ravel()


# ---------------------------------------------------------------------------------------

class ExplicitRVE:
    """Central-difference lumped-mass RVE under a macro-strain path, with rotating-crack cells."""

    def __init__(self, rve, materials, path: StrainPath, options: ExplicitOptions | None = None,
                 h=None):
        self.options = opt = options or ExplicitOptions()
        self.path = path
        if opt.bc == "simplified" and path.shear != 0:
            raise InputError("shear", path.shear, "0 with bc='simplified'", "the restrained sides carry no shear")
        self.materials = materials.by_tag() if hasattr(materials, "by_tag") else dict(materials)
        self.Edot = np.asarray(path.strain_rate, dtype=float)
        self._callbacks: list = []
        self._forces: list = []
        self._row_fields: list = []
        self.rows: list = []         # output rows so far (kept across run() calls, checkpoints)
        self.t = 0.0
        self.nstep = 0
        self.energies = {k: 0.0 for k in ENERGY_KEYS}
        self._W_int = 0.0            # int V <sig> . dE/dt dt
        self._W_caff = 0.0           # int (dE/dt x) . f_contact dt
        self._P_prev = 0.0
        self._Dd = 0.0
        self._Wc = 0.0
        self._timings = {"setup_s": 0.0, "steps_s": 0.0, "output_s": 0.0, "rebuilds": 0}
        t0 = time.perf_counter()
        self._build(rve, h_override=h)
        self.damage = self._make_damage(h)
        self._init_state()
        self._set_dt()
        self._timings["setup_s"] = time.perf_counter() - t0

    # ------------------------------------------------------------------ assembly
    def _build(self, rve, h_override=None, periodic_factory=None):
        """Assemble B, areas, masses, reduced maps and the local CSR operators on rve."""
        self.rve = rve
        mesh = rve.mesh
        self.mesh, self.comm = mesh, mesh.comm
        tdim = mesh.topology.dim
        self.x0 = np.asarray(rve.x0, float)
        self.lengths = np.asarray(rve.lengths, float)
        V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))
        W = dolfinx.fem.functionspace(mesh, ("DG", 0, (3,)))
        Q = dolfinx.fem.functionspace(mesh, ("DG", 0))
        self.V, self.W, self.Q = V, W, Q
        cmap = mesh.topology.index_map(tdim)
        nc = cmap.size_local
        if W.dofmap.index_map.size_local != nc:
            raise InputError("mesh", "ghosted cells", "a mesh without ghost cells (GhostMode.none)")
        # rows of the cell arrays follow the DG0 dof numbering; cells[r] is the mesh cell
        dof_of_cell = W.dofmap.list[:nc, 0]
        cells = np.empty(nc, np.int32)
        cells[dof_of_cell] = np.arange(nc, dtype=np.int32)
        self.cells, self.nc = cells, nc
        self.cell_global = cmap.local_to_global(cells).astype(np.int64)
        # tags per row
        ct = rve.cell_tags
        tag_of_cell = np.zeros(cmap.size_local + cmap.num_ghosts, np.int32)
        tag_of_cell[ct.indices] = ct.values
        self.cell_tag = tag_of_cell[cells]
        # areas per row: int q dx on DG0
        qv = ufl.TestFunction(Q)
        a_vec = dolfinx.fem.assemble_vector(dolfinx.fem.form(qv * ufl.dx))
        self.cell_area = a_vec.array[Q.dofmap.list[cells, 0]].copy()
        self.volume = self.comm.allreduce(float(self.cell_area.sum()))
        # density as a DG0 field, lumped mass = int rho phi_i dx (row sums)
        rho = dolfinx.fem.Function(Q)
        rq = np.zeros(Q.dofmap.index_map.size_local + Q.dofmap.index_map.num_ghosts)
        for tag, m in self.materials.items():
            sel = tag_of_cell[: len(tag_of_cell)] == tag
            rq[Q.dofmap.list[np.flatnonzero(sel), 0]] = m.rho
        rho.x.array[:] = rq
        bad = self.comm.allreduce(int(np.count_nonzero(rq[Q.dofmap.list[cells, 0]] <= 0)))
        if bad:
            raise InputError("cell tags", "cells without a material", f"tags in {sorted(self.materials)}")
        v = ufl.TestFunction(V)
        m_full = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(ufl.inner(rho * ufl.as_vector([1.0, 1.0]), v) * ufl.dx))
        m_full.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._m_full = m_full
        # B: P1 vector trial, DG0 (3,) test
        u = ufl.TrialFunction(V)
        q = ufl.TestFunction(W)
        e = ufl.sym(ufl.grad(u))
        B = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(ufl.inner(ufl.as_vector([e[0, 0], e[1, 1], 2 * e[0, 1]]), q) * ufl.dx))
        B.assemble()
        self.B = B
        # reduced map
        if self.options.bc == "periodic":
            if periodic_factory is not None:
                pm = periodic_factory(V, rve)
            else:
                from .periodic import PeriodicMap
                pm = PeriodicMap(V, rve)
            self.pm = pm
            P = pm.P
            red_of_dof = _periodic_red_of_dof(pm)
        else:
            fm = _FreeDofMap(V, self.x0, self.lengths)
            self.pm = None
            self._free = fm
            P = fm.P
            red_of_dof = fm.red_of_dof
        self.P = P
        Br = B.matMult(P)
        r0, r1 = Br.getOwnershipRangeColumn()
        self.n_own = r1 - r0
        self.n_red_global = Br.getSize()[1]
        ip, ix, dat = Br.getValuesCSR()
        ix = np.asarray(ix, np.int64)
        need = red_of_dof[red_of_dof >= 0]
        ghosts = np.unique(np.concatenate([ix[(ix < r0) | (ix >= r1)], need[(need < r0) | (need >= r1)]]))
        self.ghosts = ghosts

        def to_local(g):
            g = np.asarray(g, np.int64)
            out = g - r0
            off = (g < r0) | (g >= r1)
            out[off] = self.n_own + np.searchsorted(ghosts, g[off])
            return out

        n_ext = self.n_own + ghosts.size
        S = sp.csr_matrix((np.asarray(dat), to_local(ix), np.asarray(ip)), shape=(3 * nc, n_ext))
        perm = (np.arange(nc)[None, :] * 3 + np.arange(3)[:, None]).ravel()   # component-major rows
        self.S = S[perm].tocsr()                          # area * strain (used for forces, B_r^T)
        # the assembled element blocks store exact zeros (e11 rows on y dofs, e22 rows on x
        # dofs, and zero gradients of right-angled cells): dropping them changes no sum and
        # makes the force mat-vec ~2x cheaper (the strain operator below drops them already)
        self.S.eliminate_zeros()
        self.ST = self.S.T.tocsr()
        inv_a = np.tile(1.0 / self.cell_area, 3)
        self.Se = sp.diags(inv_a) @ self.S                # strain operator (1/area folded in)
        self.Se = self.Se.tocsr()
        self.dof_local = np.where(red_of_dof >= 0, to_local(np.maximum(red_of_dof, 0)), -1)
        self._red_of_dof = red_of_dof                     # local full dof -> global reduced (-1 fixed)
        self._r0 = r0
        self._extra_ghosts = np.zeros(0, np.int64)        # reduced dofs ghosted for nodal-access forces
        self._acc = None
        # ghosted vectors on our numpy buffers
        gi = ghosts.astype(PETSc.IntType)
        self._u_arr = np.zeros(n_ext)
        self._f_arr = np.zeros(n_ext)
        self._u_vec = PETSc.Vec().createGhostWithArray(gi, self._u_arr, size=(self.n_own, self.n_red_global), comm=self.comm)
        self._f_vec = PETSc.Vec().createGhostWithArray(gi, self._f_arr, size=(self.n_own, self.n_red_global), comm=self.comm)
        self._v_ext = np.zeros(n_ext)
        self._x_ext = np.zeros(n_ext)
        self._x_vec = PETSc.Vec().createGhostWithArray(gi, self._x_ext, size=(self.n_own, self.n_red_global), comm=self.comm)
        self._v_vec = PETSc.Vec().createGhostWithArray(gi, self._v_ext, size=(self.n_own, self.n_red_global), comm=self.comm)
        self._par = self.comm.size > 1
        # reduced lumped mass (P^T m, diagonal)
        mr = P.createVecRight()
        P.multTranspose(m_full, mr)
        self.m_r = mr.getArray().copy()
        if np.any(self.m_r <= 0):
            raise SimulationError("a reduced dof has no mass (isolated node?)")
        self.inv_m = 1.0 / self.m_r
        # affine field per local full dof, relative to x0
        imap = V.dofmap.index_map
        self.n_nodes_local = imap.size_local + imap.num_ghosts
        self.n_nodes_owned = imap.size_local
        X = V.tabulate_dof_coordinates()[: self.n_nodes_local, :2] - self.x0
        self.X = X
        self._aff_rate = self._affine(self.Edot)          # (n_nodes_local, 2), m/s
        mf = m_full.getArray()                            # owned full dofs
        self.m_nodes_owned = mf[0::2].copy()
        aff_own = self._aff_rate[: self.n_nodes_owned].ravel()
        wv = P.createVecRight()
        tmp = m_full.duplicate()
        tmp.setArray(mf * aff_own)
        P.multTranspose(tmp, wv)
        self.w = wv.getArray().copy()                     # P^T M (dE/dt x), kg m/s per m
        self.KE_aff = 0.5 * self.comm.allreduce(float(np.dot(mf, aff_own * aff_own)))
        self.inv_area = 1.0 / self.cell_area
        self._AEdot = np.outer(self.Edot, self.cell_area)  # (3, nc)
        # simplified kind: owned full dofs on the right (x) and top (y) edges for reactions
        tol = 1e-8 * max(self.lengths)
        Xo = X[: self.n_nodes_owned]
        self._right_x = 2 * np.flatnonzero(np.abs(Xo[:, 0] - self.lengths[0]) < tol)
        self._top_y = 2 * np.flatnonzero(np.abs(Xo[:, 1] - self.lengths[1]) < tol) + 1
        self.eps = np.zeros((3, nc))
        self.sig = np.zeros((3, nc))

    def _affine(self, E):
        """Affine displacement E (x - x0) per local node, (n_nodes_local, 2), for Voigt E."""
        X = self.X
        return np.column_stack([E[0] * X[:, 0] + 0.5 * E[2] * X[:, 1], 0.5 * E[2] * X[:, 0] + E[1] * X[:, 1]])

    def _make_damage(self, h=None, warn=True):
        """The rotating-crack law on this rank's cells (polymer elastic unless given f_t)."""
        return dmg.from_materials(self.materials, self.cell_tag, self.cell_area, law=self.options.law,
                                  snap_margin=self.options.snap_margin, h=h, warn=warn and self.comm.rank == 0)

    def _init_state(self):
        """Fluctuation at rest, cell in uniform motion dE/dt x."""
        self._u_arr[:] = 0.0
        self.u_r = self._u_arr
        self.v_r = np.zeros(self.n_own)
        self._v_prev = np.zeros(self.n_own)
        self._dt_prev = None

    # ------------------------------------------------------------------ time step
    def _lambda_power(self, iters):
        """Largest eigenvalue of M_r^-1 K_r (undamaged, plus extra stiffness) by power iteration, 1/s^2."""
        # deterministic start: a function of the periodic-invariant position of each dof
        red_pos = np.zeros((self.n_own,))
        own = (self.dof_local >= 0) & (self.dof_local < self.n_own)
        if self.pm is not None:             # only the independent node of each periodic class
            own &= ~np.repeat(np.asarray(self.pm.is_slave, bool)[: self.n_nodes_local], 2)
        Xd = np.repeat(self.X, 2, axis=0)
        # integer hash of the rounded position: identical on any partition (coordinates may
        # differ in their last bits between partitions, so no smooth-but-steep hash)
        q = np.rint(np.mod(Xd / self.lengths, 1.0) * 2 ** 20).astype(np.int64) % (2 ** 20)
        comp = np.tile(np.array([0, 1], np.int64), self.n_nodes_local)
        hsh = (q[:, 0] * 73856093) ^ (q[:, 1] * 19349663) ^ (comp * 83492791)
        val = (hsh % 10007) / 10007.0
        red_pos[self.dof_local[own]] = val[own] - 0.5
        x = red_pos
        lam = 0.0
        saved = self._u_arr.copy()
        undamaged = dmg.RotatingCrack(self.damage.lam, self.damage.mu, np.inf, 0.0, 1.0, warn=False)
        for _ in range(iters):
            nrm = math.sqrt(self.comm.allreduce(float(np.dot(x * self.m_r, x))))
            if nrm == 0:
                break
            x = x / nrm
            y = self._apply_K(x, undamaged)
            lam = self.comm.allreduce(float(np.dot(x, y)))   # x^T K x with x^T M x = 1
            x = y * self.inv_m
        self._u_arr[:] = saved          # the operator applications used the state buffers
        self._f_arr[:] = 0.0
        return lam

    def _apply_K(self, x, law):
        """K_r x for owned reduced x with the undamaged law (N/m per m)."""
        self._u_arr[: self.n_own] = x
        self._scatter_u()
        e = (self.S @ self._u_arr).reshape(3, self.nc) * self.inv_area
        s = np.ascontiguousarray(law.effective(e.T).T)
        self._f_arr[:] = self.ST @ s.ravel()
        self._scatter_f()
        return self._f_arr[: self.n_own].copy()

    def _element_bound(self) -> float:
        """max over cells of lambda_max(K_e, M_e) (lumped), an upper bound of omega_max^2 (1/s^2)."""
        _, _, data = self.B.getValuesCSR()      # full B: 6 entries per row, rows 3*cell + comp
        d = np.asarray(data).reshape(self.nc, 3, 6) * self.inv_area[:, None, None]
        lam, mu = self.damage.lam, self.damage.mu
        C = np.zeros((self.nc, 3, 3))
        C[:, 0, 0] = C[:, 1, 1] = lam + 2 * mu
        C[:, 0, 1] = C[:, 1, 0] = lam
        C[:, 2, 2] = mu
        Ke = np.einsum("cki,ckl,clj->cij", d, C, d) * self.cell_area[:, None, None]
        rho = np.zeros(self.nc)
        for tag, m in self.materials.items():
            rho[self.cell_tag == tag] = m.rho
        me = rho * self.cell_area / 3.0
        lmax = np.linalg.eigvalsh(Ke)[:, -1] / me if self.nc else np.zeros(0)
        return self.comm.allreduce(float(lmax.max()) if lmax.size else 0.0, op=MPI.MAX)

    def _set_dt(self, keep=False):
        """dt_crit from the operator (+ extra stiffness bounds); dt from the options."""
        lamK = self._lambda_power(self.options.power_iterations)
        self.lambda_K = lamK
        self.lambda_elem = self._element_bound()
        extra = sum(float(f.omega2_bound(self)) for f in self._forces if hasattr(f, "omega2_bound"))
        self.dt_crit = 2.0 / math.sqrt(lamK + extra)
        self.dt_crit_element = 2.0 / math.sqrt(self.lambda_elem + extra)
        opt = self.options
        if keep:
            lim = opt.dt_factor * self.dt_crit
            if self.dt > lim and not opt.unchecked_dt:
                self.dt = lim
            return
        if opt.dt is None:
            self.dt = opt.dt_factor * self.dt_crit
        else:
            if opt.dt > self.dt_crit and not opt.unchecked_dt:
                raise InputError("dt", opt.dt, f"<= dt_crit = {self.dt_crit:.6g} s",
                                 f"the stable central-difference step of this mesh; dt_factor*dt_crit = "
                                 f"{opt.dt_factor * self.dt_crit:.6g} s is used when dt is not given")
            self.dt = float(opt.dt)

    def request_dt_update(self):
        """Recompute dt_crit (e.g. new contact pairs); lower dt if it is now too large."""
        self._set_dt(keep=True)

    # ------------------------------------------------------------------ ghosts
    def _scatter_u(self):
        if self._par:
            self._u_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def _scatter_f(self):
        if self._par:
            self._f_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    # ------------------------------------------------------------------ fields
    def macro_strain(self, t=None) -> np.ndarray:
        """E(t), Voigt (3,)."""
        return self.Edot * (self.t if t is None else t)

    def _full_from_red(self, red_ext):
        """Local full (n_nodes_local, 2) field from an extended reduced array (0 on fixed dofs)."""
        out = np.zeros(2 * self.n_nodes_local)
        ok = self.dof_local >= 0
        out[ok] = red_ext[self.dof_local[ok]]
        return out.reshape(-1, 2)

    def full_displacement(self) -> np.ndarray:
        """Total displacement E(t)(x - x0) + u~ at local nodes (owned+ghost), m, at time self.t."""
        return self._affine(self.macro_strain()) + self._full_from_red(self._u_arr)

    def full_velocity(self) -> np.ndarray:
        """Total velocity at local nodes (half-step value of the fluctuation), m/s."""
        ext = self._v_ext
        ext[: self.n_own] = self.v_r
        if self._par:
            self._v_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return self._aff_rate + self._full_from_red(ext)

    def nodal_mass(self) -> np.ndarray:
        """Lumped nodal mass at local nodes (owned+ghost), kg per m thickness."""
        vec = self._m_full.copy()
        vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with vec.localForm() as lf:
            return lf.array[0::2].copy()

    def displacement_function(self) -> dolfinx.fem.Function:
        """dolfinx Function (P1 vector) with the total displacement."""
        uf = dolfinx.fem.Function(self.V, name="u")
        uf.x.array[: 2 * self.n_nodes_local] = self.full_displacement().ravel()
        return uf

    # ------------------------------------------------------------------ crack accessors
    def failed_cells(self, residual: float) -> np.ndarray:
        """Bool mask per cell row: residual tensile strength below residual * f_t."""
        return np.asarray(self.damage.failed(residual), dtype=bool)

    def crack_angles(self) -> np.ndarray:
        """Current crack normal angle per cell row (rad from x), NaN where undamaged."""
        self.damage.update_angles(self.eps.T)
        return np.array(self.damage.state.angle, dtype=float)

    def damage_field(self) -> np.ndarray:
        """Tensile damage omega per cell row (-)."""
        return np.array(self.damage.state.omega, dtype=float)

    # ------------------------------------------------------------------ hooks
    def add_callback(self, fn, every: int = 1):
        """Call fn(model) after every `every` steps; a returned Remesh rebuilds the model."""
        self._callbacks.append((fn, max(1, int(every))))

    def add_row_field(self, name: str, fn):
        """Add a column `name` = fn(model) to every output row (e.g. opened_facets)."""
        self._row_fields.append((name, fn))

    def add_force(self, contrib):
        """Register an extra-force contributor (penalty contact); dt_crit is recomputed."""
        self._forces.append(contrib)
        self._setup_access()
        self.request_dt_update()

    @property
    def _forces_old(self):
        """Contributors using the whole-mesh `force(model, u, v)` API."""
        return [c for c in self._forces if not hasattr(c, "nodes")]

    def _setup_access(self):
        """Index arrays for the contributors with `nodes(model)` (collective): their nodes' reduced
        dofs become ghosts of this rank's vectors where needed, so a step reads the total u, v there
        and adds their forces through the usual reverse ghost scatter (no extra communication)."""
        parts, glob = [], []
        k = 0
        for c in self._forces:
            if hasattr(c, "nodes"):
                g = np.asarray(c.nodes(self), np.int64).ravel()
                parts.append((c, slice(k, k + g.size)))
                glob.append(g)
                k += g.size
        if not parts:
            self._acc = None
            return
        g = np.concatenate(glob)
        comm = self.comm
        imap = self.V.dofmap.index_map
        n0 = imap.local_range[0]
        # owners answer for the requested global nodes: 2 reduced dofs (+1, 0 = fixed) and X - x0
        req = np.concatenate(comm.allgather(g)) if self._par else g
        ans = np.zeros((req.size, 4))
        mine = (req >= n0) & (req < n0 + self.n_nodes_owned)
        loc = (req[mine] - n0).astype(np.int64)
        rd = self._red_of_dof.reshape(-1, 2)
        ans[mine, :2] = rd[loc] + 1
        ans[mine, 2:] = self.X[loc]
        if self._par:
            ans = comm.allreduce(ans)
            off = np.cumsum([0] + comm.allgather(g.size))[comm.rank]
            ans = ans[off: off + g.size]
        red = np.rint(ans[:, :2]).astype(np.int64) - 1          # (k, 2) global reduced dof, -1 fixed
        mask = (red >= 0).astype(float)
        r = np.maximum(red, 0).ravel()
        r0, n_own = self._r0, self.n_own
        idx = np.where(r >= r0, r - r0, 0)
        off = ((r < r0) | (r >= r0 + n_own)) & (mask.ravel() > 0)
        idx[mask.ravel() == 0] = 0
        if self._par:
            rr = r[off]
            extra = np.setdiff1d(np.setdiff1d(rr, self.ghosts), self._extra_ghosts)
            if comm.allreduce(int(extra.size)):
                self._add_ghosts(extra)                  # collective (every rank, maybe nothing)
            allg = np.concatenate([self.ghosts, self._extra_ghosts])
            order = np.argsort(allg, kind="stable")
            idx[off] = n_own + order[np.searchsorted(allg[order], rr)]
        idx = idx.reshape(-1, 2)
        acc = _NodeAccess(idx=idx, mask=mask, X=ans[:, 2:].copy(), parts=parts)
        E = self.Edot
        acc.aff_rate = np.column_stack([E[0] * acc.X[:, 0] + 0.5 * E[2] * acc.X[:, 1],
                                        0.5 * E[2] * acc.X[:, 0] + E[1] * acc.X[:, 1]]) * mask
        # current fluctuation displacement and half-step velocity at the nodes
        self._scatter_u()
        acc.uc = self._u_arr[idx] * mask
        ext = self._v_ext
        ext[: n_own] = self.v_r
        if self._par:
            self._v_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        acc.vc = ext[idx] * mask
        acc.f_int = np.zeros_like(acc.X)
        self._acc = acc

    def _add_ghosts(self, extra):
        """Extend the ghosted reduced vectors by the global reduced dofs `extra` (sorted, collective
        through the PETSc Vec creation); existing local indices stay valid."""
        self._extra_ghosts = np.union1d(self._extra_ghosts, extra).astype(np.int64)
        allg = np.concatenate([self.ghosts, self._extra_ghosts])
        n_ext = self.n_own + allg.size
        gi = allg.astype(PETSc.IntType)

        def grow(a):
            b = np.zeros(n_ext)
            b[: a.size] = a[: min(a.size, n_ext)]
            return b
        self._u_arr, self._f_arr = grow(self._u_arr), grow(self._f_arr)
        self._v_ext, self._x_ext = grow(self._v_ext), grow(self._x_ext)
        self.u_r = self._u_arr
        size = (self.n_own, self.n_red_global)
        self._u_vec = PETSc.Vec().createGhostWithArray(gi, self._u_arr, size=size, comm=self.comm)
        self._f_vec = PETSc.Vec().createGhostWithArray(gi, self._f_arr, size=size, comm=self.comm)
        self._x_vec = PETSc.Vec().createGhostWithArray(gi, self._x_ext, size=size, comm=self.comm)
        self._v_vec = PETSc.Vec().createGhostWithArray(gi, self._v_ext, size=size, comm=self.comm)
        for name in ("S", "Se"):
            getattr(self, name).resize((3 * self.nc, n_ext))
        self.ST.resize((n_ext, 3 * self.nc))

    # ------------------------------------------------------------------ stepping
    def _internal(self):
        """Strains, stresses and reduced internal (+extra) forces at the current u_r, t."""
        e = self.eps
        E = self.macro_strain()
        for k in range(3):
            e[k].fill(E[k])
        _matvec_add(self.Se, self._u_arr, e.ravel())       # eps = E(t) + B_r u / area
        self.damage.stress(e.T, out=self.sig.T)
        self._f_arr.fill(0.0)
        _matvec_add(self.ST, self.sig.ravel(), self._f_arr)  # f = B_r^T sig
        Ed, P = self.Edot, 0.0
        for k in range(3):                                   # sum of area x stress . dE/dt (no BLAS)
            if Ed[k] != 0.0:
                P += float(Ed[k] * np.einsum("i,i->", self.sig[k], self.cell_area))
        acc = self._acc
        if acc is not None and acc.n:
            E = self.macro_strain()
            X = acc.X
            u = np.empty_like(X)
            u[:, 0] = E[0] * X[:, 0] + 0.5 * E[2] * X[:, 1]
            u[:, 1] = 0.5 * E[2] * X[:, 0] + E[1] * X[:, 1]
            u += acc.uc
            v = acc.vc + acc.aff_rate
            fint = np.zeros_like(X)
            for c, sl in acc.parts:
                fint[sl] -= np.asarray(c.force_at(self, u[sl], v[sl]), float).reshape(-1, 2)
            fint *= acc.mask
            np.add.at(self._f_arr, acc.idx, fint)
            P += _dot(fint, acc.aff_rate)
            acc.f_int = fint
        if self._forces_old:
            u = self.full_displacement()
            v = self.full_velocity()
            fx = np.zeros(2 * self.n_nodes_local)
            for c in self._forces_old:
                fx -= np.asarray(c.force(self, u, v), float).ravel()   # internal = -force on body
            ok = self.dof_local >= 0
            self._f_arr += np.bincount(self.dof_local[ok], weights=fx[ok], minlength=self._f_arr.size)
            own = np.zeros(self.n_nodes_local, bool)
            own[: self.n_nodes_owned] = True
            P += _dot(fx.reshape(-1, 2)[own].ravel(), self._aff_rate[own].ravel())
            self._fx_red = fx
        self._scatter_f()
        return P

    def step(self, n: int = 1):
        """Advance n central-difference steps."""
        alpha = self.options.damping
        t0 = time.perf_counter()
        n_own = self.n_own
        for _ in range(int(n)):
            dt = self.dt
            dtm = dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
            Pn = self._internal()           # this rank's part of V <sig>.dE/dt (+ extra forces)
            if self.nstep > 0:              # partial sums, added over ranks in energy(): no allreduce here
                self._W_int += 0.5 * self._dt_prev * (self._P_prev + Pn)
            self._P_prev = Pn
            a = self._nodal_buf(n_own)
            np.multiply(self._f_arr[:n_own], self.inv_m, out=a)   # -acceleration f_r / m_r
            vm, vp = self.v_r, self._v_prev
            if alpha:
                c = 0.5 * alpha * dtm
                np.multiply(vm, (1.0 - c) / (1.0 + c), out=vp)
                vp -= a * (dtm / (1.0 + c))
                vavg = 0.5 * (vm + vp)
                self._Dd += alpha * dtm * _dot(vavg * self.m_r, vavg)   # this rank's part, summed in energy()
            else:
                a *= dtm
                np.subtract(vm, a, out=vp)
            if self._forces_old:
                # work absorbed by the extra forces over this step: f_n . u_dot dt (midpoint)
                fx = self._fx_red
                ok = self.dof_local >= 0
                fr = np.bincount(self.dof_local[ok], weights=fx[ok], minlength=self._u_arr.size)
                # reverse-scattered reduced force of the contributors on owned dofs
                fr = self._owned_extra(fr)[:n_own]
                vavg = 0.5 * (vm + vp)
                own = slice(0, 2 * self.n_nodes_owned)
                dWc = _dot(fr, vavg) + _dot(fx[own], self._aff_rate[: self.n_nodes_owned].ravel())
                self._Wc += dtm * dWc
            self._v_prev, self.v_r = vm, vp
            np.multiply(vp, dt, out=a)
            self._u_arr[:n_own] += a
            self._scatter_u()
            acc = self._acc
            if acc is not None and acc.n:
                # nodal-access contributors: fluctuation velocity v_{n+1/2} at their nodes from
                # the (ghost-updated) displacements, work of f_n on the midpoint velocity
                uc = self._u_arr[acc.idx]
                uc *= acc.mask
                vplus = (uc - acc.uc) / dt
                self._Wc += dtm * _dot(acc.f_int, 0.5 * (acc.vc + vplus) + acc.aff_rate)
                acc.uc, acc.vc = uc, vplus
            self._dt_prev = dt
            self.t += dt
            self.nstep += 1
            if self.nstep % self.options.check_every == 0:
                self._check_finite()
        self._timings["steps_s"] += time.perf_counter() - t0

    def _nodal_buf(self, n):
        """Work array of n floats for the nodal update (reused across steps)."""
        b = getattr(self, "_nbuf", None)
        if b is None or b.shape[0] != n:
            b = self._nbuf = np.empty(n)
        return b

    def _owned_extra(self, fr_local_ext):
        """Owned part of reduced extra forces after adding ghost contributions (parallel)."""
        if not self._par:
            return fr_local_ext
        arr = self._x_ext
        arr[:] = fr_local_ext
        self._x_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return arr[: self.n_own]

    def _sum(self, x):
        return self.comm.allreduce(x) if self._par else x

    def _check_finite(self):
        s = self._sum(_dot(self._u_arr[: self.n_own], self._u_arr[: self.n_own]))
        if not math.isfinite(s):
            raise SimulationError(
                f"blow-up at step {self.nstep}, t = {self.t:.6g} s: the displacement is not finite "
                f"(dt = {self.dt:.4g} s, dt_crit = {self.dt_crit:.4g} s); history written so far is kept")

    # ------------------------------------------------------------------ outputs
    def energy(self) -> dict:
        """Energies (J/m) at the time of the last computed stress (t_n), and their balance error."""
        # state of the last step: eps/sig at t_n, v_n = (v_{n-1/2} + v_{n+1/2})/2
        vn = 0.5 * (self.v_r + self._v_prev) if self.nstep else self.v_r
        A = self.cell_area
        eps_T = self.eps.T
        loc = np.array([
            _dot(self.w, vn) + 0.5 * _dot(vn * self.m_r, vn),
            _dot(A, self.damage.energy_density(eps_T)),
            _dot(A, self.damage.dissipation_density()),
            _dot(self.w, vn),
            float(self.damage.damaged_count()),
            self._W_int,
            self._Wc,
            self._Dd,
        ])
        g = self.comm.allreduce(loc) if self._par else loc
        e = self.energies
        e["kinetic"] = self.KE_aff + g[0]
        e["elastic"] = g[1]
        e["dissipated"] = g[2]
        e["damping"] = g[7]
        e["contact"] = g[6]                      # _W_int, _Wc, _Dd are this rank's partial sums
        e["external"] = self.KE_aff + g[5] + g[3]
        tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + e["contact"]
        # relative to the larger of the external work (which includes KE(0), the initial kinetic
        # energy of the uniform motion, as in the usual "energy ratio") and the total energy
        e["energy_error"] = abs(e["external"] - tot) / max(abs(e["external"]), tot, 1e-300)
        # the strict variant, relative to the work done since t = 0 only
        e["energy_error_work"] = abs(e["external"] - tot) / max(abs(e["external"] - self.KE_aff), 1e-300)
        e["damaged_cells"] = int(round(g[4]))
        return e

    def averages(self) -> dict:
        """Macro strain E(t_n) and volume-averaged stress (and strain, *_volume) at t_n; eps12 = gamma/2."""
        A = self.cell_area
        loc = np.concatenate([np.einsum("ij,j->i", self.eps, A), np.einsum("ij,j->i", self.sig, A)])
        g = self.comm.allreduce(loc) if self._par else loc
        g /= self.volume
        # the homogenised strain is the imposed macro strain E(t_n) (eqs 4-6: the change of the
        # periodicity vectors); the volume average of the cell strains equals it only while the
        # cell is continuous: once cracks open it misses their opening, so it is kept apart
        E = self.macro_strain(self.t - (self._dt_prev or 0.0))
        out = {"eps11": float(E[0]), "eps22": float(E[1]), "eps12": 0.5 * float(E[2]),
               "sig11": g[3], "sig22": g[4], "sig12": g[5],
               "eps11_volume": g[0], "eps22_volume": g[1], "eps12_volume": 0.5 * g[2]}
        if self.options.bc == "simplified":
            r = self.reaction_stress()
            out["sig11_volume"], out["sig22_volume"] = out["sig11"], out["sig22"]
            out["sig11"], out["sig22"] = r
        return out

    def reaction_stress(self) -> tuple[float, float]:
        """Reaction-based stresses (simplified kind): R_right,x / b and R_top,y / a, Pa."""
        s = PETSc.Vec().createWithArray(np.ascontiguousarray(self.sig.T).ravel(), comm=self.comm)
        f = self.B.createVecRight()
        self.B.multTranspose(s, f)
        fa = f.getArray()
        loc = np.array([fa[self._right_x].sum(), fa[self._top_y].sum()])
        g = self.comm.allreduce(loc) if self._par else loc
        return float(g[0] / self.lengths[1]), float(g[1] / self.lengths[0])

    def row(self) -> dict:
        """One output row: t, averages, energies, damaged cells (CSV columns + energy_error)."""
        t = self.t - (self._dt_prev or 0.0)         # stress/energy state is that of t_n
        r = {"t": t}
        r.update(self.averages())
        e = self.energy()
        r.update({k: e[k] for k in ("kinetic", "elastic", "dissipated", "damping", "external")})
        r["contact"] = e["contact"]
        r["damaged_cells"] = e["damaged_cells"]
        r["energy_error"] = e["energy_error"]
        r["energy_error_work"] = e["energy_error_work"]
        for name, fn in self._row_fields:
            r[name] = fn(self)
        return r

    # ------------------------------------------------------------------ run
    def run(self, t_end: float, writer=None, n_output: int = 200, progress: bool = False,
            stop=None) -> History:
        """Step to t_end, recording n_output rows; stop(model, row) -> True ends early."""
        from .averaging import find_peak
        check_range("t_end", t_end, 0.0, None, lo_open=True)
        hist = History(rows=self.rows)
        # output spacing from the whole run (t = 0 to t_end), so a resumed run writes the same rows;
        # the loop is on time: dt may be lowered on the way (contact stiffness)
        every = max(1, int(math.ceil(t_end / self.dt - 1e-9)) // max(1, int(n_output)))
        t_stop = t_end * (1.0 - 1e-12)
        total = max(1, int(math.ceil((t_end - self.t) / self.dt - 1e-9)))
        bar = _Progress(total, enabled=progress and self.comm.rank == 0)
        t_first = self.t
        if self.nstep == 0:
            self.step(1)
            self._emit(hist, writer)
        stop_now = False
        while self.t < t_stop and not stop_now:
            remaining = max(1, int(math.ceil((t_end - self.t) / self.dt - 1e-9)))
            k = min(every - (self.nstep % every) or every, remaining)
            for _, ev in self._callbacks:
                k = min(k, ev - (self.nstep % ev) or ev)
            self.step(k)
            if self.nstep % every == 0 or self.t >= t_stop:
                row = self._emit(hist, writer)
                bar.update(int(total * (self.t - t_first) / max(t_end - t_first, 1e-300)), row)
                if stop is not None and stop(self, row):
                    stop_now = True
            for fn, ev in self._callbacks:       # after the row: a remesh does not change it
                if self.nstep % ev == 0:
                    res = fn(self)
                    if res is not None and hasattr(res, "node_parent"):
                        self.rebuild(res)
            if any([c.needs_dt_update(self) for c in self._forces if isinstance(c, ForceContributor)]):
                self.request_dt_update()           # collective: every contributor is asked
        bar.close()
        hist.peak = find_peak(hist.rows, self.path.direction)
        hist.timings = self.timings()
        return hist

    def _emit(self, hist, writer):
        t0 = time.perf_counter()
        row = self.row()
        hist.rows.append(row)
        if writer is not None:
            writer.write(row)
        self._timings["output_s"] += time.perf_counter() - t0
        e = row
        tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + e["contact"]
        if not all(math.isfinite(float(x)) for x in row.values()):
            raise SimulationError(f"blow-up at step {self.nstep}, t = {row['t']:.6g} s: non-finite "
                                  f"averages/energies; history written so far is kept")
        if self.nstep > 10 and tot - e["external"] > self.options.blowup_tol * max(e["external"], 1e-300):
            raise SimulationError(
                f"energy growth at step {self.nstep}, t = {row['t']:.6g} s: kinetic+elastic+dissipated"
                f"+damping+contact = {tot:.4g} J/m exceeds the external work {e['external']:.4g} J/m "
                f"by more than {self.options.blowup_tol:.0%} (dt = {self.dt:.4g} s, dt_crit = "
                f"{self.dt_crit:.4g} s); history written so far is kept")
        return row

    def timings(self) -> dict:
        """Wall-clock timings (s) and per-step cost."""
        t = dict(self._timings)
        t["steps"] = self.nstep
        t["per_step_s"] = t["steps_s"] / max(1, self.nstep)
        t["cells_global"] = self.comm.allreduce(self.nc)
        t["cell_updates_per_s"] = t["cells_global"] / max(t["per_step_s"], 1e-300)
        return t

    def info(self) -> dict:
        """Model summary for result files."""
        return {
            "cells": self.comm.allreduce(self.nc), "reduced_dofs": self.n_red_global,
            "dt": self.dt, "dt_crit": self.dt_crit, "dt_crit_element_bound": self.dt_crit_element,
            "volume_m2": self.volume, "bc": self.options.bc, "damage": self._damage_info(),
        }

    def _damage_info(self):
        d = self.damage.info()
        n = self.comm.allreduce(d["n_snapback"])
        d["n_snapback"] = n
        for k, op in (("h_max_min_m", MPI.MIN), ("f_t_eff_min_Pa", MPI.MIN)):
            v = d[k]
            d[k] = self.comm.allreduce(np.inf if v is None else v, op=op)
            d[k] = None if not math.isfinite(d[k]) else d[k]
        d["n_brittle_cells"] = self.comm.allreduce(d["n_brittle_cells"])
        if self.comm.allreduce(bool(self.damage.compressive), op=MPI.LOR):   # same branch on every rank
            d["compressive"] = self._reduce_compressive(d.get("compressive"))
        return d

    def _reduce_compressive(self, c: dict | None) -> dict:
        """The compressive-law summary over all ranks (a rank may hold no brittle cell)."""
        c = c or {}
        out = {}
        for k in ("n_cells", "n_snapback_c", "n_crushed"):
            out[k] = int(self.comm.allreduce(int(c.get(k, 0))))
        for k in ("f_c_eff_min_Pa", "h_max_c_min_m"):
            v = self.comm.allreduce(c.get(k, math.inf), op=MPI.MIN)
            out[k] = v if math.isfinite(v) else None
        for k in ("f_c_Pa", "phi_deg", "G_c_N_per_m"):
            lo, hi = c.get(k, [math.inf, -math.inf])
            lo, hi = self.comm.allreduce(lo, op=MPI.MIN), self.comm.allreduce(hi, op=MPI.MAX)
            out[k] = [lo, hi] if math.isfinite(lo) else None
        out["out_of_plane"] = c.get("out_of_plane", "sigma33 = nu (s11 + s22) of the effective stress")
        return out

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything needed to resume on the same mesh and rank count (numpy arrays)."""
        st = self.damage.state.as_dict()
        return {"u_r": self._u_arr[: self.n_own].copy(), "v_r": self.v_r.copy(), "v_prev": self._v_prev.copy(),
                "t": self.t, "nstep": self.nstep, "dt": self.dt, "dt_prev": -1.0 if self._dt_prev is None else self._dt_prev,
                "W_int": self._W_int, "P_prev": self._P_prev, "Dd": self._Dd, "Wc": self._Wc,
                **{f"damage_{k}": v for k, v in st.items()}}

    def load_state(self, d: dict) -> None:
        """Restore a state_dict (same mesh, same ranks)."""
        if np.asarray(d["u_r"]).size != self.n_own:
            raise InputError("checkpoint", "size mismatch", "a checkpoint of the same mesh and rank count")
        self._u_arr[: self.n_own] = d["u_r"]
        self._scatter_u()
        self.v_r[:] = d["v_r"]
        self._v_prev[:] = d["v_prev"]
        self.t, self.nstep, self.dt = float(d["t"]), int(d["nstep"]), float(d["dt"])
        self._dt_prev = None if float(d["dt_prev"]) < 0 else float(d["dt_prev"])
        self._W_int, self._P_prev, self._Dd, self._Wc = (float(d[k]) for k in ("W_int", "P_prev", "Dd", "Wc"))
        fields = [f.name for f in dataclasses.fields(dmg.DamageState)]
        st = dmg.DamageState(**{k: np.asarray(d[f"damage_{k}"]).copy() for k in fields if f"damage_{k}" in d})
        self.damage.set_state(st)

    # ------------------------------------------------------------------ remesh (fracture)
    def rebuild(self, remesh: Remesh) -> None:
        """Rebuild operators on a new mesh (same cells, duplicated nodes) and transfer the state."""
        t0 = time.perf_counter()
        comm = self.comm
        # old fields, gathered by global node / cell index (insertions are rare)
        imap = self.V.dofmap.index_map
        own = slice(0, self.n_nodes_owned)
        g_nodes = imap.local_to_global(np.arange(self.n_nodes_owned, dtype=np.int32)).astype(np.int64)
        u_old = self.full_displacement()[own] - self._affine(self.macro_strain())[own]
        v_old = self.full_velocity()[own] - self._aff_rate[own]
        ext = self._v_ext                                   # previous half-step velocity (energy() uses both)
        ext[: self.n_own] = self._v_prev
        if self._par:
            self._v_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        vp_old = self._full_from_red(ext)[own]
        gn = np.concatenate(comm.allgather(g_nodes))
        U = np.zeros((imap.size_global, 2))
        Vv = np.zeros((imap.size_global, 2))
        U[gn] = np.concatenate(comm.allgather(u_old))
        Vv[gn] = np.concatenate(comm.allgather(v_old))
        Vp = np.zeros((imap.size_global, 2))
        Vp[gn] = np.concatenate(comm.allgather(vp_old))
        cg = np.concatenate(comm.allgather(self.cell_global))
        old_state = self.damage.state.as_dict()
        old_par = {k: getattr(self.damage, k) for k in ("f_t_nominal",)}
        ncg = self.mesh.topology.index_map(self.mesh.topology.dim).size_global
        S_all = {}
        # the cell strain/stress of the last step (state t_n) travel with their cells, so a row or
        # energy() taken right after a rebuild (before the next step) is not zero
        cellwise = {**old_state, **old_par, **{f"eps{c}": self.eps[c] for c in range(3)},
                    **{f"sig{c}": self.sig[c] for c in range(3)}}
        for k, v in cellwise.items():
            a = np.zeros(ncg)
            a[cg] = np.concatenate(comm.allgather(np.asarray(v, float)))
            S_all[k] = a
        h_all = np.zeros(ncg)
        h_all[cg] = np.concatenate(comm.allgather(self.damage.h))
        # rebuild on the new mesh (energies kept)
        self._build(remesh.rve, periodic_factory=remesh.periodic_factory)
        cp = np.asarray(remesh.cell_parent, np.int64)
        if cp.size != self.nc:
            raise InputError("Remesh.cell_parent", cp.size, f"one entry per owned cell ({self.nc})")
        # rows follow DG0 dof order: cell_parent is given per local cell index
        cp_rows = cp[self.cells]
        self.damage = self._make_damage(h=h_all[cp_rows], warn=False)
        self.damage.set_strength(S_all["f_t_nominal"][cp_rows], warn=False)
        # every history field travels, the compressive ones (kappa_c, omega_c, dc) included
        self.damage.set_state(dmg.DamageState(**{k: S_all[k][cp_rows].copy() for k in old_state}))
        for c in range(3):
            self.eps[c] = S_all[f"eps{c}"][cp_rows]
            self.sig[c] = S_all[f"sig{c}"][cp_rows]
        npar = np.asarray(remesh.node_parent, np.int64)
        u_new, v_new = U[npar], Vv[npar]                  # fluctuation at new local nodes
        # injection onto the reduced dofs (owned): any node of a reduced dof carries its value
        ok = (self.dof_local >= 0) & (self.dof_local < self.n_own)
        self._u_arr[:] = 0.0
        self._u_arr[self.dof_local[ok]] = u_new.ravel()[ok]
        self._scatter_u()
        self.v_r = np.zeros(self.n_own)
        self.v_r[self.dof_local[ok]] = v_new.ravel()[ok]
        self._v_prev = np.zeros(self.n_own)
        self._v_prev[self.dof_local[ok]] = Vp[npar].ravel()[ok]
        self.u_r = self._u_arr
        self._setup_access()
        self._set_dt(keep=True)
        self._timings["rebuilds"] += 1
        self._timings.setdefault("rebuild_s", 0.0)
        self._timings["rebuild_s"] += time.perf_counter() - t0


def _dot(a, b) -> float:
    """Sum of a * b over all entries, without BLAS (einsum's own loop): a BLAS call in the
    step loop wakes OpenBLAS's worker threads, whose spinning slowed a step ~5x on this
    shared 2-core machine (measured, bench/RESULTS.md)."""
    return float(np.einsum("i,i->", np.ravel(a), np.ravel(b)))


def _matvec_add(A, x, y):
    """y += A x for a scipy CSR A, in place (scipy's compiled kernel; no temporaries)."""
    try:
        _csr_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, A.data, x, y)
    except Exception:  # noqa: BLE001 - private scipy API moved: fall back to the public one
        y += A @ x


try:
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover
    _csr_matvec = None


class _Progress:
    """A one-line progress bar on stderr (rank 0)."""

    def __init__(self, total, enabled=True):
        self.total, self.enabled, self.t0, self.last = total, enabled, time.perf_counter(), 0.0

    def update(self, done, row):
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.5 and done < self.total:
            return
        self.last = now
        f = done / max(1, self.total)
        n = int(30 * f)
        eta = (now - self.t0) * (1 - f) / max(f, 1e-9)
        sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {100 * f:5.1f}% step {done}/{self.total} "
                         f"sig11 {row['sig11'] / 1e6:8.2f} MPa sig22 {row['sig22'] / 1e6:8.2f} MPa "
                         f"damaged {row['damaged_cells']} eta {eta:5.0f} s")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
