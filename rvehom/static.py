"""Quasi-static strength path: no mass, no inertia; the same CellLaw as the explicit path. SI units.

    params = StrengthParams(theta_deg=45, static=True, stop_drop=0.8)
    run = run_static(rve, materials, params, csv="curve.csv")
    run.result["peak"]["sig11"], run.result["crack_length"]

Method (docs/static.md): load steps along the macro-strain direction d with a LOCAL (indirect
displacement) control. Each step prescribes the growth of the largest equivalent strain in
the cell: max_i (lambda e_i - thr_i) = Delta_i (thr_i = max(kappa_i, e0_i), Delta_i a share of
cell i's softening span), and the macro-strain magnitude lambda is the unknown. Inside a step,
secant iterations: the per-cell secant stiffness D_sec(omega, eps) of the rotating-crack law
(sigma = D_sec eps exactly, from the trial state of CellLaw.update on the committed history)
gives the fluctuation of a unit macro strain by one sparse solve (K_uu u1 = -K_ud d), the
strain field is linear in lambda, so lambda follows from the control in closed form; repeat
until lambda and the damage are stationary. Because the controlled strain grows monotonically
in the localising cells, the path passes the RVE's snap-back (lambda decreases after the peak).

The whole problem is gathered to rank 0 in a partition-independent order (cells and reduced
dofs sorted by vertex positions from the mesh geometry): every rank count gives the same
matrices, the same factorisations and the same curve, bit for bit. Linear solves: exact low-rank
(Woodbury) updates of one MUMPS Cholesky of the elastic stiffness (ElasticWoodbury), CG as fallback.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

from . import fused, laws
from .averaging import CurveWriter, columns_block, curve_columns, find_peak, loading_measure, max_energy_error
from .errors import InputError, SimulationError
from .laws.tensile import principal
from .ordering import vertex_order
from .popin import POPIN_MODES
from .progress import ProgressLine
from .strength_run import DEFAULT_STRAIN_END, StrengthRun

#: control increment: this share of a cell's softening span (ef - e0) per load step
STEPS_PER_BAND = 25       # first share after the onset: 1/25 of the softening span
STEPS_PER_CRACK = 60       # target: a step dissipates G_f x cell side / this
DEBUG = False
MIN_SHARE = 1.0 / STEPS_PER_BAND   # the share never falls below the first one
MAX_SHARE = 1.0           # at most one softening span per step
PRE_PEAK_SHARE = MIN_SHARE  # at most this share while the loading stress rises to a new maximum: with
                            # larger steps more cells soften together and the peak follows the step size
                            # (docs/static.md, Method item 4: 1/25 is within 0.3-0.9 % of 0.0025; 0.01
                            # within 0.1-0.3 %, but it changed post-peak paths and made 45 deg 3x slower)
MAX_ITER = 60              # secant iterations per step before the increment is halved (16 or an early
                           # stagnation exit: 2x fewer solves on rectangular_95, 5-14x more on the
                           # notched column; docs/static.md)
ANDERSON_M = 5             # iterates kept by the Anderson acceleration of the secant fixed point
MAX_HALVINGS = 6
TOL_RESIDUAL = 1e-4        # relative out-of-balance force of the law's stresses for a converged step
MAX_STEPS = 20000
ELASTIC_ROWS = 10         # rows of the elastic rest of a path with no stretched brittle cell
FULL_SEPARATION = 1e-3     # the run ends once the loading stress is below this share of its peak
#: what the stop drop reads: "stress", the loading stress of the last row (the explicit path's
#: rule: a snap-back dip below (1 - stop_drop) x the peak ends the run, so a crack that pops in
#: and would reload to a higher top is taken as the failure: measured against the explicit pass at
#: 10 1/s, docs/static.md "Stop rule"), or "envelope", the saw-tooth tops (before 2026-12-24: the
#: run went on through such dips, and a later higher top became the peak: +16 to +30 % above the
#: explicit peak on three of 39 committed-mesh cases)
STOP_RULE = "stress"
#: the static peak: the largest row up to the first row whose loading stress is below this share
#: of the maximum so far (a snap-back dip), whatever the stop drop (static_peak)
POPIN_FALL = 0.5
POPIN_MAX_TIME = 40.0          # time units (L / c_s) of a continuation that looks for the arrest
POPIN_MAX_TIME_AT_END = 4.0    # ... of one at the end of the path ("always"): runs, or undecided (the cracks measured
                               # ran within 0.6-2.4; at 315 deg on a 197k-cell cell 10 units cost 35 s, undecided;
                               # pellets 0.6 at 0 deg: the crack arrests and runs after 13.6 units, top +1.7 % above
                               # the explicit peak, the static one -2.4 %: not extended)
POPIN_FALL_NOTE = 0.9         # an undecided continuation that dipped below this share of the maximum gets a note
POPIN_START = 0.9              # ... which starts from the first damaged row at this share of the maximum or above
POPIN_NEAR_MAX = 64            # rows kept for that start (references to their states; the earliest stay)
DEFAULT_STOP_DROP = 0.5    # static runs always end on a drop (there is no time): this one if none given
#                           (the peak does not depend on it: static_peak; a larger drop only lengthens the
#                           post-peak curve)
RESIDUAL_STIFFNESS = 1e-9  # share of C kept in the solver matrix of a cell (never in the stress)
CRACKED_SHARE = 0.5        # a cell counts in the crack length once its strength fell below this share
NEWTON = True              # consistent-tangent Newton first in each step (the secant fixed point as fallback)
NEWTON_MAX_ITER = 6        # Newton iterations of a step before it falls back to the secant iterations
FD_REL = 1e-7              # forward-difference step of the law's tangent, relative to the cell's largest strain
NEWTON_HALVINGS = 0        # retries of a failed Newton step with half the share before the secant (2: the
                           # notched column's path ran 2x longer, same solves on rectangular_95)
NEWTON_DAMPING = 4         # halvings of a Newton update that would damage many more cells
NEWTON_RTOL = (1e-6, 1e-8)   # accuracy of the two solves of a Newton iteration (correction, unit strain)
BATCHED_SOLVES = False     # Woodbury columns by one 3-column solve per cell, y_el from the unit solutions
COLUMN_BATCH = True        # a cell's Woodbury columns in one padded multi-column solve (else three single solves)
BATCH_COLUMNS = 4          # a cell's 3 Woodbury columns are solved as this many (zero-padded: 4 columns cost 2.3 ms each)
ONSET_NUDGE = 0.0          # the first onset's macro magnitude this share beyond the threshold
REDUCED_NEWTON = True      # the Newton iterations on the damaged cells only (_newton_reduced), _newton as fallback
REDUCED_CANDIDATE = 0.9    # live brittle cells at least this share of their threshold are evaluated each iteration,
REDUCED_MAX_CANDIDATES = 3000   # at most this many of them (the nearest),
REDUCED_TOP = 32           # and the live brittle cells nearest to their control target
REDUCED_TOL = 0.5          # the reduced iterations stop at this share of TOL_RESIDUAL (then the whole-mesh check)
REDUCED_SECANT_MAX_ITER = 60   # its iterations before the whole-mesh fallbacks
REDUCED_SECANT = True      # a failed reduced Newton: the secant fixed point on the damaged cells next
REDUCED_THEN_FULL = True   # after a failed reduced Newton, _newton before the secant iterations
SPARSE_NEWTON = True       # a full low-rank set of K_el: _newton on the assembled tangent (one MUMPS LU an iteration)
EVICT_AT = 0.75            # a committed step with the low-rank set above this share of its capacity drops the
                           # set's undamaged cells (0: never; cells then stay in the set for the rest of the run)
REDUCED_MAX_ITER = 12      # reduced Newton iterations of a step before the fallbacks
TOL_CONTROL = 1e-6         # Newton: |max_i e_i / target_i - 1| of the local control at a converged step


class NoStretchedCell(Exception):
    """No live brittle cell is stretched along the path: the rest of the path is elastic (the
    strains are linear in the macro magnitude and no equivalent strain can grow). Carries the
    unit-macro-strain strains e1 and fluctuation u1 of the current secant stiffness."""

    def __init__(self, e1, u1):
        super().__init__("no live brittle cell is stretched along this path")
        self.e1, self.u1 = e1, u1


@dataclass(frozen=True)
class StaticProblem:
    """The gathered cell on rank 0 in canonical order: strain operator G (3 nc, n_red) (rows
    3 c + k: e11, e22, gamma12 of cell c), areas (m^2), tags, free reduced dofs (one node
    pinned for the periodic kind), volume (m^2), lengths (m)."""

    G: sp.csr_matrix
    area: np.ndarray
    tag: np.ndarray
    free: np.ndarray
    volume: float
    lengths: np.ndarray
    n_red: int
    B: np.ndarray | None = None        # (nc, 3, 6) per-cell strain operator on its local dofs
    dofs: np.ndarray | None = None     # (nc, 6) the local dofs' reduced numbers (-1: fixed)
    X: np.ndarray | None = None        # (nc, 3, 2) vertex positions from x0 (m), for a per-tile f_t


def _gather_cells(rve, materials: dict, bc: str):
    """Every rank's cells: vertex positions (from x0, m, from the mesh geometry: bit-identical on
    any partition), global reduced dofs per vertex (-1 fixed) and tags; gathered on rank 0."""
    from .explicit.operators import ReducedOperators

    ops = ReducedOperators(rve, materials, bc)
    comm = ops.comm
    geo = ops.mesh.geometry
    X = geo.x[np.asarray(geo.dofmaps[0])[ops.cells], :2] - ops.x0          # (nc, 3, 2)
    nodes = np.asarray(ops.V.dofmap.list)[ops.cells]                      # (nc, 3) local V nodes
    if ops.nc and np.max(np.abs(X - np.asarray(ops.X)[nodes])) > 1e-9 * np.max(ops.lengths):
        raise InputError("mesh geometry", "vertex order differs from the P1 dofmap", "a P1 (affine) mesh")
    red = np.stack([np.asarray(ops.red_of_dof)[2 * nodes + k] for k in range(2)], axis=2)   # (nc, 3, 2)
    loc = (X, red, np.asarray(ops.cell_tag, np.int32))
    parts = comm.gather(loc, root=0)
    info = (ops.n_red_global, np.asarray(ops.lengths, float), float(ops.volume))
    if comm.rank != 0:
        return None, info
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3)), info


def _canonical(X, red, tag, n_red: int, lengths, bc: str) -> StaticProblem:
    """Rank-independent problem from the gathered cells: cells sorted by their sorted vertex
    positions, reduced dofs renumbered by (smallest vertex position, component)."""
    nc = len(X)
    order_v = vertex_order(X)                           # vertices by x, then y
    Xs = np.take_along_axis(X, order_v[:, :, None], axis=1)
    Rs = np.take_along_axis(red, order_v[:, :, None], axis=1)
    cell_order = np.lexsort(tuple(Xs[:, v, k] for v in (2, 1, 0) for k in (1, 0)))
    Xs, Rs, tag = Xs[cell_order], Rs[cell_order], tag[cell_order]
    # reduced dof renumbering: smallest (x, y) of its vertices, then the component
    flat_red = Rs.reshape(-1)
    flat_x = np.repeat(Xs.reshape(-1, 2), 2, axis=0)
    comp = np.tile(np.arange(2), 3 * nc)
    ok = flat_red >= 0
    r, px, py, cp = flat_red[ok], flat_x[ok, 0], flat_x[ok, 1], comp[ok]
    srt = np.lexsort((py, px, r))
    first = np.concatenate([[True], r[srt][1:] != r[srt][:-1]])
    reps = srt[first]                                     # one (smallest-position) entry per reduced dof
    ured = r[reps]
    if ured.size != n_red:
        raise SimulationError(f"static gather: {ured.size} reduced dofs seen, {n_red} expected")
    rank_of = np.lexsort((cp[reps], py[reps], px[reps]))
    new_of_old = np.empty(n_red, np.int64)
    new_of_old[ured[rank_of]] = np.arange(n_red)
    # P1 strain operator from the vertex positions (exact, per cell)
    x, y = Xs[:, :, 0], Xs[:, :, 1]
    det = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    area = 0.5 * np.abs(det)
    dNdx = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], axis=1) / det[:, None]
    dNdy = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], axis=1) / det[:, None]
    cols = np.where(Rs >= 0, new_of_old[np.maximum(Rs, 0)], -1)         # (nc, 3, 2)
    rows, cc, vals = [], [], []
    c3 = 3 * np.arange(nc)
    for v in range(3):
        for k, (row_off, coef) in enumerate(((0, dNdx[:, v]), (1, dNdy[:, v]))):
            rows.append(c3 + row_off); cc.append(cols[:, v, k]); vals.append(coef)      # noqa: E702
        rows.append(c3 + 2); cc.append(cols[:, v, 0]); vals.append(dNdy[:, v])         # noqa: E702
        rows.append(c3 + 2); cc.append(cols[:, v, 1]); vals.append(dNdx[:, v])         # noqa: E702
    rows, cc, vals = np.concatenate(rows), np.concatenate(cc), np.concatenate(vals)
    keep = cc >= 0
    G = sp.csr_matrix((vals[keep], (rows[keep], cc[keep])), shape=(3 * nc, n_red))
    G.sum_duplicates()
    free = np.ones(n_red, bool)
    if bc == "periodic":
        free[:2] = False                                  # pin the first node (rigid translation)
    B = np.zeros((nc, 3, 6))
    for v in range(3):
        B[:, 0, 2 * v] = B[:, 2, 2 * v + 1] = dNdx[:, v]
        B[:, 1, 2 * v + 1] = B[:, 2, 2 * v] = dNdy[:, v]
    return StaticProblem(G, area, tag, np.flatnonzero(free), float(area.sum()), np.asarray(lengths, float), n_red,
                         B, cols.reshape(nc, 6), X=Xs)


def _effective(lam, mu, eps):
    """Undamaged plane-strain stress (m, 3) of strains eps (m, 3) on cells with Lame lam, mu (m,)."""
    M = lam + 2.0 * mu
    return np.stack([M * eps[:, 0] + lam * eps[:, 1], lam * eps[:, 0] + M * eps[:, 1], mu * eps[:, 2]], axis=1)


def secant_stiffness(law, eps: np.ndarray, omega: np.ndarray, C: np.ndarray | None = None) -> np.ndarray:
    """Per-cell secant stiffness (n, 3, 3) Pa of the rotating-crack law at strains eps (n, 3),
    damage omega (n,): D eps = the law's stress exactly. With the principal frame of s = C eps
    (cos 2phi = c, sin 2phi = s2), g1 = C p (p the major projector), g2 = [1-c, 1+c, -s2]:
    D = C - omega (g1 g1^T / M [s1 > 0] + Mt/4 g2 g2^T [e2 > 0])."""
    t = law.tensile
    C = law.stiffness() if C is None else C.copy()       # C: the law's stiffness(), cached by the caller
    dam = np.flatnonzero(omega > 0)
    if dam.size == 0:
        return C
    lam, mu, M, Mt = t.lam[dam], t.mu[dam], t.M[dam], t.Mt[dam]
    s1, c, s2 = principal(_effective(lam, mu, eps[dam]))
    g1 = np.stack([lam + mu * (1 + c), lam + mu * (1 - c), mu * s2], axis=1)
    g2 = np.stack([1 - c, 1 + c, -s2], axis=1)
    e2 = 0.5 * np.einsum("ij,ij->i", g2, eps[dam])
    om = omega[dam]
    w1 = np.where(s1 > 0, om / M, 0.0)
    w2 = np.where(e2 > 0, 0.25 * om * Mt, 0.0)
    C[dam] -= w1[:, None, None] * g1[:, :, None] * g1[:, None, :] + w2[:, None, None] * g2[:, :, None] * g2[:, None, :]
    return C


class SparseSPD:
    """Solves of a sequence of symmetric positive definite scipy matrices of one pattern (the
    secant stiffness changes on the damaged cells only): conjugate gradients preconditioned by
    the MUMPS Cholesky factorisation of an earlier matrix of the sequence (petsc4py, one
    process), refactorised when CG needs more than REFACTOR_ITS iterations. Measured
    (bench/RESULTS.md 'Static'): a MUMPS Cholesky factorisation is 0.09 s vs 0.25 s for scipy
    splu on a 7.2k-dof periodic cell; a preconditioned CG solve after a few damaged cells
    changed costs a few triangular solves."""

    REFACTOR_ITS = 12
    RTOL = 1e-12

    def __init__(self):
        self.A = self.P = self.ksp = None
        self.pattern = None
        self.kind = "mumps-cholesky-pcg"
        self.factorisations = 0
        self.cg_iterations = 0
        self._refactor = True

    def solve(self, K: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
        """x with K x = b (K: scipy CSR; its pattern is compared with the last one)."""
        from petsc4py import PETSc
        K.sort_indices()
        ip, ix = K.indptr.astype(PETSc.IntType), K.indices.astype(PETSc.IntType)
        same = self.pattern is not None and np.array_equal(self.pattern[0], ip) and np.array_equal(self.pattern[1], ix)
        return self.solve_csr(ip, ix, K.data, b, same)

    def solve_csr(self, ip: np.ndarray, ix: np.ndarray, data: np.ndarray, b: np.ndarray,
                  same: bool = True, x0: np.ndarray | None = None) -> np.ndarray:
        """x with K x = b for K given by sorted CSR arrays (PETSc.IntType indices); same: the
        pattern is the one of the previous call (no check); x0: CG's initial guess (the
        tolerance stays relative to |b|)."""
        from petsc4py import PETSc
        same = same and self.pattern is not None
        if not same:
            self.A = PETSc.Mat().createAIJ(size=(len(ip) - 1,) * 2, csr=(ip, ix, data), comm=PETSc.COMM_SELF)
            self.P = PETSc.Mat().createAIJ(size=(len(ip) - 1,) * 2, csr=(ip, ix, data), comm=PETSc.COMM_SELF)
            for M in (self.A, self.P):
                M.setOption(PETSc.Mat.Option.SYMMETRIC, True)
                M.setOption(PETSc.Mat.Option.SPD, True)
                M.assemble()
            self.ksp = PETSc.KSP().create(PETSc.COMM_SELF)
            self.ksp.setType("cg")
            self.ksp.setTolerances(rtol=self.RTOL, atol=0.0, max_it=200)
            self.ksp.setInitialGuessNonzero(False)
            self.ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            pc = self.ksp.getPC()
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            self.ksp.setOperators(self.A, self.P)
            self.pattern = (ip, ix)
            self._refactor = True
        else:
            self.A.setValuesCSR(ip, ix, data)
            self.A.assemble()
            if self._refactor:
                self.P.setValuesCSR(ip, ix, data)
                self.P.assemble()
        self.ksp.getPC().setReusePreconditioner(not self._refactor)
        if self._refactor:
            self.factorisations += 1
        bb = self.A.createVecRight()
        bb.setArray(np.ascontiguousarray(b))
        x = self.A.createVecLeft()
        self.ksp.setInitialGuessNonzero(x0 is not None)
        if x0 is not None:
            x.setArray(np.ascontiguousarray(x0))
        self.ksp.solve(bb, x)
        its = self.ksp.getIterationNumber()
        self.cg_iterations += its
        if self.ksp.getConvergedReason() < 0:
            if self._refactor:
                if x0 is not None:
                    # the initial guess itself can fail the divergence test: when most of the cell
                    # softened in one step, the last fluctuation is far larger than the new one (a
                    # uniformly failing cell: |b| ~ 1e-2, |K x0| ~ 1e9); once more from zero
                    return self.solve_csr(ip, ix, data, b, same=True, x0=None)
                raise SimulationError(f"static: the linear solve failed (reason {self.ksp.getConvergedReason()})")
            self._refactor = True
            return self.solve_csr(ip, ix, data, b, x0=x0)
        self._refactor = its > self.REFACTOR_ITS
        return x.getArray().copy()



def _mumps_direct(kind: str):
    """A preonly KSP (one process) whose preconditioner is the MUMPS factorisation kind ("cholesky", "lu")."""
    from petsc4py import PETSc
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType(kind)
    pc.setFactorSolverType("mumps")
    return ksp


def _factor_solve(F, B: np.ndarray) -> np.ndarray:
    """F^-1 B for the k columns of B (n, k) in one solve (MUMPS multiple right-hand sides)."""
    from petsc4py import PETSc
    B = np.asfortranarray(B, dtype=float)
    n, k = B.shape
    Bm = PETSc.Mat().createDense((n, k), array=B.ravel(order="F"), comm=PETSc.COMM_SELF)
    X = np.zeros((n, k), order="F")
    Xm = PETSc.Mat().createDense((n, k), array=X.ravel(order="F"), comm=PETSc.COMM_SELF)
    Bm.assemble()
    Xm.assemble()
    try:
        F.matSolve(Bm, Xm)
        return Xm.getDenseArray(readonly=True).copy()
    finally:
        Bm.destroy()
        Xm.destroy()


class SparseLU:
    """Direct solves of a sequence of (non-symmetric) matrices of one CSR pattern: MUMPS LU
    (petsc4py, one process), the symbolic analysis once, a numeric factorisation per matrix.
    The whole-mesh Newton's tangent once the low-rank set of K_el is full (_newton)."""

    def __init__(self, ip: np.ndarray, ix: np.ndarray):
        self.ip, self.ix = ip, ix
        self.A = self.ksp = None
        self.factorisations = 0

    def solve(self, data: np.ndarray, B: np.ndarray) -> np.ndarray | None:
        """X (n, k) with A X = B for A = CSR(ip, ix, data); None if the factorisation fails."""
        from petsc4py import PETSc
        n = len(self.ip) - 1
        if self.A is None:
            self.A = PETSc.Mat().createAIJ(size=(n, n), csr=(self.ip, self.ix, data), comm=PETSc.COMM_SELF)
            self.A.assemble()
            self.ksp = _mumps_direct("lu")
        else:
            self.A.setValuesCSR(self.ip, self.ix, data)
            self.A.assemble()
        self.ksp.setOperators(self.A)
        try:
            self.ksp.setUp()
        except PETSc.Error:
            return None
        self.factorisations += 1
        try:
            out = _factor_solve(self.ksp.getPC().getFactorMatrix(), B)
        except PETSc.Error:
            return None
        return out if np.all(np.isfinite(out)) else None


class ElasticFactor:
    """One Cholesky factorisation of the elastic free-dof stiffness K_el (MUMPS, petsc4py, one
    process) and the solves on it, shared by the static runs of one process on the same cell
    (StaticShared: the angles of a sweep or a surface): K_el does not depend on the direction.
    cell_columns caches each cell's three columns K_el^-1 G_c^T (the Woodbury Z of that cell):
    a cell's columns are always computed the same way (one single-right-hand-side solve each, as
    before the sharing), so a reused column is bit-identical to a recomputed one and a run does not
    depend on the runs before it. A 3-column MUMPS solve (solve_cols) costs about half of three
    single solves, but its round-off differs, and the post-peak path follows round-off
    (docs/static.md "Speed"): it is used for the unit solutions of C* only."""

    MAX_CACHED_DOUBLES = 16_000_000   # the cached Woodbury columns (128 MB) across the runs on this factor

    def __init__(self, ip, ix, data):
        from petsc4py import PETSc
        n = len(ip) - 1
        self.n = n
        self.K = sp.csr_matrix((data, ix, ip), shape=(n, n))
        self.A = PETSc.Mat().createAIJ(size=(n, n), csr=(ip, ix, data), comm=PETSc.COMM_SELF)
        self.A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        self.A.setOption(PETSc.Mat.Option.SPD, True)
        self.A.assemble()
        self.ksp = _mumps_direct("cholesky")
        pc = self.ksp.getPC()
        self.ksp.setOperators(self.A)
        self.ksp.setUp()
        self.F = pc.getFactorMatrix()
        self._b, self._x = self.A.createVecRight(), self.A.createVecLeft()
        self._cols = {}                                   # cell -> (n, 3) K_el^-1 G_c^T
        self.solves = 0

    def solve(self, b: np.ndarray) -> np.ndarray:
        self._b.setArray(np.ascontiguousarray(b))
        self.ksp.solve(self._b, self._x)
        self.solves += 1
        return self._x.getArray().copy()

    def solve_cols(self, B: np.ndarray) -> np.ndarray:
        """K_el^-1 B for the k columns of B (n, k) in one solve (MUMPS multiple right-hand sides)."""
        out = _factor_solve(self.F, B)
        self.solves += B.shape[1]
        return out

    def cells_columns(self, cells: np.ndarray, Gn: sp.csr_matrix) -> tuple[np.ndarray, int]:
        """(K_el^-1 Gn^T (n, 3 len(cells)), the number of cells computed now) for the cells' strain
        rows Gn (3 per cell, free dofs): the cached cells' columns, and for each other cell ONE
        MUMPS multiple-right-hand-side solve of BATCH_COLUMNS columns (its three and zero
        padding): 2.3 ms a column against 4.7-6.1 ms for single solves (14.6k dofs). A cell's
        columns always come from the same call with the same data, so a cached column equals a
        recomputed one on any machine and a run does not depend on the runs before it. (Several
        cells in one solve would be faster still, 1.2 ms a column for 24, but a column's bits
        then depend on its position unless the column count is a multiple of the BLAS kernel's
        width: 4 with OpenBLAS on this machine, unknown on others.)"""
        out = np.empty((self.n, 3 * cells.size), order="F")
        todo = []
        for i, c in enumerate(cells):                            # the cached ones first (storing the
            cached = self._cols.get(int(c))                      # new ones may evict them)
            if cached is None:
                todo.append(i)
            else:
                out[:, 3 * i:3 * i + 3] = cached
        for i in todo:                                          # one call of the same layout per cell
            A = np.zeros((self.n, BATCH_COLUMNS))
            A[:, :3] = Gn[3 * i:3 * i + 3].toarray().T
            X = self.solve_cols(A)
            self.solves -= BATCH_COLUMNS - 3                    # the padding is no solve of a cell
            out[:, 3 * i:3 * i + 3] = X[:, :3]
            self._store(int(cells[i]), np.asfortranarray(X[:, :3]))
        return out, len(todo)

    def _store(self, cell: int, cols: np.ndarray) -> None:
        while self._cols and 3 * self.n * (len(self._cols) + 1) > self.MAX_CACHED_DOUBLES:
            self._cols.pop(next(iter(self._cols)))        # the oldest first (recomputed bit-identically)
        self._cols[cell] = cols

    def cell_columns(self, cell: int, Gc: sp.csr_matrix) -> tuple[np.ndarray, bool]:
        """(K_el^-1 Gc^T (n, 3), computed now) for cell's 3 strain rows Gc (free dofs)."""
        cols = self._cols.get(cell)
        if cols is not None:
            return cols, False
        if BATCHED_SOLVES:
            cols = self.solve_cols(Gc.toarray().T)
        else:
            A = Gc.toarray()
            cols = np.column_stack([self.solve(A[i]) for i in range(3)])
        while self._cols and 3 * self.n * (len(self._cols) + 1) > self.MAX_CACHED_DOUBLES:
            self._cols.pop(next(iter(self._cols)))        # the oldest first (recomputed bit-identically)
        self._cols[cell] = cols
        return cols, True


class ElasticWoodbury:
    """Exact solves of K = K_el - G_d^T W G_d (W block diagonal: the damaged cells' A (C - D))
    with ONE Cholesky factorisation of the elastic K_el (MUMPS, petsc4py, one process) and a
    dense system of size 3 x (damaged cells) (Woodbury / push-through identity):

        K^-1 b = y + Z W (I - S W)^-1 G_d y,   y = K_el^-1 b,  Z = K_el^-1 G_d^T,  S = G_d Z.

    The dense system is restricted to the cells damaged in this iteration (W = 0 elsewhere).

    Z and S grow by 3 columns per newly damaged cell (3 solves with K_el each); W changes in
    every secant iteration at no solve. The right-hand side of a unit macro strain is
    b = b_el + G_d^T W d, so y = y_el + Z (W d) needs no solve either. Used while the damaged
    cells' columns fit in MAX_DOUBLES (else the caller falls back to preconditioned CG)."""

    MAX_DOUBLES = 160_000_000         # Z's size limit (1.28 GB; 128 MB before 2026-12-24: on a 197k-cell
                                      # cell that was 27 damaged cells, and the rest of a run went to CG
                                      # at ~1.3 s a solve: 24 min instead of ~2)
    MAX_RANK_SHARE = 0.25             # the dense system's size at most this share of the dofs
    MAX_DENSE = 1200                  # and at most this size (a dense LU of 1200 ~ 60 ms; the 128 MB
                                      # limit was 1095 on the refined committed 95 % cell)
    REFINE_RTOL = 1e-10               # refinement solves while |b - K x| > this x |b|
    MAX_REFINE = 3                    # then the caller solves by CG (an ill-conditioned capacitance)

    def __init__(self, ip, ix, data, Gfree: sp.csr_matrix, factor: "ElasticFactor | None" = None):
        self.factor = ElasticFactor(ip, ix, data) if factor is None else factor
        self.K = self.factor.K
        self.Gfree = Gfree
        self.n = self.K.shape[0]
        self.cells = np.zeros(0, np.int64)
        self._slot = np.full(Gfree.shape[0] // 3, -1, np.int64)   # slot of each cell, -1: not in the set
        self._Zbuf = np.zeros((self.n, 0), order="F")    # Z's columns, capacity doubled as cells come
        self.Z = self._Zbuf
        self.S = np.zeros((0, 0))
        self.Gd = None
        self.solves = 0                                   # elastic solves of this run
        self.reused = 0                                   # cells whose Z columns came from the shared factor
        self.refinements = 0
        self.failures = 0
        self.evicted = 0                                  # cells dropped from the set (keep_only)

    def kel_solve(self, b: np.ndarray) -> np.ndarray:
        self.solves += 1
        return self.factor.solve(b)

    def fits(self, m: int) -> bool:
        """m cells fit: Z within MAX_DOUBLES and the dense system (3 m) at most MAX_RANK_SHARE
        of the dofs and MAX_DENSE (else a sparse solve is cheaper: e.g. laminate_90, 462 dofs, 304
        damaged cells took 113 s by Woodbury against a few s by CG)."""
        return (3 * m * self.n <= self.MAX_DOUBLES and 3 * m <= self.MAX_RANK_SHARE * self.n
                and 3 * m <= self.MAX_DENSE)

    def add(self, cells: np.ndarray) -> bool:
        """Add the cells not yet in the set (their Z columns); False if they do not fit (the set
        is then left as it is, and this solve goes to CG)."""
        cells = np.asarray(cells, np.int64)
        new = cells[self._slot[cells] < 0]
        if new.size == 0:
            return True
        if not self.fits(self.cells.size + new.size):
            return False
        rows = (3 * new[:, None] + np.arange(3)).ravel()
        Gn = self.Gfree[rows]
        k0, k1 = self.Z.shape[1], self.Z.shape[1] + rows.size
        if k1 > self._Zbuf.shape[1]:
            buf = np.zeros((self.n, max(2 * self._Zbuf.shape[1], k1, 48)), order="F")
            buf[:, :k0] = self.Z
            self._Zbuf = buf
        if COLUMN_BATCH:                               # the new cells' columns in one solve (cached)
            cols, fresh = self.factor.cells_columns(new, Gn)
            self._Zbuf[:, k0:k1] = cols
            self.solves += 3 * fresh
            self.reused += new.size - fresh
        else:
            for i, c in enumerate(new):                # a cell's 3 columns, cached on the shared factor
                cols, fresh = self.factor.cell_columns(int(c), Gn[3 * i:3 * i + 3])
                self._Zbuf[:, k0 + 3 * i:k0 + 3 * i + 3] = cols
                self.solves += 3 * fresh
                self.reused += 1 - fresh
        self._slot[new] = np.arange(k0 // 3, k1 // 3)
        self.cells = np.concatenate([self.cells, new])
        self.Z = self._Zbuf[:, :k1]
        # S = G_d Z grown by its new rows and columns (symmetric: the new columns are the rows' transpose)
        S = np.zeros((k1, k1))
        S[:k0, :k0] = self.S
        S[k0:, :] = _sparse_rows_times(Gn, self.Z)
        S[k0:, k0:] = 0.5 * (S[k0:, k0:] + S[k0:, k0:].T)
        S[:k0, k0:] = S[k0:, :k0].T
        self.S = S
        self.Gd = sp.vstack([self.Gd, Gn], format="csr") if self.Gd is not None else Gn.tocsr()
        return True

    def capacity(self) -> int:
        """The most cells the set can hold (fits)."""
        return int(min(self.MAX_DOUBLES // (3 * max(self.n, 1)), self.MAX_RANK_SHARE * self.n / 3, self.MAX_DENSE // 3))

    def keep_only(self, keep: np.ndarray) -> int:
        """Drop the set's cells that are not in keep (their Z columns, rows and columns of S, rows
        of G_d; the others keep their order, so their products are the same numbers); -> how many
        were dropped. A cell whose Newton iterate damaged it but whose committed state is undamaged
        needs no column (W = 0 there), yet held its place: the set then filled with half of its
        cells undamaged (a 197k-cell cell: 270 cells held, 129 damaged)."""
        stay = self.cells[np.isin(self.cells, np.asarray(keep, np.int64))]
        gone = self.cells.size - stay.size
        if gone == 0:
            return 0
        cols = (3 * self._slot[stay][:, None] + np.arange(3)).ravel()
        k = cols.size
        self._Zbuf[:, :k] = self._Zbuf[:, cols]
        self.Z = self._Zbuf[:, :k]
        self.S = self.S[np.ix_(cols, cols)]
        self.Gd = self.Gd[cols] if k else None
        self._slot[self.cells] = -1
        self._slot[stay] = np.arange(stay.size)
        self.cells = stay
        self.evicted += gone
        return gone

    def slots(self, cells: np.ndarray) -> np.ndarray:
        """The set slots of cells (-1 for a cell not in the set)."""
        return self._slot[np.asarray(cells, np.int64)]

    def solve(self, Wc: np.ndarray, y0: np.ndarray, b: np.ndarray, w0: np.ndarray | None = None) -> np.ndarray:
        """x with K x = b, K = K_el - G_d^T blockdiag(Wc) G_d (Wc: (m, 3, 3) for self.cells),
        K_el^-1 b = y0 + Z w0 given (w0 None: 0); None if not accurate to REFINE_RTOL.
        The one-column case of solve_many."""
        x = self.solve_many(Wc, y0[:, None], b[:, None], None if w0 is None else w0[:, None])
        return None if x is None else x[:, 0]

    def solve_many(self, Wc: np.ndarray, Y0: np.ndarray, B: np.ndarray, W0: np.ndarray | None,
                   rtol: np.ndarray | float | None = None) -> np.ndarray | None:
        """Columns X (n, k) with K X = B for k right-hand sides at once (one dense LU of the
        capacitance; Wc may be non-symmetric, e.g. a consistent tangent), K_el^-1 B = Y0 + Z W0
        given; refined by residual corrections (MAX_REFINE); None if a column misses its rtol (per column; default REFINE_RTOL)."""
        if self.cells.size == 0:
            return Y0
        X = self._apply_many(Wc, Y0, W0)
        nb = np.linalg.norm(B, axis=0) * (self.REFINE_RTOL if rtol is None else np.asarray(rtol))
        for it in range(self.MAX_REFINE + 1):
            R = B - self._matvec_many(Wc, X)
            bad = np.linalg.norm(R, axis=0) > nb
            if not bad.any():
                return X
            if it == self.MAX_REFINE:
                break
            for j in np.flatnonzero(bad):
                self.refinements += 1
                X[:, j] += self._apply_many(Wc, self.kel_solve(R[:, j])[:, None], None)[:, 0]
        self.failures += 1
        return None

    def _apply_many(self, Wc, Y0, W0):
        m, k = self.cells.size, Y0.shape[1]
        act = np.flatnonzero(np.any(Wc.reshape(m, 9) != 0.0, axis=1))
        a = act.size
        coef = np.zeros((3 * m, k)) if W0 is None else W0.copy()
        if a:
            idx = (3 * act[:, None] + np.arange(3)).ravel()
            Wa = Wc[act]
            g = (self.Gd @ Y0)[idx]
            if W0 is not None:
                g += self.S[idx] @ W0
            SW = np.einsum("imk,mkl->iml", self.S[np.ix_(idx, idx)].reshape(3 * a, a, 3), Wa).reshape(3 * a, 3 * a)
            q = np.linalg.solve(np.eye(3 * a) - SW, g)
            coef[idx] += np.einsum("mkl,mlj->mkj", Wa, q.reshape(a, 3, k)).reshape(3 * a, k)
        return Y0 + self.Z @ coef

    def _matvec_many(self, Wc, X):
        m, k = self.cells.size, X.shape[1]
        e = (self.Gd @ X).reshape(m, 3, k)
        return self.K @ X - self.Gd.T @ np.einsum("mkl,mlj->mkj", Wc, e).reshape(3 * m, k)


def _operator(prob: StaticProblem, C: np.ndarray) -> dict:
    """The free-dof stiffness pattern of prob (sorted CSR, PETSc index type), each cell's 36 local
    entries' positions in it (pos, ok), G^T, |G^T| and the data of K_el = sum B^T A C (1 + rho) B."""
    from petsc4py import PETSc
    p = prob
    nf = p.free.size
    fmap = np.full(p.n_red, -1, np.int64)
    fmap[p.free] = np.arange(nf)
    ld = np.where(p.dofs >= 0, fmap[np.maximum(p.dofs, 0)], -1)          # (nc, 6) free numbers
    ii = np.repeat(ld, 6, axis=1)
    jj = np.tile(ld, (1, 6))
    ok = (ii >= 0) & (jj >= 0)
    key = np.where(ok, ii * nf + jj, -1)
    ks = np.sort(key[ok])                                 # unique by a sort (np.unique's hash: 5x slower here)
    ukey = ks[np.concatenate([[True], ks[1:] != ks[:-1]])]
    pos = np.where(ok, np.searchsorted(ukey, np.maximum(key, 0)), -1)   # (nc, 36)
    rows = ukey // nf
    GT = p.G.T.tocsr()
    ops = {"pos": pos, "ok": ok, "ip": np.searchsorted(rows, np.arange(nf + 1)).astype(PETSc.IntType),
           "ix": (ukey % nf).astype(PETSc.IntType), "nnz": ukey.size, "GT": GT, "absGT": abs(GT)}
    Bc = p.B
    W = C * ((1.0 + RESIDUAL_STIFFNESS) * p.area)[:, None, None]
    Ke = np.matmul(np.matmul(Bc.transpose(0, 2, 1), W), Bc).reshape(len(Bc), 36)
    ops["Kel"] = np.bincount(pos[ok], weights=Ke[ok], minlength=ops["nnz"])
    return ops


def _forward_tangent(law4, state4, e: np.ndarray, update=None) -> np.ndarray:
    """Forward-difference tangent (m, 3, 3) Pa of the law at strains e (m, 3): law4 / state4 are
    the m cells' law and state taken four times (the point and its three perturbations, one call;
    step FD_REL x the cell's largest strain); update(law, eps, state): the law's update (default
    CellLaw.update)."""
    update = update or _numpy_update
    m = e.shape[0]
    h = FD_REL * np.maximum(np.max(np.abs(e), axis=1), 1e-300)
    e4 = np.tile(e, (4, 1))
    for k in range(3):
        e4[(k + 1) * m:(k + 2) * m, k] += h
    s4 = update(law4, e4, state4)[0]                         # (per-cell law: the same as 4 calls)
    s0 = s4[:m]
    D = np.empty((m, 3, 3))
    for k in range(3):
        D[:, :, k] = (s4[(k + 1) * m:(k + 2) * m] - s0) / h[:, None]
    return D


def _sparse_rows_times(G: sp.csr_matrix, Z: np.ndarray) -> np.ndarray:
    """G @ Z for a few sparse rows G and a tall dense Z (any memory order) without copying Z:
    scipy's sparse @ dense first copies Z to C order (20 MB for 14.6k dofs x 168 columns, on each
    new cell of the low-rank set); here only the rows G touches are gathered and multiplied by G
    on those columns (the same entries in the same order: the same bits as G @ Z)."""
    G = G.tocsr()
    cols, inv = np.unique(G.indices, return_inverse=True)
    Gc = sp.csr_matrix((G.data, inv.ravel(), G.indptr), shape=(G.shape[0], cols.size))
    return Gc @ np.ascontiguousarray(Z[cols])


def _numpy_update(law, eps: np.ndarray, state):
    """CellLaw.update(eps, state): the numpy law (pure)."""
    return law.update(eps, state)


class _Anderson:
    """Anderson acceleration of a fixed point x -> g(x) with the last m differences (type II):
    next(x, g(x)) gives the next iterate (the plain g(x) until there is a difference)."""

    def __init__(self, m: int):
        self.m = m
        self.X, self.F = [], []
        self.x_old = self.f_old = None

    def next(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        fk = gx - x
        if self.x_old is not None:
            self.X.append(x - self.x_old)
            self.F.append(fk - self.f_old)
            if len(self.X) > self.m:
                self.X.pop(0)
                self.F.pop(0)
        self.x_old, self.f_old = x, fk
        if self.X:
            dF = np.array(self.F).T
            gam = np.linalg.lstsq(dF, fk, rcond=None)[0]
            return x + fk - (np.array(self.X).T + dF) @ gam
        return gx


class StaticShared:
    """Set-up shared by the static runs of one process on one cell (the same mesh, tags,
    materials, boundary kind, law and refinement): the refined cell and its refinement block,
    the gathered canonical problem, the stiffness pattern and K_el, its factorisation with the
    unit elastic solutions and the cells' Woodbury columns, and the elastic C*. None of it
    depends on the direction, so the angles of a sweep or a surface pay it once; a run gives the
    same numbers with or without it (tests/test_static.py)."""

    def __init__(self):
        self.rve = self.refinement = self.gathered = self.info = self.prob = None
        self.ops = self.factor = self.B3 = self.Y3 = self.Cstar = self.Gfree = None
        self.t_refine = self.t_gather = 0.0


class StaticModel:
    """The static path's state on rank 0: problem, law, history, counters."""

    def __init__(self, prob: StaticProblem, materials: dict, direction, law_name: str, snap_margin: float,
                 steps_per_band: int = STEPS_PER_BAND, shared: "StaticShared | None" = None,
                 kernel: str = "numpy"):
        self.prob = prob
        self.materials = materials
        if kernel not in fused.KERNELS:
            raise InputError("kernel", kernel, f"one of {fused.KERNELS}")
        #: the law's update at every law call of the path: the compiled law (fused.law_update, the
        #: same bits as the numpy law with linear softening) or CellLaw.update
        self.kernel = kernel
        self.law_update = fused.law_update if kernel == "compiled" else _numpy_update
        self.law_take = fused.law_take if kernel == "compiled" else (lambda law, idx: law.take(idx))
        self.d = np.asarray(direction, float)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # per-tile f_t (rvehom.laws.scatter) when a phase scatters: the cells are all here, canonical order
            ft, self.strength_field = laws.strength_field(materials, prob.tag, prob.X, prob.lengths) \
                if prob.X is not None else (None, None)
            self.law = laws.from_materials(materials, prob.tag, prob.area, law=law_name, snap_margin=snap_margin,
                                           **({"f_t": ft} if ft is not None else {}))
        self.warnings = [str(w.message) for w in caught]
        self.state = self.law.initial_state()
        self.n = prob.area.size
        self.lam = 0.0
        self.u = np.zeros(prob.n_red)
        self.eps = np.zeros((self.n, 3))
        self.sig = np.zeros((self.n, 3))
        self.work = 0.0
        self.solves = 0
        self.iterations = 0
        self.halvings = 0
        self.unconverged = 0
        self.nstep = 0
        self.steps_per_band = steps_per_band
        t = self.law.tensile
        self.brittle = np.flatnonzero(t.brittle)
        self.span = np.full(self.n, np.inf)              # the softening span (strain) of each brittle cell
        bb = t.brittle
        self.span[bb] = (t.ef[bb] - t.e0[bb]) if t.law == "linear" else 3.0 * t.es[bb]
        self.solver = SparseSPD()
        self.newton = NEWTON
        self.newton_best = None                          # (u, lambda) of the last Newton's best iterate
        self._commits = 0                                # commits so far (the committed state's version)
        self.newton_steps = 0                            # steps converged by Newton
        self.newton_iterations = 0                       # Newton iterations (converged steps and fallbacks)
        self.newton_fallbacks = 0                        # steps handed to the secant iterations
        self.newton_dampings = 0
        self.newton_halvings = 0                         # Newton steps retried with half the share
        self.newton_overshoots = 0
        self.newton_reversals = 0                        # Newton steps rejected for a lambda <= 0
        self.wood_full = False                           # the low-rank set of K_el can take no more cells
        self._lu = None                                  # SparseLU of the whole-mesh tangent (_newton)
        self.sparse_newton_iterations = 0                # _newton iterations on the assembled tangent
        self.newton_full_checks = 0                      # whole-mesh checks of the reduced Newton
        self.reduced_fallbacks = 0                       # reduced steps handed to _newton
        self.reduced_secant_steps = 0                    # steps converged by _secant_reduced
        self.reduced_secant_iterations = 0
        self.secant_iterations = 0
        self.t_solve = 0.0
        self.t_assemble = 0.0
        self._setup_operator(shared)

    def _setup_operator(self, shared: "StaticShared | None" = None) -> None:
        """The free-dof stiffness pattern (CSR), each cell's 36 local entries' positions in it,
        and the data of the undamaged (elastic) stiffness K_el: a secant stiffness is then
        K_el minus the damaged cells' element matrices (only those are recomputed). Taken from
        shared when it has them (the same cell and materials: they do not depend on the direction)."""
        self.C = self.law.stiffness()
        ops = shared.ops if shared is not None else None
        if ops is None:
            ops = _operator(self.prob, self.C)
            if shared is not None:
                shared.ops = ops
        self._pos, self._ok, self._ip, self._ix, self._nnz = ops["pos"], ops["ok"], ops["ip"], ops["ix"], ops["nnz"]
        self.GT, self.absGT, self._Kel = ops["GT"], ops["absGT"], ops["Kel"]
        self.shared = shared
        self._first_solve = True
        self._u1_last = None                              # the last unit fluctuation: CG's initial guess
        self.wood = None                                  # ElasticWoodbury, built at the first solve
        self.linear = "woodbury"                          # "pcg": CG on the assembled matrix for every solve
        self.cg_fallbacks = 0                             # solves by CG (too many damaged cells, ill-conditioned)

    def elastic_factor(self) -> ElasticFactor:
        """The one factorisation of K_el (the shared one when there is one) and the unit elastic
        solutions (free dofs): B3[:, k] = -(G^T A C e_k), Y3 = K_el^-1 B3 (one 3-column solve), k
        over the Voigt unit strains; a direction's b_el = B3 d and y_el = Y3 d need no solve."""
        sh = self.shared if self.shared is not None else StaticShared()
        if sh.factor is None:
            p = self.prob
            sh.factor = ElasticFactor(self._ip, self._ix, self._Kel)
            sh.B3 = np.column_stack([-(self.GT @ (self.C[:, :, k] * p.area[:, None]).ravel())[p.free]
                                     for k in range(3)])
            sh.Y3 = sh.factor.solve_cols(sh.B3)
        if self.shared is None:
            self.shared = sh
        return sh.factor

    def elastic_C(self) -> np.ndarray:
        """The homogenised elastic C* (3, 3) Pa of this cell from the unit elastic solutions
        (elastic_factor): column k is the mean stress of the unit strain e_k plus its periodic
        (or restrained) fluctuation; K_el carries the factor 1 + RESIDUAL_STIFFNESS, undone here.
        Equals rvehom.elastic's implicit C* of the same mesh (tests/test_static.py)."""
        self.elastic_factor()
        sh, p = self.shared, self.prob
        if sh.Cstar is None:
            U = np.zeros((p.n_red, 3))
            U[p.free] = (1.0 + RESIDUAL_STIFFNESS) * sh.Y3
            E = np.eye(3)[None, :, :] + (p.G @ U).reshape(self.n, 3, 3)        # (cell, component, k)
            sh.Cstar = np.einsum("n,nij,njk->ik", p.area, self.C, E) / p.volume
        return sh.Cstar

    def _element_sum(self, cells: np.ndarray, W: np.ndarray) -> np.ndarray:
        """CSR data of sum over cells of B_c^T W_c B_c (W: (len(cells), 3, 3))."""
        B = self.prob.B[cells]
        Ke = np.matmul(np.matmul(B.transpose(0, 2, 1), W), B).reshape(len(cells), 36)
        ok = self._ok[cells]
        return np.bincount(self._pos[cells][ok], weights=Ke[ok], minlength=self._nnz)

    # ------------------------------------------------------------------ one linear solve
    def unit_strain(self, D: np.ndarray) -> np.ndarray:
        """Cell strains (n, 3) of a unit macro strain along d in equilibrium with stiffness D.
        The operator is K_el - sum over the damaged cells of B^T A (C - D) B (only the cells
        whose D differs from C enter): exact low-rank (Woodbury) solves on one factorisation of
        K_el while the damaged cells are few, else preconditioned CG on the assembled matrix
        (docs/static.md 'Linear algebra')."""
        p = self.prob
        t0 = time.perf_counter()
        dW = self.C - D
        dam = np.flatnonzero(np.any(dW.reshape(self.n, 9) != 0.0, axis=1))
        dWa = dW[dam] * p.area[dam, None, None]
        f = p.free
        u = np.zeros(p.n_red)
        x = None
        if self.linear == "woodbury":
            if self.wood is None:
                fac = self.elastic_factor()
                if self.shared.Gfree is None:
                    self.shared.Gfree = p.G[:, f].tocsr()
                self.wood = ElasticWoodbury(self._ip, self._ix, self._Kel, self.shared.Gfree, factor=fac)
                if BATCHED_SOLVES:
                    self._b_el, self._y_el = self.shared.B3 @ self.d, self.shared.Y3 @ self.d
                else:
                    self._b_el = -(self.GT @ (np.einsum("nij,j->ni", self.C, self.d) * p.area[:, None]).ravel())[f]
                    self._y_el = self.wood.kel_solve(self._b_el)
            w = self.wood
            if w.add(dam):
                Wc = np.zeros((w.cells.size, 3, 3))
                Wc[w.slots(dam)] = dWa
                Wd = np.einsum("mkl,l->mk", Wc, self.d).ravel()
                b = self._b_el + (w.Gd.T @ Wd if w.cells.size else 0.0)
                x = w.solve(Wc, self._y_el, b, Wd)
            if x is None:
                self.cg_fallbacks += 1
                if DEBUG:
                    print("   woodbury: no accurate solve or too many damaged cells:", dam.size, "-> CG")
        t1 = time.perf_counter()
        if x is None:
            data = self._Kel - self._element_sum(dam, dWa) if dam.size else self._Kel
            rhs = -(self.GT @ (np.einsum("nij,j->ni", D, self.d) * p.area[:, None]).ravel())
            t1 = time.perf_counter()
            x = self.solver.solve_csr(self._ip, self._ix, data, rhs[f], same=not self._first_solve,
                                      x0=self._u1_last)
            self._first_solve = False
        u[f] = x
        self._u1_last = x.copy()
        self.solves += 1
        t2 = time.perf_counter()
        self.t_assemble += t1 - t0
        self.t_solve += t2 - t0
        return self.d[None, :] + (p.G @ u).reshape(-1, 3), u

    def linear_counts(self) -> dict:
        """How the linear solves were done (result file)."""
        w = self.wood
        return {"linear_solver": self.linear if w is not None else "none",
                "elastic_solves": w.solves if w else 0, "woodbury_cells": int(w.cells.size) if w else 0,
                "woodbury_refinements": w.refinements if w else 0, "woodbury_to_cg": w.failures if w else 0,
                "woodbury_evicted": w.evicted if w else 0,
                "woodbury_cells_reused": w.reused if w else 0,
                "cg_fallback_solves": self.cg_fallbacks, "sparse_newton_iterations": self.sparse_newton_iterations,
                "sparse_lu_factorisations": self._lu.factorisations if self._lu is not None else 0}

    def strain_of(self, u: np.ndarray, lam: float) -> np.ndarray:
        """Cell strains (n, 3) of the fluctuation u (reduced dofs, m) under the macro strain lam d."""
        return lam * self.d[None, :] + (self.prob.G @ u).reshape(-1, 3)

    def residual(self, sig: np.ndarray) -> float:
        """Relative out-of-balance force of cell stresses sig on the free dofs:
        |G^T (A sig)| / |G^T (A |sig|)| (2-norms). The force G^T (A sig) on the free dofs is kept
        (self.last_force, with the sig it belongs to) for the Newton iteration that follows."""
        p = self.prob
        As = sig * p.area[:, None]
        r = (self.GT @ As.ravel())[p.free]
        self.last_force = (sig, r)
        scale = (self.absGT @ np.abs(As).ravel())[p.free]
        self.last_scale = float(np.linalg.norm(scale))
        return float(np.linalg.norm(r) / max(self.last_scale, 1e-300))

    def force(self, sig: np.ndarray) -> np.ndarray:
        """G^T (A sig) on the free dofs (the one residual just computed for this sig, if so)."""
        last = getattr(self, "last_force", None)
        if last is not None and last[0] is sig:
            return last[1]
        return (self.GT @ (sig * self.prob.area[:, None]).ravel())[self.prob.free]

    def exhausted(self) -> np.ndarray:
        """Cells whose tensile strength is spent (linear: kappa >= ef; exponential: f <= 1e-3 f_t)."""
        return self.law.failed(self.state, 1e-3)

    def eq_strain(self, eps: np.ndarray) -> np.ndarray:
        """Equivalent strain <s1>/M of the brittle cells (the law's history measure)."""
        b = self.brittle
        t = self.law.tensile
        s1, _, _ = principal(_effective(t.lam[b], t.mu[b], eps[b]))
        return np.maximum(s1, 0.0) / self.law.tensile.M[b]

    # ------------------------------------------------------------------ Newton
    def law_tangent(self, eps: np.ndarray, cells: np.ndarray, state0) -> np.ndarray:
        # state0 is the committed state (self.state): the subset's law and state are cached per commit
        """Consistent tangent (m, 3, 3) Pa of CellLaw.update on the committed state0 at the strains
        eps of cells (forward differences: 4 law evaluations on those cells only, so it is exactly
        the shared law's tangent, with no law code of its own)."""
        key = (self._commits, cells.tobytes())
        if getattr(self, "_tangent_key", None) != key:       # the subset's law and state, once per set
            four = np.tile(cells, 4)                          # the point and its 3 perturbations: one call
            self._tangent_key, self._tangent_sub = key, (self.law_take(self.law, four), state0.take(four))
        return _forward_tangent(*self._tangent_sub, eps[cells], self.law_update)

    def _newton(self, target: np.ndarray, live: np.ndarray, predictor: tuple | None):
        """Consistent-tangent Newton on (u, lambda) with the local control as a bordered constraint:
        R(u, lambda) = G^T A sigma = 0 and e_c / target_c = 1 for the controlling cell c (the live
        brittle cell with the largest e_i / target_i at the iterate). The tangent K_t = K_el -
        G_d^T A (C - D_t) G_d (D_t of law_tangent on the damaged cells) is solved by the low-rank
        updates of the one elastic factorisation with two right-hand sides (-R and the unit macro
        strain): du = a + dlambda b, dlambda from the linearised control. Returns the step's
        (lambda, u, strains, stresses, trial state), or None (not converged in NEWTON_MAX_ITER,
        a solve that misses its accuracy, no stretched cell): the caller then runs the secant
        iterations."""
        p, w = self.prob, self.wood
        f = p.free
        t = self.law.tensile
        state0 = self.state
        u, lam = (self.u.copy(), self.lam) if predictor is None else (predictor[0].copy(), float(predictor[1]))
        bl = self.brittle[live]
        tg = target[live]
        lb, mb, Mb = t.lam[bl], t.mu[bl], t.M[bl]
        eps = self.strain_of(u, lam)
        sig, st = self.law_update(self.law, eps, state0)
        res = self.residual(sig)
        self.newton_best, best = None, np.inf
        for _ in range(NEWTON_MAX_ITER + 1):
            s1, co, s2 = principal(_effective(lb, mb, eps[bl]))
            ratio = np.maximum(s1, 0.0) / (Mb * tg)
            c = int(np.argmax(ratio))
            gc = float(ratio[c] - 1.0)
            if res + abs(gc) < best:                     # the secant fallback starts from the best iterate
                self.newton_best, best = (u, lam), res + abs(gc)
            if DEBUG:
                print(f"   newton {_} lam {lam:.6e} res {res:.2e} ctrl {gc:.2e} cell {bl[c]} ndam {st.damaged.size}")
            if not np.isfinite(res) or res > 1.0:
                return self._newton_fail("diverged")
            if res <= TOL_RESIDUAL and abs(gc) <= TOL_CONTROL:
                return lam, u, eps, sig, st
            if _ == NEWTON_MAX_ITER:
                return self._newton_fail("not converged")
            t0 = time.perf_counter()
            sub = st.damaged
            Dt = self.law_tangent(eps, sub, state0)
            if SPARSE_NEWTON and (self.wood_full or not w.fits(np.union1d(w.cells, sub).size)):
                # the low-rank set of K_el can take no more cells: the same Newton iteration on the
                # assembled tangent, one LU each, for the rest of the run (the set is frozen from here:
                # commit drops undamaged cells (EVICT_AT) only while it is not full)
                self.wood_full = True
                X, why = self._sparse_tangent_solve(sub, Dt, self.force(sig)), "sparse tangent solve failed"
                self.sparse_newton_iterations += 1
            else:
                if not w.add(sub):
                    return self._newton_fail("low-rank set full")
                X, why = self._woodbury_tangent_solve(w, sub, Dt, u, lam, eps, sig), "inaccurate tangent solve"
            self.solves += 1
            self.newton_iterations += 1
            self.iterations += 1
            self.t_solve += time.perf_counter() - t0
            if X is None:
                return self._newton_fail(why)
            # the linearised control over every live brittle cell: r_i = s1_i / (M_i target_i) is
            # alpha_i + beta_i dlam after du = a + dlam b; {dlam: max_i r_i <= 1} = [x_lo, x_hi];
            # the control is met at either end: take the one nearer the iterate (dlam = 0)
            U = np.zeros((p.n_red, 2))
            U[f] = X
            E = (p.G @ U).reshape(self.n, 3, 2)[bl]
            g1 = np.stack([lb + mb * (1 + co), lb + mb * (1 - co), mb * s2], axis=1) / (Mb * tg)[:, None]
            alpha = s1 / (Mb * tg) + np.einsum("ik,ik->i", g1, E[:, :, 0])
            beta = g1 @ self.d + np.einsum("ik,ik->i", g1, E[:, :, 1])
            dlam = self._control_dlam(alpha, beta)
            if dlam is None:
                return self._newton_fail("no control point")
            du = X[:, 0] + dlam * X[:, 1]
            # damped (halved) when the update would damage many more cells (an overshoot: each new
            # cell costs 3 elastic solves for the low-rank set) or, after the first iteration, raise
            # the out-of-balance force (a line search against the cycling of the loading set)
            nd = st.damaged.size
            for _h in range(NEWTON_DAMPING + 1):
                un = u.copy()
                un[f] += du
                en = self.strain_of(un, lam + dlam)
                sn, stn = self.law_update(self.law, en, state0)
                rn = self.residual(sn)
                if _h == NEWTON_DAMPING or (stn.damaged.size <= nd + 4 + nd // 10 and (_ == 0 or rn < res)):
                    break
                du, dlam = 0.5 * du, 0.5 * dlam
                self.newton_dampings += 1
            u, lam, eps, sig, st, res = un, lam + dlam, en, sn, stn, rn
        return None

    def _sparse_tangent_solve(self, sub: np.ndarray, Dt: np.ndarray, Rf: np.ndarray) -> np.ndarray | None:
        """X (free dofs, 2): K_t X = [-R, b_t] on the assembled tangent K_t = K_el - sum over the
        damaged cells sub of B^T A (C - D_t) B (MUMPS LU; D_t need not be symmetric), b_t the unit
        macro strain's right-hand side -G^T A D_t d; None if the factorisation fails."""
        p = self.prob
        Wa = (self.C[sub] - Dt) * p.area[sub, None, None]
        data = self._Kel - self._element_sum(sub, Wa) if sub.size else self._Kel
        D = self.C.copy()
        D[sub] = Dt
        b = -(self.GT @ (np.einsum("nij,j->ni", D, self.d) * p.area[:, None]).ravel())[p.free]
        if self._lu is None:
            self._lu = SparseLU(self._ip, self._ix)
        return self._lu.solve(data, np.column_stack([-Rf, b]))

    def _woodbury_tangent_solve(self, w, sub, Dt, u, lam, eps, sig) -> np.ndarray | None:
        """X (free dofs, 2) of _newton's tangent solves by the low-rank updates of K_el (the cells
        sub already in w's set); None if a column misses its accuracy."""
        p = self.prob
        f = p.free
        Wc = np.zeros((w.cells.size, 3, 3))
        Wc[w.slots(sub)] = (self.C[sub] - Dt) * p.area[sub, None, None]
        Wd = np.einsum("mkl,l->mk", Wc, self.d).ravel()
        Rf = self.force(sig)
        # K_el^-1 (-R) with no solve: sigma = C eps - r/A, r nonzero on the damaged cells only, so
        # -R = lam b_el - K_el u / (1 + rho) + G_d^T r, i.e. K_el^-1 (-R) = lam y_el - u / (1 + rho) + Z r
        r = np.zeros((w.cells.size, 3))
        r[w.slots(sub)] = (np.einsum("mkl,ml->mk", self.C[sub], eps[sub]) - sig[sub]) \
            * p.area[sub, None]
        Y0 = np.column_stack([lam * self._y_el - u[f] / (1.0 + RESIDUAL_STIFFNESS), self._y_el])
        W0 = np.column_stack([r.ravel(), Wd])
        B = np.column_stack([-Rf, self._b_el + (w.Gd.T @ Wd if w.cells.size else 0.0)])
        return w.solve_many(Wc, Y0, B, W0, rtol=NEWTON_RTOL)

    def _control_dlam(self, alpha: np.ndarray, beta: np.ndarray) -> float | None:
        """dlam of the linearised control r_i = alpha_i + beta_i dlam over the live brittle cells:
        {dlam: max_i r_i <= 1} = [x_lo, x_hi]; the end nearer the iterate (dlam = 0), or the dlam
        of the least overshoot when the interval is empty; None when no cell bounds it."""
        up, dn = beta > 0, beta < 0
        x_hi = float(np.min((1.0 - alpha[up]) / beta[up])) if up.any() else np.inf
        x_lo = float(np.max((1.0 - alpha[dn]) / beta[dn])) if dn.any() else -np.inf
        if not (np.isfinite(x_lo) or np.isfinite(x_hi)):
            return None
        if x_lo > x_hi:
            # the linearised cells overshoot for every dlam: the dlam of the least overshoot
            # (the minimum of the convex max_i (alpha_i + beta_i dlam), by golden sections)
            lo, hi = x_hi, x_lo
            # only the cells that can attain the maximum on [lo, hi] (their larger end value at
            # least the envelope's lower bound max_j min(end values)): the same maxima, exactly
            f_lo, f_hi = alpha + beta * lo, alpha + beta * hi
            env_lo = float(np.max(np.minimum(f_lo, f_hi)))
            top = np.maximum(f_lo, f_hi) >= env_lo - 1e-9 * abs(env_lo)        # (a margin for round-off)
            a_t, b_t = alpha[top], beta[top]
            for _g in range(60):
                m1, m2 = lo + 0.382 * (hi - lo), hi - 0.382 * (hi - lo)
                if np.max(a_t + b_t * m1) <= np.max(a_t + b_t * m2):
                    hi = m2
                else:
                    lo = m1
            dlam = 0.5 * (lo + hi)
            self.newton_overshoots += 1
        else:
            dlam = x_lo if abs(x_lo) < abs(x_hi) else x_hi
        return dlam

    # ------------------------------------------------------------------ Newton on the damaged cells
    def _reduced_setup(self) -> None:
        """E0 (n, 3): the cell strains of a unit macro strain with the elastic fluctuation
        kappa y_el (kappa = 1 + RESIDUAL_STIFFNESS undoes K_el's factor), and the brittle index of
        each cell: the reduced Newton's strains are lam E0 + kappa G Z r."""
        if getattr(self, "_E0", None) is None:
            p = self.prob
            U = np.zeros(p.n_red)
            U[p.free] = (1.0 + RESIDUAL_STIFFNESS) * self._y_el
            self._E0 = self.d[None, :] + (p.G @ U).reshape(-1, 3)
            self._bidx = np.full(self.n, -1, np.int64)
            self._bidx[self.brittle] = np.arange(self.brittle.size)

    def _candidates(self, ehat: np.ndarray, thr: np.ndarray, target: np.ndarray, live: np.ndarray) -> np.ndarray:
        """The cells the reduced Newton evaluates besides the low-rank set (global indices): the
        live brittle cells whose equivalent strain ehat is at least REDUCED_CANDIDATE of their
        threshold thr (those that may start to damage in this step), at most REDUCED_MAX_CANDIDATES
        of them (the nearest), and the REDUCED_TOP ones nearest to their control target (the
        next controlling cell, also after a reload when every live cell unloads)."""
        b = self.brittle
        q = np.where(live, ehat / thr, -np.inf)
        near = np.flatnonzero(q >= REDUCED_CANDIDATE)
        if near.size > REDUCED_MAX_CANDIDATES:
            near = near[np.argpartition(-q[near], REDUCED_MAX_CANDIDATES - 1)[:REDUCED_MAX_CANDIDATES]]
        qt = np.where(live, ehat / target, -np.inf)
        k = min(REDUCED_TOP, int(np.count_nonzero(live)))
        top = np.argpartition(-qt, k - 1)[:k] if k else np.zeros(0, np.int64)
        return b[np.union1d(near, top)]

    def _reduced_view(self, V: np.ndarray) -> SimpleNamespace:
        """The reduced Newton's data on the evaluated cells V (sorted global indices, the
        low-rank set among them): their law and committed state, their strain rows G_V on the
        free dofs they touch (Gv, used), H = G_V Z (3|V|, 3m), C, area, E0, brittle index, and
        G_d G_d^T (3m, 3m) for the norm of the out-of-balance force G_d^T F."""
        w = self.wood
        rows = (3 * V[:, None] + np.arange(3)).ravel()
        Gv = self.shared.Gfree[rows].tocsc()
        used = np.flatnonzero(np.diff(Gv.indptr))           # the dofs of V's cells: only those rows of Z
        Gv = Gv[:, used].tocsr()
        return SimpleNamespace(law=self.law_take(self.law, V), state0=self.state.take(V), Gv=Gv, used=used,
                               H=Gv @ w.Z[used], C=self.C[V], A=self.prob.area[V], E0=self._E0[V],
                               b=self._bidx[V],
                               GG=(w.Gd @ w.Gd.T).toarray() if w.cells.size else np.zeros((0, 0)))

    def _newton_reduced(self, target: np.ndarray, live: np.ndarray, predictor: tuple | None):
        """The consistent-tangent Newton of _newton written on the damaged cells only.

        The cells outside the low-rank set are elastic, so with the cells' stress drops
        r = A (C eps - sigma) on the set (3 m values) the equilibrium fluctuation is exactly
        u = kappa (lam y_el + Z r) (no solve), and the strains are eps = lam E0 + kappa G Z r.
        The unknowns are (r, lam); the equations F = r - A (C eps - sigma(eps)) = 0 on the set
        and the local control, linearised as in _newton (the law's forward-difference tangent,
        the same interval rule for dlam, the same damping). The full out-of-balance force is
        exactly G_d^T F, so its norm needs no pass over the mesh. An iteration evaluates the law
        on the evaluated cells V only: the set and the candidates (live brittle cells whose
        equivalent strain is at least REDUCED_CANDIDATE of their threshold at the start), O(|V| m)
        work instead of the whole mesh. A converged iterate is checked on the whole mesh (the
        strains, the law, the residual and the control of every cell, as in _newton); a cell
        outside V that is damaged or over its target joins V and the iterations go on.
        It begins where _newton begins: at the committed strains themselves, or at run_path's
        predictor extrapolated in the reduced variables (the last two committed points' stress
        drops), so both follow the same branch (a start projected from the law at the predicted
        strains converged more often but took other branches: docs/static.md, Method 3c); with
        no such history (a predictor without two committed points), that projected start.
        Returns what _newton returns, or None (the caller then runs _newton's fallbacks)."""
        p, w = self.prob, self.wood
        f = p.free
        t = self.law.tensile
        state0 = self.state
        self._reduced_setup()
        kap = 1.0 + RESIDUAL_STIFFNESS
        E0 = self._E0
        u, lam = (self.u, self.lam) if predictor is None else (predictor[0], float(predictor[1]))
        # a predictor extrapolates the committed points: in the reduced variables the same
        # extrapolation of their stress drops (the predicted u is kappa (lam y_el + Z r) then)
        extrapolate = predictor is not None and len(predictor) > 2 and getattr(self, "_drops_prev", None) is not None
        bl_all = self.brittle
        thr = np.maximum(state0.kappa[bl_all], t.e0[bl_all])
        # the equivalent strains and the residual's scale at the committed point: kept by the
        # whole-mesh check that accepted it (else computed here)
        cache = getattr(self, "_reduced_cache", None)
        if cache is not None and cache[0] is self.eps:
            ehat, scale = cache[1], cache[2]
        else:
            ehat = self.eq_strain(self.eps)
            scale = float(np.linalg.norm((self.absGT @ np.abs(self.sig * p.area[:, None]).ravel())[f]))
        scale = max(scale, 1e-300)
        V = np.union1d(self._candidates(ehat, thr, target, live), w.cells).astype(np.int64)
        vw = self._reduced_view(V)
        # the start: the stress drops of the damaged cells at the committed (or predicted) strains
        eV0 = lam * self.d[None, :] + (vw.Gv @ u[f][vw.used]).reshape(-1, 3)
        sV0, stV0 = self.law_update(vw.law, eV0, vw.state0)
        dmg0 = V[stV0.damaged]
        if not w.add(dmg0):
            return self._newton_fail("low-rank set full")
        if w.cells.size * 3 != vw.H.shape[1]:
            vw = self._reduced_view(V)
        r = np.zeros(3 * w.cells.size)
        if dmg0.size:
            dl0 = stV0.damaged
            r.reshape(-1, 3)[w.slots(dmg0)] = \
                (np.einsum("mkl,ml->mk", vw.C[dl0], eV0[dl0]) - sV0[dl0]) * vw.A[dl0, None]
        self.newton_best = None
        best = np.inf
        iters = 0
        checks = 0

        def evaluate(r, lam, V, vw):
            eV = lam * vw.E0 + kap * (vw.H @ r).reshape(-1, 3)
            sV, stV = self.law_update(vw.law, eV, vw.state0)
            return eV, sV, stV

        def drops(eV, sV, stV, vw):
            """phi (3m,): A (C eps - sigma) on the set's damaged cells (0 on the others), and the
            damaged cells (local indices in V)."""
            dl = stV.damaged
            phi = np.zeros((w.cells.size, 3))
            if dl.size:
                phi[w.slots(V[dl])] = (np.einsum("mkl,ml->mk", vw.C[dl], eV[dl]) - sV[dl]) * vw.A[dl, None]
            return phi.ravel(), dl

        if extrapolate:
            cells = np.union1d(self._drops[0], self._drops_prev[0])
            if not w.add(cells):
                return self._newton_fail("low-rank set full")
            if w.cells.size * 3 != vw.H.shape[1]:
                vw = self._reduced_view(V)
            rc, ro = np.zeros((w.cells.size, 3)), np.zeros((w.cells.size, 3))
            for (cl, dr), rr in ((self._drops, rc), (self._drops_prev, ro)):
                if cl.size:
                    rr[w.slots(cl)] = dr
            r = (rc + (rc - ro) * float(predictor[2])).ravel()
            eV, sV, stV = evaluate(r, lam, V, vw)
        elif predictor is None:
            # the first linearisation at the committed point itself, as _newton's: its strains
            # (not their reduced representation, which differs by round-off and can count a cell
            # that sits exactly at its threshold, e.g. the onset cell, as damaged: docs/static.md)
            eV, sV, stV = eV0, sV0, stV0
        else:
            eV, sV, stV = evaluate(r, lam, V, vw)
        force = False                                           # one more iteration after a missed full check
        restarted = False
        while True:
            # new damage inside V: into the low-rank set (3 elastic solves each), r grows by zeros
            newc = V[stV.damaged][w.slots(V[stV.damaged]) < 0]
            if newc.size:
                if not w.add(newc):
                    return self._newton_fail("low-rank set full")
                r = np.concatenate([r, np.zeros(3 * newc.size)])
                vw = self._reduced_view(V)
            phi, dl = drops(eV, sV, stV, vw)
            F = r - phi
            res = float(np.sqrt(max(F @ vw.GG @ F, 0.0))) / scale
            lv = vw.b >= 0
            lv[lv] = live[vw.b[lv]]
            li = np.flatnonzero(lv)                             # live brittle cells of V (local)
            bi = vw.b[li]
            lb, mb, Mb, tg = t.lam[bl_all[bi]], t.mu[bl_all[bi]], t.M[bl_all[bi]], target[bi]
            s1, co, s2 = principal(_effective(lb, mb, eV[li]))
            ratio = np.maximum(s1, 0.0) / (Mb * tg)
            if ratio.size == 0:
                return self._newton_fail("no live cell in the evaluated set")
            c = int(np.argmax(ratio))
            gc = float(ratio[c] - 1.0)
            if res + abs(gc) < best:
                best, self._reduced_best = res + abs(gc), (r.copy(), lam, V, scale, thr)
            if DEBUG:
                print(f"   reduced {iters} lam {lam:.6e} res {res:.2e} ctrl {gc:.2e} |V| {V.size} m {w.cells.size} "
                      f"ndam {dl.size}")
            if not np.isfinite(res) or res > 1.0:
                return self._reduced_fail("diverged")
            if res <= REDUCED_TOL * TOL_RESIDUAL and abs(gc) <= TOL_CONTROL and not force:
                # the whole mesh at this iterate: accepted by _newton's own test
                checks += 1
                kind, out = self._reduced_check(r, lam, V, live, target, thr)
                if kind == "ok":
                    return out
                if kind == "miss":
                    if checks > 2:
                        return self._reduced_fail(f"whole-mesh check: {out[1]}")
                    scale, force = out[0], True                 # the test's scale moved with the iterate
                    continue
                if checks > 4:
                    return self._reduced_fail("the evaluated set keeps growing")
                V = out[0]
                vw = self._reduced_view(V)
                eV, sV, stV = evaluate(r, lam, V, vw)
                continue
            if iters == REDUCED_MAX_ITER:
                # not converged: perhaps the path needs cells outside V (they stay elastic here):
                # once, the whole mesh at the best iterate, and, if a few cells outside V took
                # part there (at most the damping's 4 + 10 %: a diverged iterate damages hundreds,
                # whose columns would cost 3 solves each), the iterations again on the grown V
                if restarted or self._reduced_best is None:
                    return self._reduced_fail("not converged")
                restarted = True
                rb, lb = self._reduced_best[:2]
                rb = np.concatenate([rb, np.zeros(r.size - rb.size)])
                kind, out = self._reduced_check(rb, lb, V, live, target, thr)
                if kind != "grow" or out[1] > 4 + dl.size // 10:
                    return self._reduced_fail("not converged")
                V, iters, r, lam = out[0], 0, rb, lb
                vw = self._reduced_view(V)
                eV, sV, stV = evaluate(r, lam, V, vw)
                continue
            force = False
            iters += 1
            self.newton_iterations += 1
            self.iterations += 1
            self.solves += 1
            # tangent: forward differences of the law on the damaged cells of V (as law_tangent)
            m3 = 3 * w.cells.size
            J = np.zeros((w.cells.size, 3, 3))                  # A (C - D_t) per set slot
            if dl.size:
                key = (id(vw), dl.tobytes())                   # the subset's law and state, once per set
                if getattr(vw, "fd_key", None) != key:
                    four = np.tile(dl, 4)
                    vw.fd_key, vw.fd_sub = key, (self.law_take(vw.law, four), vw.state0.take(four))
                Dt = _forward_tangent(*vw.fd_sub, eV[dl], self.law_update)
                J[w.slots(V[dl])] = (vw.C[dl] - Dt) * vw.A[dl, None, None]
            # (I - Jphi kap S) dr - Jphi E0_d dlam = -F: only the damaged slots have Jphi != 0
            act = np.flatnonzero(np.any(J.reshape(-1, 9) != 0.0, axis=1))
            ia = (3 * act[:, None] + np.arange(3)).ravel()
            a_vec = -F.copy()                                   # the undamaged slots: dr = -F (= -r)
            b_vec = np.zeros(m3)
            if ia.size:
                Ja = J[act]                                     # (na, 3, 3)
                na = act.size
                S = w.S
                JS = np.einsum("akl,alj->akj", Ja, (kap * S[ia]).reshape(na, 3, m3)).reshape(3 * na, m3)
                nia = np.setdiff1d(np.arange(m3), ia)
                Aaa = np.eye(3 * na) - JS[:, ia]
                rhs_a = -F[ia] + JS[:, nia] @ a_vec[nia]
                E0s = E0[w.cells[act]]                          # (na, 3) (the set's cells)
                rhs_b = np.einsum("akl,al->ak", Ja, E0s).ravel()
                sol = np.linalg.solve(Aaa, np.column_stack([rhs_a, rhs_b]))
                a_vec[ia] = sol[:, 0]
                b_vec[ia] = sol[:, 1]
            # the linearised control over the live brittle cells of V (as _newton)
            Ha = (vw.H @ a_vec).reshape(-1, 3)[li] * kap
            Hb = (vw.H @ b_vec).reshape(-1, 3)[li] * kap + vw.E0[li]
            g1 = np.stack([lb + mb * (1 + co), lb + mb * (1 - co), mb * s2], axis=1) / (Mb * tg)[:, None]
            alpha = s1 / (Mb * tg) + np.einsum("ik,ik->i", g1, Ha)
            beta = np.einsum("ik,ik->i", g1, Hb)
            dlam = self._control_dlam(alpha, beta)
            if dlam is None:
                return self._reduced_fail("no control point")
            dr = a_vec + dlam * b_vec
            nd = dl.size
            for _h in range(NEWTON_DAMPING + 1):
                rn_, ln_ = r + dr, lam + dlam
                eN, sN, stN = evaluate(rn_, ln_, V, vw)
                last = _h == NEWTON_DAMPING
                if not last and stN.damaged.size > nd + 4 + nd // 10:
                    dr, dlam = 0.5 * dr, 0.5 * dlam             # it would damage many more cells
                    self.newton_dampings += 1
                    continue
                if iters == 1 or last:
                    break
                # the out-of-balance test needs the new cells in the set (as _newton's next iteration)
                newN = V[stN.damaged][w.slots(V[stN.damaged]) < 0]
                if newN.size:
                    if not w.add(newN):
                        return self._reduced_fail("low-rank set full")
                    z = np.zeros(3 * newN.size)
                    r, dr, rn_ = np.concatenate([r, z]), np.concatenate([dr, z]), np.concatenate([rn_, z])
                    vw = self._reduced_view(V)
                phiN, _dl = drops(eN, sN, stN, vw)
                FN = rn_ - phiN
                if float(np.sqrt(max(FN @ vw.GG @ FN, 0.0))) / scale < res:
                    break
                dr, dlam = 0.5 * dr, 0.5 * dlam
                self.newton_dampings += 1
            r, lam, eV, sV, stV = rn_, ln_, eN, sN, stN

    def _secant_reduced(self, target: np.ndarray, live: np.ndarray):
        """The secant fixed point of step() on the damaged cells only, from the failed reduced
        Newton's best iterate (its evaluated cells V): x = the strains of V and lam -> trial
        damage -> secant stiffness D on V's damaged cells -> the unit macro strain's response
        e1 = E0 + kappa G Z tau with (I - kappa W S) tau = W E0 on those cells (W = A (C - D), a
        dense solve of their size, no elastic solve) -> lam from the control over V's live brittle
        cells -> new x, Anderson-accelerated as in step(). Converged when the law's stresses at
        the new point are in equilibrium (|G_d^T F| as in the reduced Newton), then the
        whole-mesh check of _reduced_check. Returns what _newton returns, or None."""
        best = getattr(self, "_reduced_start", None)
        if best is None:
            return None
        r, lam, V, scale, thr = best
        w = self.wood
        t = self.law.tensile
        kap = 1.0 + RESIDUAL_STIFFNESS
        vw = self._reduced_view(V)
        r = np.concatenate([r, np.zeros(vw.H.shape[1] - r.size)])   # the set may have grown since
        eV = lam * vw.E0 + kap * (vw.H @ r).reshape(-1, 3)
        x = np.append(eV.ravel(), lam)
        acc = _Anderson(ANDERSON_M)
        checks = 0
        for _ in range(REDUCED_SECANT_MAX_ITER):
            ex = x[:-1].reshape(-1, 3)
            omega = self.law_update(vw.law, ex, vw.state0)[1].omega
            dl = np.flatnonzero(omega > 0)
            newc = V[dl][w.slots(V[dl]) < 0]
            if newc.size:
                if not w.add(newc):
                    return self._newton_fail("reduced secant: low-rank set full")
                vw = self._reduced_view(V)
            m3 = 3 * w.cells.size
            tau = np.zeros(m3)
            if dl.size:
                D = secant_stiffness(vw.law, ex, omega, vw.C)
                Wl = (vw.C[dl] - D[dl]) * vw.A[dl, None, None]
                ia = (3 * w.slots(V[dl])[:, None] + np.arange(3)).ravel()
                WS = np.einsum("akl,alj->akj", Wl, w.S[np.ix_(ia, ia)].reshape(dl.size, 3, ia.size))
                tau[ia] = np.linalg.solve(np.eye(ia.size) - kap * WS.reshape(ia.size, ia.size),
                                          np.einsum("akl,al->ak", Wl, vw.E0[dl]).ravel())
            e1 = vw.E0 + kap * (vw.H @ tau).reshape(-1, 3)
            lv = vw.b >= 0
            lv[lv] = live[vw.b[lv]]
            li = np.flatnonzero(lv)
            bi = vw.b[li]
            cells = self.brittle[bi]
            s1, _c, _s = principal(_effective(t.lam[cells], t.mu[cells], e1[li]))
            ehat = np.maximum(s1, 0.0) / t.M[cells]
            pos = ehat > 0
            if not pos.any():
                return self._newton_fail("reduced secant: no stretched cell in the evaluated set")
            lam = float(np.min(target[bi][pos] / ehat[pos]))
            eps = lam * e1
            sig, st = self.law_update(vw.law, eps, vw.state0)
            self.iterations += 1
            self.secant_iterations += 1
            self.reduced_secant_iterations += 1
            r = lam * tau
            phi = np.zeros((w.cells.size, 3))
            dn = st.damaged
            if (w.slots(V[dn]) < 0).any():
                res = np.inf                                    # new damage at the new point: next iteration
            else:
                if dn.size:
                    phi[w.slots(V[dn])] = \
                        (np.einsum("mkl,ml->mk", vw.C[dn], eps[dn]) - sig[dn]) * vw.A[dn, None]
                Fv = r - phi.ravel()
                res = float(np.sqrt(max(Fv @ vw.GG @ Fv, 0.0))) / scale
            if DEBUG:
                print(f"   reduced secant {_} lam {lam:.6e} res {res:.2e} |V| {V.size} m {w.cells.size} ndam {dn.size}")
            if res <= REDUCED_TOL * TOL_RESIDUAL:
                checks += 1
                kind, out = self._reduced_check(r, lam, V, live, target, thr)
                if kind == "ok":
                    return out
                if checks > 4:
                    return self._newton_fail("reduced secant: whole-mesh check")
                if kind == "grow":
                    V = out[0]
                    vw = self._reduced_view(V)
                    e_now = lam * vw.E0 + kap * (vw.H @ r).reshape(-1, 3)
                    x, acc = np.append(e_now.ravel(), lam), _Anderson(ANDERSON_M)
                    continue
                scale = out[0]
            x = acc.next(x, np.append(eps.ravel(), lam))
        return self._newton_fail("reduced secant: not converged")

    def _reduced_check(self, r: np.ndarray, lam: float, V: np.ndarray, live: np.ndarray, target: np.ndarray,
                       thr: np.ndarray):
        """The whole mesh at the reduced iterate (r, lam): u = kappa (lam y_el + Z r), its strains,
        the law, the residual and the control of every cell (_newton's test). Returns ("ok",
        (lam, u, eps, sig, state)) when accepted; ("grow", (V, n)) with the cells outside V that are
        damaged (n of them) or over their target (and the new candidates) added; ("miss", (scale, why)) when
        only the tolerance missed (the residual's scale at this iterate for another iteration)."""
        p, w = self.prob, self.wood
        f = p.free
        self.newton_full_checks += 1
        un = np.zeros(p.n_red)
        un[f] = (1.0 + RESIDUAL_STIFFNESS) * (lam * self._y_el + w.Z @ r)
        en = self.strain_of(un, lam)
        sn, stn = self.law_update(self.law, en, self.state)
        rn = self.residual(sn)
        ehat_n = self.eq_strain(en)
        self._reduced_cache = (en, ehat_n, self.last_scale)   # for the next step, once committed
        rat = np.where(live, ehat_n / target, -np.inf)
        out_dam = np.setdiff1d(stn.damaged, V)
        out_over = np.setdiff1d(self.brittle[rat > 1.0 + TOL_CONTROL], V)
        if out_dam.size or out_over.size:
            more = self._candidates(ehat_n, thr, target, live)
            return "grow", (np.union1d(np.union1d(V, more), np.union1d(out_dam, out_over)).astype(np.int64),
                            int(out_dam.size))
        gcn = float(np.max(rat) - 1.0) if live.any() else 0.0
        if rn <= TOL_RESIDUAL and abs(gcn) <= TOL_CONTROL:
            return "ok", (lam, un, en, sn, stn)
        return "miss", (max(self.last_scale, 1e-300), f"res {rn:.2e} ctrl {gcn:.2e}")

    def _reduced_fail(self, why: str):
        """A failed reduced Newton: its best iterate as the fallbacks' start (reduced for
        _secant_reduced, the full fields for the others)."""
        best = getattr(self, "_reduced_best", None)
        self._reduced_start = best
        if best is not None and self.wood is not None:
            r, lam = best[:2]
            if r.size <= self.wood.Z.shape[1]:
                un = np.zeros(self.prob.n_red)
                un[self.prob.free] = (1.0 + RESIDUAL_STIFFNESS) * (lam * self._y_el + self.wood.Z[:, :r.size] @ r)
                self.newton_best = (un, lam)
        self._reduced_best = None
        return self._newton_fail(why)

    @staticmethod
    def _newton_fail(why: str):
        if DEBUG:
            print("   newton failed:", why)
        return None

    # ------------------------------------------------------------------ one load step
    def step(self, share: float, predictor: tuple | None = None, secant: bool = True, newton: bool = True):
        """Advance by the control increment share x softening span (0: to the first onset).

        First the consistent-tangent Newton (_newton), where it applies (a committed point and the
        low-rank solver); if it does not converge: (False, None) when secant is False (the caller
        halves the share), else the secant fixed point from the same start.

        Fixed point x = (u, lambda) -> secant stiffness at the strains of x and the trial damage
        (CellLaw.update on the committed state) -> one linear solve for the unit-macro-strain
        fluctuation -> lambda from the control -> new x; Anderson-accelerated (ANDERSON_M last
        iterates). predictor: a guess (u, lambda) (else the committed one). Converged when the
        law's stresses at the new x are in equilibrium to TOL_RESIDUAL.
        Returns (converged, (lambda, u, strains, stresses, trial state))."""
        t = self.law.tensile
        b = self.brittle
        thr = np.maximum(self.state.kappa[b], t.e0[b])
        target = thr + share * self.span[b]
        live = ~self.exhausted()[b]                       # a failed cell has nothing left to control
        if newton and self.newton and self.lam > 0 and self.wood is not None and self.linear == "woodbury" and live.any():
            out, secant_step = None, False
            if REDUCED_NEWTON and not self.wood_full:
                self._reduced_best = self._reduced_start = None
                out = self._newton_reduced(target, live, predictor)
                if out is None and REDUCED_SECANT:
                    out = self._secant_reduced(target, live)
                    secant_step = out is not None
                    self.reduced_secant_steps += secant_step
                if out is None:
                    self.reduced_fallbacks += 1
            if out is None and (not REDUCED_NEWTON or REDUCED_THEN_FULL):
                out = self._newton(target, live, predictor)
            if out is not None and not out[0] > 0:
                # the control met on the reversed path (lambda <= 0: a cell that cracks under the
                # opposite macro strain): not this path's step, the secant iterations decide
                out = None
                self.newton_reversals += 1
            if out is not None:
                self.newton_steps += not secant_step          # (a reduced secant step is no Newton step)
                return True, out
            self.newton_fallbacks += 1
            if not secant:
                return False, None
            predictor = self.newton_best
        state0 = self.state
        scale = float(np.sqrt(self.prob.volume))          # lambda x side: the same unit as u
        if predictor is not None:
            x = np.append(predictor[0], predictor[1] * scale)
        elif self.lam > 0:
            x = np.append(self.u, self.lam * scale)
        else:
            x = None
        acc = _Anderson(ANDERSON_M)
        for _ in range(MAX_ITER):
            if x is None:
                eps_x, omega = np.tile(self.d, (self.n, 1)), state0.omega
            else:
                eps_x = self.strain_of(x[:-1], x[-1] / scale)
                omega = self.law_update(self.law, eps_x, state0)[1].omega
            D = secant_stiffness(self.law, eps_x, omega, self.C)
            e1, u1 = self.unit_strain(D)
            ehat = self.eq_strain(e1)
            pos = (ehat > 0) & live
            if not pos.any():
                raise NoStretchedCell(e1, u1)
            lam = float(np.min(target[pos] / ehat[pos]))
            if x is None and ONSET_NUDGE:
                lam *= 1.0 + ONSET_NUDGE
            eps = lam * e1
            sig, st = self.law_update(self.law, eps, state0)
            self.iterations += 1
            self.secant_iterations += 1
            res = self.residual(sig)
            if DEBUG:
                print("   it", _, "lam %.6e res %.2e" % (lam, res), "ndam", st.damaged.size)
            if res <= TOL_RESIDUAL:
                return True, (lam, lam * u1, eps, sig, st)
            gx = np.append(lam * u1, lam * scale)
            if x is None:
                x = gx
                continue
            x = acc.next(x, gx)
        return False, (lam, lam * u1, eps, sig, st)

    def commit(self, lam, u, eps, sig, st) -> None:
        """Accept a step: work by the trapezoid rule on <sig>.dE, state advanced."""
        V = self.prob.volume
        s_old = self.mean_stress()
        self.lam, self.u, self.eps, self.sig, self.state = lam, u, eps, sig, st
        self._commits += 1
        dm = st.damaged                                   # the stress drops A (C eps - sigma) of the damaged
        self._drops_prev, self._drops = getattr(self, "_drops", None), \
            (dm, (np.einsum("mkl,ml->mk", self.C[dm], eps[dm]) - sig[dm]) * self.prob.area[dm, None])
        w = self.wood
        if EVICT_AT and w is not None and not self.wood_full and w.cells.size > EVICT_AT * w.capacity():
            w.keep_only(dm)                               # damage never heals: dm holds every damaged cell
        s_new = self.mean_stress()
        dE = (lam - self._lam_committed) * self.d if hasattr(self, "_lam_committed") else lam * self.d
        self.work += V * float(np.dot(0.5 * (s_old + s_new), dE))
        self._lam_committed = lam
        self.nstep += 1

    def mean_stress(self) -> np.ndarray:
        """Volume-averaged stress (3,), Pa."""
        return self.mean_stress_of(self.sig)

    def mean_stress_of(self, sig: np.ndarray) -> np.ndarray:
        """Volume average (3,) Pa of the cell stresses sig (n, 3)."""
        return (self.prob.area @ sig) / self.prob.volume

    def row(self) -> dict:
        """One curve row (the explicit columns; t is the load-step count, no inertia)."""
        A = self.prob.area
        s = self.mean_stress()
        E = self.lam * self.d
        el = float(A @ self.law.energy_density(self.eps, self.state))
        di = float(A @ self.law.dissipation_density(self.state))
        tot = el + di
        err = abs(self.work - tot) / max(abs(self.work), tot, 1e-300)
        return {"t": float(self.nstep), "eps11": float(E[0]), "eps22": float(E[1]), "eps12": 0.5 * float(E[2]),
                "sig11": float(s[0]), "sig22": float(s[1]), "sig12": float(s[2]), "kinetic": 0.0,
                "elastic": el, "dissipated": di, "damping": 0.0, "external": self.work,
                "damaged_cells": int(self.law.damaged_count(self.state)), "energy_error": err,
                "energy_error_work": abs(self.work - tot) / max(abs(self.work), 1e-300)}

    def crack_length(self) -> dict:
        """Measured crack length (m): sum of area / band width h over the brittle cells whose
        strength fell below CRACKED_SHARE of f_t (the band's cracked cells; a one-cell-wide band
        of length L gives L); also over all damaged brittle cells (an upper bound)."""
        t = self.law.tensile
        b = self.brittle
        k = self.state.kappa[b]
        f = np.where(k > t.e0[b], t.softening(np.maximum(k, t.e0[b]), b), t.f_t[b])
        A, h = self.prob.area[b], t.h[b]
        cracked = f <= CRACKED_SHARE * t.f_t[b]
        dam = self.state.omega[b] > 0
        return {"crack_length": float(np.sum(A[cracked] / h[cracked])),
                "crack_length_damaged": float(np.sum(A[dam] / h[dam])), "cracked_cells": int(cracked.sum())}

    def popin_dynamics(self):
        """The explicit continuation of this model (rvehom.popin.PopinDynamics), None where it does not apply."""
        if getattr(self, "_popin", None) is None:
            from .popin import PopinDynamics
            self._popin = PopinDynamics(self, self.materials)
        return self._popin if self._popin.supported else None

    def info(self) -> dict:
        """Model summary for the result file."""
        return {"cells": int(self.n), "reduced_dofs": int(self.prob.n_red), "free_dofs": int(self.prob.free.size),
                "law": self.law.info(self.state), "steps_per_band": self.steps_per_band,
                "law_kernel": self.kernel,
                "solver": ("exact low-rank (Woodbury) updates of one MUMPS Cholesky of the elastic stiffness, "
                           f"{self.solver.kind} once the damaged cells are too many (secant stiffness, rank 0)")}


class StaticProgress(ProgressLine):
    """One progress line on stderr for a static path (redrawn at most twice a second): the load
    step, the strain magnitude, the loading stress against its maximum and the stop level, the
    damaged cells, the dissipation and the elapsed time. A static path has no time to scale an
    estimate by (the saw-tooth reloads), so it shows no ETA."""

    def __init__(self, enabled: bool, stop_drop: float, stream=None):
        super().__init__(enabled, stream)
        self.stop_drop = stop_drop

    def update(self, step: int, lam: float, s: np.ndarray, row: dict, force: bool = False) -> None:
        """Redraw after load step `step` (s: the loading stress of every row so far)."""
        now = self.due(force)
        if now is None:
            return
        top = float(s.max())
        rel = float(s[-1]) / top if top > 0 else 1.0
        self.draw(f"[static] step {step} strain {lam:.3e} loading stress {s[-1] / 1e6:.2f} MPa = {rel:.3f} x "
                  f"max {top / 1e6:.2f} (stop below {1.0 - self.stop_drop:.2f}) damaged "
                  f"{row['damaged_cells']} dissipated {row['dissipated']:.4g} J/m {now - self.t0:.0f} s")


def run_path(model: StaticModel, writer, stop_drop: float, strain_end: float | None, max_steps: int | None = None,
             steps_per_crack: int = STEPS_PER_CRACK, popin: str = "stretch", progress: bool = False):
    """The load-step loop on rank 0: rows until the loading stress fell by stop_drop of its
    peak (STOP_RULE "stress", the explicit path's rule; "envelope": its saw-tooth tops fell so) or
    below FULL_SEPARATION of it, or a step that would take the strain magnitude beyond strain_end
    (default DEFAULT_STRAIN_END, as the explicit path's end) with the loading stress at its maximum
    so far, or max_steps.

    The static curve is a saw-tooth: each softening event snaps back (the local control lowers
    the macro strain while the event's cells soften), then the path reloads. A crack that pops in
    at a tile corner can dip the stress below the stop level and reload to a higher top; under a
    macro strain that only grows the explicit pass does not reload there (docs/static.md "Stop
    rule"), so the default ends the run at such a dip. The tops (rows after which the stress fell
    while the damage grew) are the "envelope" rule's measure.

    The control share adapts so that a step dissipates about G_f x side / steps_per_crack
    (halved / doubled at most per step, within [MIN_SHARE, 1]); a step that does not converge
    is retried with half the share (MAX_HALVINGS times, then accepted and counted). progress: a
    StaticProgress line on stderr."""
    bar = StaticProgress(progress, stop_drop)
    try:
        return _run_path(model, writer, stop_drop, strain_end, max_steps, steps_per_crack, popin, bar)
    finally:
        bar.close()


def _run_path(model, writer, stop_drop, strain_end, max_steps, steps_per_crack, popin, bar):
    """run_path's loop (bar: its StaticProgress)."""
    max_steps = MAX_STEPS if max_steps is None else max_steps
    cap = DEFAULT_STRAIN_END if strain_end is None else float(strain_end)
    rows = [model.row()]
    s_top = float(loading_measure(rows, model.d).max())    # the loading stress's maximum so far
    writer.write(rows[-1])
    t = model.law.tensile
    b = model.brittle
    side = float(np.sqrt(model.prob.volume))
    target_dD = float(np.max(t.G_f[b])) * side / steps_per_crack if b.size else np.inf
    share = 0.0
    notes = []
    old = None
    last_share = 0.0
    envelope = []
    reload = True                                         # the next step goes to a threshold, no growth
    n_exhausted = 0
    watch = PopinWatch(model, popin, cap)
    while model.nstep < max_steps:
        step_share = 0.0 if reload else share
        pred = None
        if old is not None and step_share > 0 and last_share > 0:
            f = min(step_share / last_share, 4.0)
            pred = (model.u + (model.u - old[0]) * f, model.lam + (model.lam - old[1]) * f, f)
        try:
            try:
                ok, res = model.step(step_share, pred, secant=False)
                for _n in range(NEWTON_HALVINGS):          # Newton failed: half the share, Newton again
                    if res is not None or step_share <= 0:
                        break
                    step_share *= 0.5
                    model.newton_halvings += 1
                    ok, res = model.step(step_share, None, secant=_n == NEWTON_HALVINGS - 1)
                if res is None:                            # the secant from Newton's best iterate
                    ok, res = model.step(step_share, model.newton_best, newton=False)
            except NoStretchedCell as e:
                notes.append(_finish_elastic(model, writer, rows, e, strain_end))
                break
            h = 0
            while not ok and h < MAX_HALVINGS and step_share > 0:
                step_share *= 0.5
                h += 1
                model.halvings += 1
                ok, res = model.step(step_share)
        except SimulationError as e:
            # after the peak, a step that cannot be solved ends the run with the rows so far (the
            # curve, the peak, the dissipation up to there); before it, the error stands
            s = loading_measure(rows, model.d) if rows else np.zeros(1)
            if not (s.max() > 0 and s[-1] < s.max()):
                raise
            notes.append(f"load step {model.nstep + 1} could not be solved ({e}): the run ends at row "
                         f"{len(rows) - 1}, its loading stress {s[-1] / s.max():.3g} x the maximum")
            break
        if not ok:
            model.unconverged += 1
        # the explicit path's strain end, here while the loading stress is still at its maximum
        # (before a peak, or rising past an earlier one); after a peak the softening may need more
        mean = (model.prob.area @ res[3]) / model.prob.volume
        s_res = loading_measure([dict(zip(("sig11", "sig22", "sig12"), mean))], model.d)[0]
        if res[0] > cap and s_res >= s_top:
            if model.nstep == 0:                          # first cracking beyond it: elastic up to it
                lam, u, eps, sig, _ = res
                for k in range(1, ELASTIC_ROWS + 1):
                    f = cap / lam * k / ELASTIC_ROWS
                    model.commit(f * lam, f * u, f * eps, f * sig, model.state)
                    rows.append(model.row())
                    writer.write(rows[-1])
                notes.append(f"the first cell cracks at the strain magnitude {lam:g}, beyond strain_end {cap:g}: "
                             "elastic up to strain_end, no peak")
            else:
                notes.append(f"load step {model.nstep + 1} would take the strain magnitude to {res[0]:g}, beyond "
                             f"strain_end {cap:g}: stopped there")
            break
        if model.nstep == 0:                              # an elastic row at half the onset (initial slope)
            lam, u, eps, sig, st = res
            model.commit(0.5 * lam, 0.5 * u, 0.5 * eps, 0.5 * sig, model.state)
            rows.append(model.row())
            writer.write(rows[-1])
        old = (model.u, model.lam)
        before = (len(rows) - 1, model.lam, model.u, model.state)
        d_before = rows[-1]["dissipated"]
        model.commit(*res)
        rows.append(model.row())
        writer.write(rows[-1])
        watch.after_commit(rows, before, s_top)
        _refuse_crushing(model)
        last_share = step_share
        dD = rows[-1]["dissipated"] - d_before
        if reload:
            share = share or 1.0 / STEPS_PER_BAND
        elif dD > 0:
            share = float(np.clip(step_share * np.clip(target_dD / dD, 0.5, 2.0), MIN_SHARE, MAX_SHARE))
        else:
            share = min(2.0 * step_share, MAX_SHARE)
        # a cell that ran out of strength hands the control to the next one: first an elastic
        # reload to that cell's threshold (a straight path, so the trapezoid work is exact)
        ne = int(np.count_nonzero(model.exhausted()))
        reload = ne > n_exhausted
        n_exhausted = ne
        s = loading_measure(rows, model.d)
        s_top = float(s.max())
        bar.update(model.nstep, model.lam, s, rows[-1])
        if s[-1] >= s_top:                                # rising to a new maximum: small steps (the
            share = min(share, PRE_PEAK_SHARE)            # peak follows the path: docs/static.md, Method 4)
        if len(s) >= 3 and s[-2] > s[-3] and s[-2] > s[-1]:
            # a saw-tooth top: damage resumed here (strictly: a reload of zero length repeats a
            # row of a falling branch, which is no top)
            envelope.append(float(s[-2]))
        fell = s[-1] if STOP_RULE == "stress" else min(envelope[-1:] or [s.max()])
        if s.max() > 0 and (fell < (1.0 - stop_drop) * s.max() or s[-1] < FULL_SEPARATION * s.max()):
            break
        if strain_end is not None and model.lam > strain_end and not rows[-1]["damaged_cells"]:
            notes.append(f"strain magnitude passed {strain_end:g} without damage")
            break
    else:
        notes.append(f"stopped after {max_steps} load steps")
    if bar.drawn:                                         # the line ends on the last row
        bar.update(model.nstep, model.lam, loading_measure(rows, model.d), rows[-1], force=True)
    watch.at_end(rows)
    return rows, notes


class PopinWatch:
    """The pop-in continuations of one static path (rvehom.popin; docs/static.md "Pop-in").

    A pop-in is a row after which the macro strain magnitude falls (the local control passes a
    snap-back) at a larger magnitude than any earlier pop-in's; one is pending at a time (modes
    "always" and "reload": the first one after the loading stress last rose to its maximum; mode
    "stretch" runs none before the end, so its pending pop-in is the path's first). Mode
    "stretch" (default) runs one continuation at the end of the path, from the first damaged
    row at POPIN_START of the maximum or above, only where that row lies before the pending
    pop-in (a damaged stretch, where the static path's finite steps put the peak a few % high;
    at a pop-in alone static_peak's POPIN_FALL rule stands); "always" runs it at the end from
    the same row (or the pop-in) and also where the static path rises above a pending pop-in's
    maximum (did the crack arrest there under a macro strain that only grows? the 10 1/s
    answer); "reload" only the latter; "off" none. Where the crack runs, the peak is the larger
    of the static maximum up to the continuation's start and the continuation's top
    (model.popin_limit: the pop-in row; model.popin_checks: every run, with its start_row)."""

    def __init__(self, model, mode: str, lam_end: float = np.inf):
        if mode not in POPIN_MODES:
            raise InputError("--popin", mode, f"one of {POPIN_MODES}")
        self.model, self.mode, self.lam_end = model, mode, lam_end
        self.hold = model.popin_dynamics() if mode != "off" else None
        self.pending = None                               # (row, lambda, u, state, the maximum before it)
        self.lam_turn = -np.inf
        self.near = []                                    # (row, lambda, u, state, stress) near the maximum
        model.popin_checks, model.popin_limit = [], None

    def _run(self, rows, lam_cross: float, max_time: float, start=None) -> None:
        row, lam_p, u_p, st_p, s_max = self.pending
        r0, lam0, u0, st0 = (row, lam_p, u_p, st_p) if start is None else start[:4]
        out = self.hold.check(lam0, u0, st0, s_max, POPIN_FALL, lam_cross, max_time=max_time, lam_end=self.lam_end)
        out.update(row=row, start_row=r0, measure_Pa=float(loading_measure(rows[row:row + 1], self.model.d)[0]),
                   max_before_Pa=s_max)
        self.model.popin_checks.append(out)
        if out["outcome"] == "runs":
            self.model.popin_limit = row
        self.pending = None

    def after_commit(self, rows, before, s_top: float) -> None:
        """After a committed row; before: (row, lambda, u, state) of the row before it, s_top the
        loading stress's maximum up to that row."""
        m = self.model
        if self.hold is None or m.popin_limit is not None:
            return
        s_now = float(loading_measure(rows[-1:], m.d)[0])
        top = max(s_top, s_now)
        if self.mode in ("always", "stretch") and s_now >= POPIN_START * top and rows[-1]["damaged_cells"]:
            # the damaged rows near the maximum (references; the undamaged rows are exactly elastic)
            near = [x for x in self.near if x[4] >= POPIN_START * top]
            self.near = (near if len(near) < POPIN_NEAR_MAX else near[:-1]) + [(len(rows) - 1, m.lam, m.u, m.state,
                                                                                  s_now)]
        if s_now > s_top and self.pending is not None and self.mode != "stretch":   # did that crack arrest?
            self._run(rows, m.lam, POPIN_MAX_TIME)
        elif self.pending is None and m.lam < before[1] and before[1] > self.lam_turn and before[0] > 0:
            self.pending = (*before, s_top)               # the macro strain turns at a new largest magnitude
            self.lam_turn = before[1]

    def at_end(self, rows) -> None:
        """At the end of the path: mode "always" runs the pending pop-in's continuation, "stretch"
        only where a damaged stretch of the path before the pop-in starts at POPIN_START of the
        maximum or above (its first row before the pop-in row)."""
        if self.mode not in ("always", "stretch") or self.hold is None or self.pending is None \
                or self.model.popin_limit is not None:
            return
        first = [x for x in self.near if x[0] <= self.pending[0] and x[0] > 0]
        if self.mode == "stretch" and not (first and first[0][0] < self.pending[0]):
            return
        self._run(rows, np.inf, POPIN_MAX_TIME_AT_END, start=first[0] if first else None)


def _refuse_crushing(model) -> None:
    """Stop (SimulationError) once a cell's compressive (shear) damage has started: the secant
    stiffness is that of the tensile rotating crack, a crushed cell's shear damage is not in it,
    so the equilibrium would no longer be the law's."""
    n_crushed = int(np.size(model.state.crushed))
    if n_crushed:
        raise SimulationError(f"static: compressive (shear) damage started in {n_crushed} cell(s) at load step "
                              f"{model.nstep}: the static path covers the tensile law only; run this angle "
                              "with --rate (the explicit path has the compressive law)")


def _finish_elastic(model, writer, rows: list, e: NoStretchedCell, strain_end: float | None) -> str:
    """The path with no stretched brittle cell left: elastic (linear in the macro magnitude) up to
    strain_end (default DEFAULT_STRAIN_END), ELASTIC_ROWS rows; returns the note for the result.
    No peak is found on such a path unless one was passed before (a censored point for the fit)."""
    end = DEFAULT_STRAIN_END if strain_end is None else float(strain_end)
    lam0 = model.lam
    if end > lam0:
        for k in range(1, ELASTIC_ROWS + 1):
            lam = lam0 + (end - lam0) * k / ELASTIC_ROWS
            # the committed state's secant stiffness gave e1, u1: the strains are linear in lambda
            # from the committed point on (no cell's damage grows), so the law is evaluated at lambda e1
            eps = lam * e.e1
            sig, st = model.law_update(model.law, eps, model.state)
            model.commit(lam, lam * e.u1, eps, sig, st)
            _refuse_crushing(model)
            rows.append(model.row())
            writer.write(rows[-1])
    return (f"no live brittle cell is stretched along this path after load step {len(rows) - 1 - ELASTIC_ROWS}: "
            f"the rest is elastic, loaded to the strain magnitude {max(end, lam0):g}")


ENERGY_NOTE_ABOVE = 0.01      # a static result notes why its whole-run energy error exceeds this


def first_fall(s: np.ndarray, share: float) -> int:
    """Index of the first value of s below share x the maximum so far (the last index if none)."""
    top = np.maximum.accumulate(s)
    fell = np.flatnonzero((top > 0) & (s < share * top))
    return int(fell[0]) if fell.size else len(s) - 1


def static_peak(rows: list, direction, popin: dict | None = None) -> tuple[dict, dict | None]:
    """The static peak (find_peak's fields) and a later higher top, if any ({"measure" Pa, "index"}).

    With the pop-in continuations (popin: run_static's block, "checked"; PopinWatch): the largest
    row up to the pop-in whose crack the explicit continuation found to run through the cell
    (popin["limit"], every row if none), or that continuation's top where it is higher
    ("source" says which). Without them: the largest row up to the first row whose loading
    stress falls below POPIN_FALL of the maximum so far: a crack that pops in at a tile corner
    snaps back (the static path dips) and reloads, possibly to a higher top, which the explicit
    pass at 10 1/s need not reach (its macro strain only grows: docs/static.md "Stop rule").
    post_peak_drop is the largest fall after the peak (the last row's on a path that does not
    reload), at_end whether the peak is the last row."""
    s = loading_measure(rows, direction)
    ran = bool(popin and popin.get("checked") and popin.get("limit") is not None)
    if ran:                                               # a continuation found the crack to run: it
        k = min(int(popin["limit"]), int(popin["checks"][-1].get("start_row", popin["limit"])))
    elif popin_decided(popin):                            # supersedes the rows after its start
        k = len(rows) - 1                                 # the continuations decided every pop-in
    else:
        k = first_fall(s, POPIN_FALL)
    peak = find_peak(rows[:k + 1], direction)
    peak["source"] = "static path"
    if ran:
        top = popin["checks"][-1]["top"]                  # the continuation whose crack ran
        if top["measure"] > peak["measure"]:
            peak = dict(peak, **{c: top[c] for c in ("sig11", "sig22", "sig12", "eps11", "eps22", "eps12")},
                        measure=top["measure"], index=k, t=rows[k]["t"],
                        source=f"explicit continuation from row {k} (rvehom.popin)")
    i = peak["index"]
    # the largest fall after the peak (the dip, when the path reloaded past it later)
    peak["post_peak_drop"] = float(1.0 - s[i:].min() / peak["measure"]) if peak["measure"] > 0 else 0.0
    peak["at_end"] = i == len(rows) - 1
    later = None
    if k + 1 < len(rows):
        j = k + 1 + int(np.argmax(s[k + 1:]))
        if s[j] > peak["measure"]:
            later = {"measure": float(s[j]), "index": j}
    return peak, later


def popin_decided(popin: dict | None) -> bool:
    """True when the continuations of a result's popin block decided the pop-ins (a continuation
    found a crack to run, or modes "always" / "reload", which decide every pop-in), so neither
    POPIN_FALL nor the first top as a lower bound applies."""
    return bool(popin and popin.get("checked")
                and (popin.get("mode") in ("always", "reload") or popin.get("limit") is not None))


def first_top(rows: list, direction) -> dict | None:
    """The first local maximum of the loading stress ({"measure" Pa, "index"}), None when it is
    the peak row itself or there is none: the lower bound of the strength where a crack pops in
    and the path reloads to a higher top (whether it would arrest is a dynamic question:
    docs/static.md "Stop rule")."""
    s = loading_measure(rows, direction)
    tops = np.flatnonzero((s[1:-1] > s[:-2]) & (s[1:-1] > s[2:])) + 1 if len(s) > 2 else np.zeros(0, int)
    return {"measure": float(s[tops[0]]), "index": int(tops[0])} if tops.size else None


def assess_static(result: dict, rows: list, path, C, bc: str) -> None:
    """peak_found, the elastic C* (3, 3) Pa of the same mesh and the initial slope of a static
    result; a static cell has no inertia, so no validity in time. C: StaticModel.elastic_C, the
    static path's own factorisation (3 unit-strain solves, no separate DOLFINx solve), which equals
    rvehom.elastic's implicit C* of the same mesh to 1e-9 (tests/test_static.py)."""
    from . import assess
    from .materials import E_nu_from_C
    peak, _ = static_peak(rows, path.direction, result.get("popin"))
    result.update(assess.peak_status(rows, path.direction, peak, hint="raise --strain-end"))
    C = np.asarray(C, float).copy()
    if bc == "simplified":
        # restrained sides: the normal entries only (side reactions), as rvehom.elastic gives them
        C[2, :] = C[:, 2] = np.nan
    E, nu = E_nu_from_C(C)
    result["elastic"] = {"C_Pa": C.tolist(), "E_star_Pa": E, "nu_star": nu, "bc": bc,
                         "source": "the static path's own elastic factorisation of the same mesh (unit-strain "
                                   "solves; equals rvehom.elastic's implicit C* to 1e-9)"}
    result["initial_slope"] = assess.initial_slope(rows, path.direction, C)


#: the last cell's shared set-up (StaticShared), by _shared_key: one entry
_SHARED: dict = {}


def _shared_key(rve, materials, params, bc: str):
    """What the shared set-up of a static run depends on: a hash of the cell's local geometry and
    tags (a sweep loads the same mesh again for each case: the same key), its lengths and origin,
    the rank count, the materials, the boundary kind, the law and the refinement options (not the
    direction, the stop rule or the strain end). None: no sharing. Every rank must hit (run_static
    takes the minimum over the ranks)."""
    import hashlib
    try:
        msh = rve.mesh
        h = hashlib.blake2b(np.ascontiguousarray(msh.geometry.x).tobytes(), digest_size=16)
        ct = getattr(rve, "cell_tags", None)
        if ct is not None:
            h.update(np.ascontiguousarray(ct.indices).tobytes())
            h.update(np.ascontiguousarray(ct.values).tobytes())
        ex = params.explicit
        return (type(rve).__name__, msh.comm.size, h.hexdigest(), repr(getattr(rve, "lengths", None)),
                repr(getattr(rve, "x0", None)), repr(materials), bc, ex.law, float(ex.snap_margin),
                bool(params.refine), getattr(params, "refine_h", None), getattr(params, "refine_mode", "auto"))
    except Exception:                      # noqa: BLE001 (an unusual cell object: no sharing)
        return None


def run_static(rve, materials, params, csv, *, progress: bool = False, on_setup=None):
    """One static strength run on rve's communicator (collective; the path runs on rank 0 and the
    rows and result are broadcast). Same result fields and CSV columns as run_strength, plus
    method/rate "static", crack_length, solves and iterations."""
    comm = rve.mesh.comm
    if rve.mesh.topology.dim != 2:
        raise InputError("--static", True, "a 2D cell", "the static path is 2D")
    if getattr(params, "plane", "strain") != "strain":
        raise InputError("--plane", params.plane, "strain with --static", "the static path is plane strain")
    if getattr(params, "fields", None):
        raise InputError("--fields", params.fields, "none with --static", "the static path writes no field files")
    bc = params.explicit.bc
    if bc not in ("periodic", "simplified"):
        raise InputError("bc", bc, "periodic or simplified for a strength run")
    t0 = time.perf_counter()
    mats = materials.by_tag() if hasattr(materials, "by_tag") else dict(materials)
    key = _shared_key(rve, materials, params, bc)
    sh = _SHARED.get(key) if key is not None else None
    # usable: every rank has the entry, and rank 0's holds the gathered problem (it was rank 0 then)
    mine = int(sh is not None and (comm.rank != 0 or sh.gathered is not None))
    if comm.size > 1:
        from mpi4py import MPI
        hit = comm.allreduce(mine, op=MPI.MIN)
    else:
        hit = mine
    if not hit:
        from .refine import refine_if_needed
        sh = StaticShared()
        sh.rve, sh.refinement = refine_if_needed(rve, materials, params)
        sh.t_refine = time.perf_counter() - t0
        t1 = time.perf_counter()
        sh.gathered, sh.info = _gather_cells(sh.rve, mats, bc)
        sh.t_gather = time.perf_counter() - t1
        _SHARED.clear()                                   # one cell at a time (memory: Z columns, K_el)
        if key is not None:
            _SHARED[key] = sh
    rve, refinement = sh.rve, sh.refinement
    t_refine = time.perf_counter() - t0
    gathered, (n_red, lengths, _) = sh.gathered, sh.info
    t_gather = 0.0 if hit else sh.t_gather
    t_refine -= t_gather
    path = params.strain_path(2)
    stop_drop = params.stop_drop if params.stop_drop is not None else DEFAULT_STOP_DROP
    payload = None
    if comm.rank == 0:
        try:
            t1 = time.perf_counter()
            if sh.prob is None:
                sh.prob = _canonical(*gathered, n_red, lengths, bc)
            prob = sh.prob
            model = StaticModel(prob, mats, path.direction, params.explicit.law, params.explicit.snap_margin,
                                shared=sh, kernel=fused.select_kernel(getattr(params.explicit, "kernel", None)))
            fresh_factor = sh.factor is None
            model.elastic_factor()
            warns = list(model.warnings)
            if hasattr(materials, "ceramic"):
                from .source import MeshSource
                warns += MeshSource.check_phases(rve, materials, warn=False)
            t_setup = time.perf_counter() - t1
            writer = CurveWriter(csv, None, columns=curve_columns(2))
            t2 = time.perf_counter()
            try:
                rows, notes = run_path(model, writer, stop_drop, params.strain_end, popin=params.popin,
                                       progress=progress)
            finally:
                writer.close()
            t_path = time.perf_counter() - t2
            t3 = time.perf_counter()
            Cstar = model.elastic_C()
            t_cstar = time.perf_counter() - t3
            hold = getattr(model, "_popin", None)
            popin = {"mode": params.popin, "checked": bool(params.popin != "off" and hold is not None and hold.supported),
                     "reason": "" if hold is None or hold.supported else hold.reason,
                     "limit": model.popin_limit, "checks": model.popin_checks,
                     **(hold.info() if hold is not None and hold.supported else {})}
            payload = ("ok", rows, notes, warns, model.info(), model.crack_length(),
                       {"solves": model.solves, "iterations": model.iterations, "steps": model.nstep,
                        "newton_steps": model.newton_steps, "newton_iterations": model.newton_iterations,
                        "newton_fallbacks": model.newton_fallbacks, "newton_dampings": model.newton_dampings,
                        "newton_halvings": model.newton_halvings, "secant_iterations": model.secant_iterations,
                        "newton_overshoots": model.newton_overshoots, "newton_reversals": model.newton_reversals,
                        "reduced_newton": bool(REDUCED_NEWTON), "newton_full_checks": model.newton_full_checks,
                        "reduced_fallbacks": model.reduced_fallbacks,
                        "reduced_secant_steps": model.reduced_secant_steps,
                        "reduced_secant_iterations": model.reduced_secant_iterations,
                        "halvings": model.halvings, "unconverged_steps": model.unconverged,
                        "factorisations": model.solver.factorisations + int(fresh_factor),
                        "cg_iterations": model.solver.cg_iterations, **model.linear_counts()},
                       {"refine_s": t_refine, "gather_s": t_gather, "setup_s": t_setup, "path_s": t_path,
                        "solve_s": model.t_solve, "assemble_s": model.t_assemble, "assess_s": t_cstar},
                       model.strength_field, Cstar, popin)
        except Exception as e:          # noqa: BLE001 (re-raised on every rank below)
            payload = ("error", e)
    payload = comm.bcast(payload, root=0) if comm.size > 1 else payload
    if payload[0] == "error":
        raise payload[1]
    _, rows, notes, warns, info, crack, counts, timings, field, Cstar, popin = payload
    if on_setup is not None:
        on_setup(warns)
    peak, later = static_peak(rows, path.direction, popin)
    for c in popin["checks"]:
        if c["outcome"] == "undecided" and c["stress_min_Pa"] < POPIN_FALL_NOTE * c["max_before_Pa"]:
            notes.append(f"the pop-in continuation from row {c['start_row']} dipped to {c['stress_min_Pa'] / 1e6:.4g} MPa "
                         f"and carried on to {c['stress_last_Pa'] / 1e6:.4g} MPa without running through the cell in "
                         f"{c['time_units']:.3g} time units: a crack that arrested, or a load carried in compression; "
                         "the explicit pass (--rate 10) may find a higher peak (docs/static.md 'Pop-in')")
    # the first top as a lower bound only where no continuation decided the pop-ins
    first = None if popin_decided(popin) else first_top(rows, path.direction)
    columns = curve_columns(2)
    cols = columns_block(columns, 2)
    cols[0] = {"name": "t", "unit": "-", "description": "load-step count (static path: no time)"}
    result = {
        "peak": {k: v for k, v in peak.items() if k.startswith(("sig", "eps")) or k == "t"}, "dim": 2,
        "peak_index": peak["index"], "peak_source": peak["source"], "theta_deg": path.theta_deg, "rate": "static", "bc": bc,
        "direction": list(path.direction), "method": "static",
        "steps": counts["steps"], "rows": len(rows), "t_end": rows[-1]["t"],
        "energy_balance_error": max_energy_error(rows, until_t=peak["t"]),
        "energy_balance_error_max": max_energy_error(rows),
        "energy_balance_error_end": float(rows[-1]["energy_error"]),
        "energy_residual_over_work_at_peak": rows[peak["index"]]["energy_error_work"],
        "post_peak_drop": peak["post_peak_drop"], "peak_at_end": peak["at_end"], "stop_drop": stop_drop,
        "peak_first_top": None if first is None or first["index"] == peak["index"] else {
            "measure_Pa": first["measure"], "row": first["index"],
            "note": ("the first top of the loading stress, below the peak: a crack popped in there and the path "
                     "reloaded; under a fast enough loading its crack runs on and the strength is this lower "
                     "value (a 197k-cell 95 % cell at 45 deg: the explicit pass at 1 1/s reloads past the "
                     "pop-in, at 10 1/s it fails there; docs/static.md 'Pop-in')")},
        "peak_later_top": None if later is None else {
            "measure_Pa": later["measure"], "row": later["index"],
            "note": ("the static path reached this higher loading stress after the row the explicit continuation "
                     f"started from (row {peak['index']}), whose crack ran through the cell (rvehom.popin): not "
                     "the peak (docs/static.md 'Pop-in')" if popin["limit"] is not None else
                     f"after a snap-back dip below {POPIN_FALL:g} x the peak the path reloaded to this higher "
                     "loading stress (a crack that popped in and arrested); not the peak: docs/static.md "
                     "'Stop rule'")},
        "popin": popin,
        "damaged_cells": rows[-1]["damaged_cells"], "dissipated_end": rows[-1]["dissipated"],
        "external_end": rows[-1]["external"], **crack,
        "crack_length_method": ("sum of area / band width h over the brittle cells whose strength fell "
                                f"below {CRACKED_SHARE:g} f_t (crack_length_damaged: over all damaged cells)"),
        **counts, "notes": notes, "model": info, "warnings": warns, "refinement": refinement,
        "setup_reused": bool(hit),
        "timings": {**timings, "run_s": time.perf_counter() - t0}, "columns": cols,
    }
    if field is not None:
        result["strength_field"] = field
    whole = result["energy_balance_error_max"]
    if whole > ENERGY_NOTE_ABOVE:
        result["energy_balance_note"] = (
            f"the whole-run energy error {whole:.2g} is that of the external work's trapezoid rule over the "
            "load steps that follow a snap-back (mostly after the peak): such a step goes from one equilibrium "
            "state to the next, the static path has no states between them, and the macro stress along it is "
            "not linear in the strain; the elastic energy and the dissipation are the law's closed forms at "
            "the rows (the dissipation per crack length is the objective measure: docs/static.md 'Energy'); "
            f"up to the peak the error is {result['energy_balance_error']:.2g}")
        notes.append(result["energy_balance_note"])
    assess_static(result, rows, path, Cstar, bc)
    result["timings"]["run_s"] = time.perf_counter() - t0
    return StrengthRun(None, None, peak, None, columns, result, [])
