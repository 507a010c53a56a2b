"""Implicit linear elastic homogenisation of a 2D or 3D RVE: C*, E*, nu* (SI units).

2D cells are plane strain: three unit cases give the 3x3 C* in Voigt [11, 22, 12]. 3D cells
(tetrahedra, gdim 3) give the 6x6 C* in Voigt [11, 22, 33, 23, 13, 12] from six unit cases,
with the engineering constants and the symmetry class (rvehom.anisotropy3d). Shear is
engineering shear; column j of C* is the volume-averaged stress for unit strain j. Load
cases impose a macroscopic strain E (or stress, for `traction`). Boundary-condition kinds:

- ``periodic``  u = E x + w, w periodic (PeriodicMap): solve P^T K P w_r = -P^T K u_E with
  one reduced node pinned (removes the rigid translation), w = P w_r.
- ``kinematic`` u = E x on the whole boundary (upper estimate).
- ``traction``  uniform traction t = Sigma n on the boundary, unit stresses; rigid motions
  removed by the minimal kinematic constraints (2D: a corner pinned and one more y dof; 3D:
  a corner pinned, y and z at the next corner along x, z at the next corner along y);
  C* = S*^-1 from the volume-averaged strains (lower estimate).
- ``simplified`` the paper's section 2.4: every side restrained in its normal direction,
  the released high side of axis j moved by u_j = L_j eps (one case per axis); C_ij from the
  reaction forces (sigma_ii = R_i / area of side i; 2D: eqs 14-17 with sigma_11 = R1/b,
  sigma_22 = R2/a). No shear case: the shear rows and columns are NaN (null in JSON).
  Note: the paper's eq 17 prints nu* = R1/(R1+R2); with its eq 15 it must be R2/(R1+R2),
  which is what we use.

E*, nu*: 2D the paper's eqs 14-15 from C11, C12; 3D the engineering E1 and nu12.

Solvers: ``direct`` (MUMPS LU) and ``iterative`` (CG + GAMG with the rigid-body
near-null space: translations and rotations). Every solve's true residual is checked.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
import dolfinx.fem.petsc
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import __version__
from .anisotropy3d import SYMMETRY_TOL, engineering_constants, symmetry_class
from .bounds import all_bounds, all_bounds_3d, reuss, reuss_3d, rule_of_mixtures, voigt, voigt_3d
from .errors import InputError, MeshCheckError, SimulationError, check_range
from .materials import E_nu_from_C, E_nu_plane_stress, MaterialSet, check_plane, in_plane
from .periodic import TOL_FRACTION_OF_H, PeriodicMap, min_cell_size, rigid_body_nullspace, rve_box
from .reduced import ReducedSystem, energy_cg

from .loading import BC_KINDS  # noqa: E402  (one list for every command)
SOLVERS = ("direct", "iterative")
#: what a caller may ask for: a solver, or "auto" (resolve_solver: CG + GAMG for periodic 3D cells
#: above AUTO_DIRECT_MAX_DOFS_3D, direct otherwise)
SOLVER_CHOICES = SOLVERS + ("auto",)
DEGREES = (1, 2)
#: "auto" keeps MUMPS (exact to round-off) for periodic 3D cells up to this many dofs and takes CG +
#: GAMG, stopped on the energy error (ENERGY_TOL_3D), above (the other bc kinds stop CG on the
#: residual, whose C* error at the 3D rtol is ~1e-3 on small cells: they stay direct): on the 2-core machine, 2 ranks, idle, the energy-stopped CG gave the full 6x6 C* of a
#: 36k-dof brick cell in 0.70 s against 1.68 s for MUMPS and of a 145k-dof one in 2.8 s against
#: 11.2 s (0.42 / 1.25 GB), C* within 1.9e-6 / 8.5e-7 of the direct one (docs/3d.md, "Solver choice")
AUTO_DIRECT_MAX_DOFS_3D = 30_000
#: MUMPS memory model for 3D cells (sum over ranks, bytes): DIRECT_MEM_3D[degree] * (dofs / 1e5) **
#: DIRECT_MEM_EXPONENT, fitted above the measured peaks (P1: 0.66 / 2.14 / 5.04 GB at 36k / 145k /
#: 329k dofs on 1 rank, 6.63 GB on 2; P2: 6.95 / 9.75 GB at 250k on 1 / 2 ranks); a direct 3D solve
#: whose estimate exceeds the memory the machine has available is refused before the factorisation
#: (the kernel would kill it: a 1.03M-dof P1 cell took 25 GB on 2 ranks)
DIRECT_MEM_3D = {1: 1.35e9, 2: 2.9e9}
DIRECT_MEM_EXPONENT = 1.2

#: Voigt index -> tensor index pair: 2D [11, 22, 12], 3D [11, 22, 33, 23, 13, 12]
VOIGT = {2: ((0, 0), (1, 1), (0, 1)), 3: ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))}


def unit_tensors(dim: int, shear: float) -> list[np.ndarray]:
    """One symmetric dim x dim tensor per Voigt index: 1 on the diagonal entry, `shear` on
    both off-diagonal entries (0.5: unit engineering strain; 1: unit stress)."""
    out = []
    for i, j in VOIGT[dim]:
        T = np.zeros((dim, dim))
        T[i, j] = T[j, i] = 1.0 if i == j else shear
        out.append(T)
    return out


#: unit macro strains (tensor components) for Voigt columns [11, 22, 12 (gamma = 1)]
UNIT_STRAINS = unit_tensors(2, 0.5)
#: unit macro stresses (tensor components) for Voigt [11, 22, 12]
UNIT_STRESSES = unit_tensors(2, 1.0)


@dataclass
class ElasticResult:
    """Effective stiffness of one RVE (2D plane strain or 3D) and how it was obtained."""

    C: np.ndarray                 # Pa, 3x3 Voigt [11,22,12] or 6x6 [11,22,33,23,13,12] (NaN: not given)
    E_star: float                 # Pa, 2D: eqs 14-15 from C11, C12; 3D: E1
    nu_star: float                # 2D: eqs 14-15; 3D: nu12
    bc: str
    degree: int
    solver: str
    ndofs: int                    # full vector dofs
    ndofs_solved: int             # dofs of the solved system (reduced for periodic)
    ranks: int
    timings: dict                 # assemble_s, solve_s, total_s (s)
    bounds: dict                  # name -> {E, nu, C}
    anisotropy: dict
    vf: float                     # ceramic area (2D) / volume (3D) fraction of the mesh
    volume: float                 # cell area, m^2 (2D) or volume, m^3 (3D)
    residuals: list               # relative true residual per load case
    checks: dict                  # self-checks (average strain vs imposed, ...)
    inputs: dict
    fields: list = field(default_factory=list, repr=False)   # displacement Functions (optional)
    dim: int = 2                  # geometric dimension of the cell
    engineering: dict | None = None   # 3D: E1..E3 (Pa), nu12, nu13, nu23, G23, G13, G12 (Pa)
    symmetry: dict | None = None      # 3D: class, axis, tolerance, distances (anisotropy3d)
    phases: dict | None = None        # per-phase mean strain/stress per case, strain concentration A
    plane: str = "strain"             # 2D: plane strain (eps33 = 0) or plane stress (sigma33 = 0)

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN -> None), without the field Functions."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "fields"}
        d["C"] = [[None if not math.isfinite(v) else float(v) for v in row] for row in np.asarray(self.C)]
        return _nan_to_none(d)


def _nan_to_none(o):
    """Recursively replace non-finite floats by None (strict JSON)."""
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_nan_to_none(v) for v in o]
    if isinstance(o, np.ndarray):
        return _nan_to_none(o.tolist())
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    return o


def E_nu_22(C) -> tuple[float, float]:
    """E*, nu* from the y-direction uniaxial-strain case: eqs 14-15 with C22, C12, Pa."""
    C22, C12 = float(C[1][1]), float(C[0][1])
    return (C22 + 2 * C12) * (C22 - C12) / (C22 + C12), C12 / (C22 + C12)


def anisotropy(C, plane: str = "strain") -> dict:
    """2D: C11 vs C22 and C66 vs (C11-C12)/2 (= 1 for isotropy); E*, nu* from C22 too (plane
    stress: nu = C12/C22, E = (C22^2 - C12^2)/C22). 3D: C22/C11, C33/C11 and the shear ratios
    C44, C55, C66 over (C11-C12)/2."""
    C = np.asarray(C, float)
    if C.shape == (6, 6):
        c_iso = 0.5 * (C[0, 0] - C[0, 1])
        return {"C22_over_C11": C[1, 1] / C[0, 0], "C33_over_C11": C[2, 2] / C[0, 0],
                "C66_isotropic": c_iso, "shear_ratios": [C[k, k] / c_iso for k in (3, 4, 5)]}
    E22, nu22 = E_nu_22(C) if plane == "strain" else E_nu_plane_stress([[C[1, 1], C[0, 1]], [C[0, 1], C[1, 1]]])
    c_iso = 0.5 * (C[0, 0] - C[0, 1])
    return {"C22_over_C11": C[1, 1] / C[0, 0], "E_star_22": E22, "nu_star_22": nu22,
            "C66": C[2, 2], "C66_isotropic": c_iso, "shear_ratio": C[2, 2] / c_iso}


# --- forms ------------------------------------------------------------------------------

def _eps(u):
    """Small strain tensor."""
    return ufl.sym(ufl.grad(u))


def _sigma(e, lam, mu):
    """Isotropic Hooke's law on a strain tensor e (2D: plane strain), Pa."""
    return lam * ufl.tr(e) * ufl.Identity(e.ufl_shape[0]) + 2 * mu * e


def material_fields(rve, materials: MaterialSet):
    """DG0 Lame fields lambda, mu (Pa) from the cell tags; every owned cell must be tagged."""
    mesh = rve.mesh
    Q = dolfinx.fem.functionspace(mesh, ("DG", 0))
    lam, mu, tag_f = dolfinx.fem.Function(Q), dolfinx.fem.Function(Q), dolfinx.fem.Function(Q)
    for f in (lam, mu):
        f.x.array[:] = np.nan
    by_tag = materials.by_tag()
    for tag, m in by_tag.items():
        cells = Q.dofmap.list[rve.cell_tags.find(tag), 0]  # DG0 dof of each tagged cell
        lam_m, mu_m = m.lame
        lam.x.array[cells], mu.x.array[cells] = lam_m, mu_m
        tag_f.x.array[cells] = 1.0 if tag == 1 else 0.0
    n_own = mesh.topology.index_map(mesh.topology.dim).size_local
    missing = mesh.comm.allreduce(int(np.isnan(lam.x.array[:n_own]).sum()))
    if missing:
        raise MeshCheckError(getattr(rve, "path", None) or "<mesh>",
                             f"{missing} cells carry no material tag in {sorted(by_tag)}")
    for f in (lam, mu, tag_f):
        f.x.scatter_forward()
    return lam, mu, tag_f


def _assemble_scalar(form) -> float:
    """Assemble a scalar form over all ranks."""
    comm = form.mesh.comm
    return comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


# --- linear algebra ---------------------------------------------------------------------

#: GAMG prolongation smoothing steps for 3D cells: unsmoothed aggregation, whose set-up is
#: 5-7x cheaper while set-up + six solves take about as long as with smoothing (more but
#: cheaper iterations; `python bench/elastic3d.py --gamg-ab 2`, bench/RESULTS.md "3D
#: elastic"); 2D keeps PETSc's default (1). -rvehom_per_pc_gamg_agg_nsmooths overrides it.
GAMG_SMOOTHS_3D = 0
#: periodic iterative solves: CG and the finest-level smoother multiply with a block (BAIJ) copy of
#: the reduced matrix (15-20 % faster products than AIJ at 330k dofs; GAMG needs the AIJ one)
BLOCK_PRODUCTS = True


class _Solver:
    """A constrained SPD solve A u = b with rows R fixed (A copied, rows/cols zeroed)."""

    def __init__(self, A: PETSc.Mat, rows: np.ndarray, kind: str, near_null, rtol: float, prefix: str,
                 gamg_smooths: int | None = None, copy: bool = True, amat: PETSc.Mat | None = None):
        """copy=False: constrain A itself (the caller's matrix is changed). amat: the same matrix in
        another format (iterative: a block BAIJ copy, constrained in place too) for the products of
        CG and of the finest-level smoother; GAMG builds its hierarchy from A."""
        self.A0 = A
        self.rows = np.asarray(rows, dtype=PETSc.IntType)
        diag = A.getDiagonal()
        n = diag.getSize()
        self.dscale = diag.sum() / n  # keeps the constrained rows well scaled for CG
        self.A = A.copy() if copy else A
        self.A.zeroRowsColumns(self.rows, diag=self.dscale)
        self.Amat = self.A
        if amat is not None and kind == "iterative":
            amat.zeroRowsColumns(self.rows, diag=self.dscale)
            self.Amat = amat
        if near_null is not None:
            self.A.setNearNullSpace(near_null)
        ksp = PETSc.KSP().create(A.getComm())
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(self.Amat, self.A)
        if self.Amat is not self.A:
            ksp.getPC().setUseAmat(True)
        if kind == "direct":
            ksp.setType("preonly")
            ksp.getPC().setType("lu")
            ksp.getPC().setFactorSolverType("mumps")
        else:
            ksp.setType("cg")
            ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            ksp.getPC().setType("gamg")
            if gamg_smooths is not None:
                ksp.getPC().setGAMGSmooths(gamg_smooths)
            ksp.setTolerances(rtol=rtol, atol=0.0, max_it=5000)
        ksp.setFromOptions()
        self.ksp, self.kind = ksp, kind
        # accepted true residual: 1e-8, or 10 x a looser iterative tolerance the caller chose
        self.res_max = max(1e-8, 10 * rtol) if kind == "iterative" else 1e-8
        self.its = []
        self.energy_estimates: list[float] = []

    def setup(self):
        """Factorise / build the preconditioner."""
        self.ksp.setUp()

    def solve(self, f: PETSc.Vec, g: PETSc.Vec | None) -> tuple[PETSc.Vec, float]:
        """Solve with load f and values g (read on the constrained rows only; None: zero).

        Returns (u, relative true residual of the constrained system)."""
        b = f.copy()
        lo, hi = b.getOwnershipRange()
        vals = np.zeros(len(self.rows)) if g is None else g.getArray()[self.rows - lo].copy()
        if g is not None:
            # lifting with g restricted to the constrained rows only
            gr = b.duplicate()
            gr.set(0.0)
            gr.setValues(self.rows, vals)
            gr.assemble()
            tmp = b.duplicate()
            self.A0.mult(gr, tmp)
            b.axpy(-1.0, tmp)
        b.setValues(self.rows, self.dscale * vals)
        b.assemble()
        u = b.duplicate()
        u.set(0.0)
        self.ksp.solve(b, u)
        r = b.duplicate()
        self.A.mult(u, r)
        r.axpy(-1.0, b)
        bn = b.norm()
        res = r.norm() / bn if bn > 0 else r.norm()
        self.its.append(self.ksp.getIterationNumber())
        reason = self.ksp.getConvergedReason()
        if reason < 0 or not np.isfinite(res) or res > self.res_max:
            raise SimulationError(f"linear solve failed: KSP reason {reason}, relative residual {res:.3g}")
        return u, res

    def solve_energy(self, b: PETSc.Vec, tol: float, energy0: float) -> tuple[PETSc.Vec, float]:
        """Solve with load b (zero on the constrained rows) by CG stopped on the energy error
        (rvehom.reduced.energy_cg: estimated relative error of u^T K u below tol; energy0 = the
        affine part's energy u_E^T K u_E); returns (w, relative true residual)."""
        b = b.copy()
        b.setValues(self.rows, np.zeros(len(self.rows)))
        b.assemble()
        w, its, est = energy_cg(self.Amat, self.ksp.getPC(), b, tol, energy0)
        r = b.duplicate()
        self.A.mult(w, r)
        r.axpy(-1.0, b)
        bn = b.norm()
        res = r.norm() / bn if bn > 0 else r.norm()
        self.its.append(its)
        self.energy_estimates.append(est)
        if not np.isfinite(res) or res > energy_res_max(tol):
            raise SimulationError(f"linear solve failed: energy CG stopped at {its} iterations with relative "
                                  f"residual {res:.3g} (> {energy_res_max(tol):g})")
        return w, res

    def destroy(self):
        """Free PETSc objects."""
        self.ksp.destroy()
        self.A.destroy()


def _rigid_modes_full(V, x0) -> PETSc.NullSpace:
    """Translations and rotations on the full space V (owned dofs), orthonormalised."""
    n = V.dofmap.index_map.size_local
    d = V.dofmap.index_map_bs
    X = V.tabulate_dof_coordinates()[:n, :d] - np.asarray(x0)[:d]
    return rigid_body_nullspace(
        X, lambda: PETSc.Vec().createMPI((d * n, PETSc.DECIDE), bsize=d, comm=V.mesh.comm))


# --- the homogenisation -----------------------------------------------------------------

class _Cell:
    """Forms, fields and boundary-dof sets of one RVE (2D or 3D), shared by all bc kinds."""

    def __init__(self, rve, materials: MaterialSet, degree: int):
        self.rve, self.mesh = rve, rve.mesh
        mesh = self.mesh
        self.comm = mesh.comm
        self.dim = d = mesh.geometry.dim
        if d not in VOIGT or mesh.topology.dim != d:
            raise MeshCheckError(getattr(rve, "path", None) or "<mesh>",
                                 f"topological/geometric dimension {mesh.topology.dim}/{d}: "
                                 "expected a 2D triangle or 3D tetrahedron cell")
        self.voigt = VOIGT[d]
        self.V = V = dolfinx.fem.functionspace(mesh, ("Lagrange", degree, (d,)))
        self.lam, self.mu, self.tag = material_fields(rve, materials)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        dx = ufl.Measure("dx", domain=mesh)
        self.a = dolfinx.fem.form(ufl.inner(_sigma(_eps(u), self.lam, self.mu), _eps(v)) * dx)
        self.u = dolfinx.fem.Function(V, name="u")
        s = _sigma(_eps(self.u), self.lam, self.mu)
        e = _eps(self.u)
        # the cell integrals of the Voigt stress and strain components in ONE vector assembly: a
        # DG0 test function with 2 nv components picks them per cell (2 nv scalar assemblies before;
        # the total and the ceramic sums are taken from the same per-cell values)
        nv = len(self.voigt)
        self.Qi = dolfinx.fem.functionspace(mesh, ("DG", 0, (2 * nv,)))
        tau = ufl.TestFunction(self.Qi)
        comps = [s[i, j] for i, j in self.voigt] + [e[i, j] for i, j in self.voigt]
        self.cell_integrals = dolfinx.fem.form(ufl.inner(ufl.as_vector(comps), tau) * dx)
        n_cells = mesh.topology.index_map(d).size_local
        n_qi = self.Qi.dofmap.index_map.size_local
        self._ceramic_w = np.zeros(n_qi)  # 1 on the Qi dof of an owned ceramic cell (tag field)
        qdof = self.Qi.dofmap.list[:n_cells, 0]
        keep = qdof < n_qi
        self._ceramic_w[qdof[keep]] = self.tag.x.array[self.tag.function_space.dofmap.list[:n_cells, 0][keep]]
        self.phase_rows: list = []    # per load case (ceramic int sigma, int eps, total int sigma, int eps)
        self.volume = _assemble_scalar(dolfinx.fem.form(1.0 * dx))
        self.vf = _assemble_scalar(dolfinx.fem.form(self.tag * dx)) / self.volume
        imap = V.dofmap.index_map
        self.n_owned = imap.size_local
        self.ndofs = d * imap.size_global
        self.start = imap.local_range[0]
        X = V.tabulate_dof_coordinates()[: self.n_owned, :d]
        self.X = X
        x0, L = rve_box(rve, V.tabulate_dof_coordinates(), self.comm, d)
        self.x0, self.L = x0, L
        tol = TOL_FRACTION_OF_H * min_cell_size(mesh)
        self.tol = tol
        self.low = [np.abs(X[:, k] - x0[k]) < tol for k in range(d)]
        self.high = [np.abs(X[:, k] - x0[k] - L[k]) < tol for k in range(d)]
        box = float(np.prod(L))
        if abs(self.volume - box) > 1e-8 * box:
            what = "area" if d == 2 else "volume"
            raise MeshCheckError(getattr(rve, "path", None) or "<mesh>",
                                 f"cell {what} {self.volume:.9g} differs from the box {box:.9g} (m^{d})")

    @property
    def boundary(self) -> np.ndarray:
        """Owned nodes on any side of the cell."""
        return np.any(self.low + self.high, axis=0)

    def rows(self, mask: np.ndarray, comp: int) -> np.ndarray:
        """Global row indices of component comp of the owned nodes in mask."""
        return self.dim * (self.start + np.flatnonzero(mask)) + comp

    def affine(self, E: np.ndarray, f: dolfinx.fem.Function | None = None) -> dolfinx.fem.Function:
        """Interpolated u = E (x - x0), m (exact for P1/P2)."""
        f = f or dolfinx.fem.Function(self.V)
        if not hasattr(self, "_dof_x"):   # Lagrange dofs are point values at these coordinates
            self._dof_x = self.V.tabulate_dof_coordinates()[:, : self.dim] - self.x0[None, :]
        f.x.array[:] = (self._dof_x @ np.asarray(E, float).T).ravel()
        return f

    def integrals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Integrals over the cell and over the ceramic of the stress (Pa m^d) and strain (m^d;
        Voigt, engineering shear) of self.u: (sigma, eps, sigma ceramic, eps ceramic)."""
        b = dolfinx.fem.assemble_vector(self.cell_integrals)
        nv = len(self.voigt)
        per_cell = b.array[: len(self._ceramic_w) * 2 * nv].reshape(-1, 2 * nv)
        tot = self.comm.allreduce(per_cell.sum(axis=0), op=MPI.SUM)
        cer = self.comm.allreduce(self._ceramic_w @ per_cell, op=MPI.SUM)
        for v in (tot, cer):
            v[nv + self.dim:] *= 2.0
        return tot[:nv], tot[nv:], cer[:nv], cer[nv:]

    def averages(self, ints=None) -> tuple[np.ndarray, np.ndarray]:
        """Volume averages of stress (Pa) and strain (Voigt, engineering shear) of self.u (from
        `ints`, the integrals() of the current self.u, if given)."""
        s, e, _, _ = self.integrals() if ints is None else ints
        return s / self.volume, e / self.volume

    def record_phases(self, ints=None) -> None:
        """Store the ceramic and total integrals of stress and strain (Voigt, engineering shear) of
        self.u, for the per-phase averages of the `phases` block (`ints`: as in averages)."""
        s, e, sc, ec = self.integrals() if ints is None else ints
        self.phase_rows.append((sc, ec, s, e))

    def voigt_of(self, T: np.ndarray, shear: float) -> np.ndarray:
        """Voigt vector of a symmetric tensor T; shear entries times `shear` (2: engineering)."""
        return np.array([T[i, j] * (1.0 if i == j else shear) for i, j in self.voigt])

    def owned_vec_array(self, vec: PETSc.Vec) -> np.ndarray:
        """Owned part of a full-space PETSc vector as (n_owned, dim)."""
        return vec.getArray()[: self.dim * self.n_owned].reshape(-1, self.dim)


#: Poisson ratio above which P1 triangles/tetrahedra lock noticeably (measured, docs/elastic.md)
NU_LOCKING = 0.45


def reference_bounds(materials: MaterialSet, vf: float, dim: int, plane: str = "strain") -> tuple[dict, list[str]]:
    """The reference bounds {name: {E, nu}} that apply to these phases, and notes on those that do
    not (e.g. Hashin-Shtrikman needs phases ordered in bulk and shear): bounds never block a result.
    Plane stress: the 2D bounds of the plane-stress phases, E and nu from their C (E_nu_plane_stress);
    the rule of mixtures of the phases' own E, nu."""
    if dim == 2 and plane == "stress":
        est, notes = _estimates(in_plane(materials, plane), vf, dim)
        out = {k: dict(zip(("E", "nu"), E_nu_plane_stress(e.C))) for k, e in est.items() if e.C is not None}
        rm = rule_of_mixtures(materials.ceramic, materials.polymer, vf)
        return {"rule_of_mixtures": {"E": rm.E, "nu": rm.nu}, **out}, notes
    est, notes = _estimates(materials, vf, dim)
    return {k: {"E": e.E, "nu": e.nu} for k, e in est.items()}, notes


def _estimates(materials: MaterialSet, vf: float, dim: int) -> tuple[dict, list[str]]:
    """The bounds module's estimates for these phases (plane strain in 2D), and notes."""
    try:
        est = (all_bounds_3d if dim == 3 else all_bounds)(materials.ceramic, materials.polymer, vf)
        notes = []
    except InputError as e:
        c, p = materials.ceramic, materials.polymer
        est = {"rule_of_mixtures": rule_of_mixtures(c, p, vf),
               "voigt": (voigt_3d if dim == 3 else voigt)(c, p, vf), "reuss": (reuss_3d if dim == 3 else reuss)(c, p, vf)}
        notes = [f"Hashin-Shtrikman bounds not given: {e}"]
    return est, notes


def phase_block(cell: _Cell, bc: str, C: np.ndarray) -> dict:
    """The `phases` block: per phase (ceramic tag 1, polymer tag 2) its volume fraction, the
    mean strain and stress of every load case (Voigt, engineering shear; Pa) and the strain
    concentration tensor A with <eps>_phase = A_phase E (E: the macro strain of the case: the
    imposed unit strain for periodic/kinematic, the averaged strain for traction; not given for
    simplified, whose cases have no shear). Checks: |sum_p f_p A_p - I| and the relative
    difference of sum_p f_p <sigma>_p from C* E."""
    rows = cell.phase_rows
    nv, V = len(cell.voigt), cell.volume
    vol = {"ceramic": cell.vf * V, "polymer": (1.0 - cell.vf) * V}
    E_mac = {"periodic": np.eye(nv), "kinematic": np.eye(nv)}.get(bc)
    if bc == "traction":
        E_mac = np.linalg.inv(C)      # columns: the averaged strain per unit stress
    out, sumA, sum_sig = {}, np.zeros((nv, nv)), np.zeros((nv, len(rows)))
    for name, tag in (("ceramic", 1), ("polymer", 2)):
        if vol[name] <= 1e-12 * V:
            continue
        if name == "ceramic":
            sig = np.array([r[0] for r in rows]).T / vol[name]
            eps = np.array([r[1] for r in rows]).T / vol[name]
        else:
            sig = np.array([r[2] - r[0] for r in rows]).T / vol[name]
            eps = np.array([r[3] - r[1] for r in rows]).T / vol[name]
        f = vol[name] / V
        sum_sig += f * sig
        A = None
        if E_mac is not None:
            A = eps @ np.linalg.inv(E_mac)
            sumA += f * A
        out[name] = {"tag": tag, "volume_fraction": f,
                     "strain_concentration": None if A is None else A.tolist(),
                     "mean_strain": eps.T.tolist(), "mean_stress_Pa": sig.T.tolist()}
    checks = {}
    if E_mac is not None:
        CE = np.asarray(C) @ E_mac
        checks = {"sum_fA_minus_identity_max": float(np.abs(sumA - np.eye(nv)).max()),
                  "sum_f_mean_stress_vs_C_E_rel": float(np.abs(sum_sig - CE).max() / np.abs(CE).max())}
    note = ("cases: unit macro strains (Voigt columns)" if bc in ("periodic", "kinematic") else
            "cases: unit macro stresses; E = the averaged strain" if bc == "traction" else
            "simplified: normal-strain cases only; no strain concentration tensor")
    return {**out, "cases": note, "checks": checks}


def _check_options(bc, degree, solver):
    """Validate the option names."""
    if bc not in BC_KINDS:
        raise InputError("bc", bc, f"one of {BC_KINDS}")
    if degree not in DEGREES:
        raise InputError("degree", degree, f"one of {DEGREES}")
    if solver not in SOLVER_CHOICES:
        raise InputError("solver", solver, f"one of {SOLVER_CHOICES}")


def direct_memory_estimate(ndofs: int, degree: int, ranks: int) -> float:
    """Estimated peak memory (bytes, all ranks) of the MUMPS solve of a 3D cell (DIRECT_MEM_3D)."""
    return DIRECT_MEM_3D[degree] * (ndofs / 1e5) ** DIRECT_MEM_EXPONENT * (1.0 + 0.35 * (ranks - 1))


def available_memory() -> float | None:
    """MemAvailable of this machine (bytes), None where /proc/meminfo is not readable."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        return None
    return None


def _machine_memory(comm) -> float | None:
    """The available memory of the nodes the ranks of comm run on (bytes; each node counted once),
    the same on every rank; None where a node cannot tell."""
    name = MPI.Get_processor_name()
    have = available_memory()
    seen = comm.allgather((name, have))
    per_node = dict(seen)
    if any(v is None for v in per_node.values()):
        return None
    return float(sum(per_node.values()))


def resolve_solver(solver: str, dim: int, ndofs: int, degree: int, ranks: int,
                   available: float | None = None, bc: str = "periodic") -> tuple[str, str]:
    """The solver to run and why: "auto" -> iterative for periodic 3D cells of more than
    AUTO_DIRECT_MAX_DOFS_3D dofs, direct otherwise; a direct 3D solve (asked or chosen) whose memory
    estimate (direct_memory_estimate) exceeds the available memory is refused (InputError) before
    it starts."""
    why = "given"
    if solver == "auto":
        if dim == 3 and bc == "periodic" and ndofs > AUTO_DIRECT_MAX_DOFS_3D:
            return "iterative", f"auto: iterative (periodic 3D cell, {ndofs} dofs > {AUTO_DIRECT_MAX_DOFS_3D})"
        why = ("auto: direct (2D cell)" if dim == 2 else
               f"auto: direct (3D cell, {ndofs} dofs <= {AUTO_DIRECT_MAX_DOFS_3D})" if bc == "periodic" else
               f"auto: direct (bc {bc}: CG stops on the residual)")
        solver = "direct"
    if solver == "direct" and dim == 3:
        need = direct_memory_estimate(ndofs, degree, ranks)
        have = available_memory() if available is None else available
        if have is not None and need > have:
            raise InputError("solver", solver if why == "given" else "auto -> direct",
                             "iterative for this cell (--solver iterative)",
                             f"MUMPS on {ndofs} P{degree} dofs on {ranks} rank(s) needs about "
                             f"{need / 1e9:.1f} GB, the machine has {have / 1e9:.1f} GB available")
    return solver, why


def _find_node(cell: "_Cell", point) -> int:
    """Global node index of the owned node at `point` (m) on some rank, else -1 everywhere."""
    d = np.linalg.norm(cell.X - np.asarray(point)[None, :], axis=1) if len(cell.X) else np.array([np.inf])
    k = int(np.argmin(d))
    g = cell.start + k if d[k] < cell.tol else -1
    return cell.comm.allreduce(g, op=MPI.MAX)


#: the CG relative tolerance when none is given: 2D cells (and the direct solver, which ignores it)
DEFAULT_RTOL = 1e-12
#: the CG relative tolerance of 3D cells when none is given: the loosest whose algebraic C* error
#: is >= 100x below the P1 discretisation error of the benchmark cells (bench/RESULTS.md,
#: "3D elastic", rtol study; docs/3d.md)
ITERATIVE_RTOL_3D = 1e-4


#: the relative energy tolerance of a 3D periodic CG solve when no rtol is given: CG stops when
#: the estimated error of each case's energy u^T K u (= V C*_jj) is below it (rvehom.reduced);
#: C* from the energy form then has an algebraic error of about this size (measured against tight
#: solves: bench/RESULTS.md "3D elastic", docs/3d.md)
ENERGY_TOL_3D = 1e-6
#: the largest relative true residual accepted from an energy-stopped solve is
#: min(ENERGY_RES_MAX, ENERGY_RES_FACTOR sqrt(energy_tol)): the energy, not the residual, is what
#: is converged (measured residuals 3-10 sqrt(energy_tol)); a failed solve shows one near 1
ENERGY_RES_MAX = 0.5
ENERGY_RES_FACTOR = 100.0


def energy_res_max(energy_tol: float) -> float:
    """The largest relative true residual accepted from a solve stopped at this energy tolerance."""
    return min(ENERGY_RES_MAX, ENERGY_RES_FACTOR * math.sqrt(energy_tol))


def default_rtol(dim: int, solver: str) -> float:
    """The CG relative tolerance used when the caller gives none (None)."""
    return ITERATIVE_RTOL_3D if dim == 3 and solver == "iterative" else DEFAULT_RTOL


def homogenise(rve, materials: MaterialSet | None = None, bc: str = "periodic", degree: int = 1,
               solver: str = "auto", rtol: float | None = None, keep_fields: bool = False,
               symmetry_tol: float = SYMMETRY_TOL, plane: str = "strain",
               energy_tol: float | None = None) -> ElasticResult:
    """Effective C* of the RVE for one boundary-condition kind: 3x3 (2D) or 6x6 (3D).

    rtol: CG relative tolerance (iterative); None: default_rtol (1e-12; 3D: ITERATIVE_RTOL_3D).
    energy_tol: periodic + iterative: stop CG on the estimated relative energy error of each load
    case instead (C* then from the energy form, its algebraic error ~ energy_tol); None: the 3D
    default ENERGY_TOL_3D when no rtol is given for a 3D periodic iterative solve, else residual
    stopping. A given rtol always means residual stopping (the tight-solve flag).
    symmetry_tol: relative distance within which a 3D C* is given a symmetry class; plane: a 2D
    cell in plane strain (default, the paper's) or plane stress (the phases' reduced moduli,
    rvehom.materials.plane_stress_equivalent; E*, nu* then the in-plane E_nu_plane_stress).
    """
    _check_options(bc, degree, solver)
    if energy_tol is not None:
        check_range("energy_tol", energy_tol, 0.0, 1.0, lo_open=True, hi_open=True)
    if rtol is not None:
        check_range("rtol", rtol, 0.0, 1.0, lo_open=True, hi_open=True)
    check_plane(plane, "plane")
    materials = materials or MaterialSet()
    if plane == "stress" and rve.mesh.geometry.dim == 3:
        raise InputError("plane", plane, "'strain' (the default) for a 3D cell", "plane stress is a 2D idealisation")
    t0 = time.perf_counter()
    cell = _Cell(rve, in_plane(materials, plane), degree)
    comm = cell.comm
    dim = rve.mesh.geometry.dim
    asked = solver
    solver, solver_choice = resolve_solver(solver, dim, cell.ndofs, degree, comm.size,
                                           available=_machine_memory(comm) if dim == 3 else None, bc=bc)
    if energy_tol is None and rtol is None and bc == "periodic" and solver == "iterative" and dim == 3:
        energy_tol = ENERGY_TOL_3D
    if bc != "periodic" or solver != "iterative":
        energy_tol = None
    if rtol is None:
        rtol = default_rtol(dim, solver)
    K = None
    if bc != "periodic":      # the periodic path assembles its reduced operator directly
        K = dolfinx.fem.petsc.assemble_matrix(cell.a)
        K.assemble()
    t_asm = time.perf_counter() - t0
    if bc == "periodic":
        out = _run_periodic(cell, K, solver, rtol, keep_fields, energy_tol=energy_tol)
    else:
        run = {"kinematic": _run_kinematic, "traction": _run_traction, "simplified": _run_simplified}[bc]
        out = run(cell, K, solver, rtol, keep_fields)
        K.destroy()
    C, residuals, checks, t_asm2, t_solve, nsolved, fields = out
    total = time.perf_counter() - t0
    timings = {"assemble_s": t_asm + t_asm2, "solve_s": t_solve, "total_s": total}
    timings = {k: comm.allreduce(v, op=MPI.MAX) for k, v in timings.items()}
    vf = min(max(cell.vf, 0.0), 1.0)
    eng = sym = None
    if cell.dim == 3:
        eng, sym = engineering_constants(C), symmetry_class(C, symmetry_tol)
        E_star, nu_star = eng["E1"], eng["nu12"]
    else:
        E_star, nu_star = (E_nu_from_C if plane == "strain" else E_nu_plane_stress)(C)
    bounds, notes = reference_bounds(materials, vf, cell.dim, plane)
    phases = phase_block(cell, bc, C)
    if degree == 1 and max(materials.ceramic.nu, materials.polymer.nu) > NU_LOCKING:
        notes.append(f"a phase has nu > {NU_LOCKING:g}: P1 locks mildly (C66 +1.2 % measured at nu 0.4999, not "
                     f"monotone in h); --degree 2 is recommended")
    checks = {**checks, "notes": notes, "solver_choice": solver_choice}
    inputs = {"materials": materials.to_dict(),
              "mesh": {"file": getattr(rve, "path", None), "sha256": getattr(rve, "sha256", None),
                       "x0": list(cell.x0), "lengths": list(cell.L)},
              "options": {"bc": bc, "degree": degree, "solver": solver, "solver_asked": asked,
                          "rtol": None if energy_tol is not None else rtol,
                          **({"energy_tol": energy_tol} if energy_tol is not None else {}),
                          **({"plane": plane} if cell.dim == 2 else {}),
                          **({"symmetry_tol": symmetry_tol} if cell.dim == 3 else {})},
              "version": __version__, "ranks": comm.size}
    return ElasticResult(C=C, E_star=E_star, nu_star=nu_star, bc=bc, degree=degree, solver=solver,
                         ndofs=cell.ndofs, ndofs_solved=nsolved, ranks=comm.size, timings=timings,
                         bounds=bounds, anisotropy=anisotropy(C, plane), vf=cell.vf, volume=cell.volume,
                         residuals=residuals, checks=checks, inputs=inputs, fields=fields,
                         dim=cell.dim, engineering=eng, symmetry=sym, phases=phases, plane=plane)


def _keep(cell, keep_fields, fields, ints=None):
    """Record the phase integrals of the current displacement (`ints`: its integrals() if
    already assembled); store a copy of it if asked."""
    cell.record_phases(ints)
    if keep_fields:
        f = dolfinx.fem.Function(cell.V, name=f"u{len(fields)}")
        f.x.array[:] = cell.u.x.array
        fields.append(f)


def periodic_fields(rve, strains, materials: MaterialSet | None = None, degree: int = 1,
                    solver: str = "direct") -> list[dict]:
    """Periodic solutions for given macro strains (d x d tensors): [{'u', 'sigma', 'eps'}].

    u: total displacement Function (m, per unit strain), sigma/eps: volume averages in
    Voigt order (2D [11, 22, 12], 3D [11, 22, 33, 23, 13, 12]; Pa; engineering shear).
    """
    _check_options("periodic", degree, solver)
    cell = _Cell(rve, materials or MaterialSet(), degree)
    solver, _ = resolve_solver(solver, cell.dim, cell.ndofs, degree, cell.comm.size,
                               available=_machine_memory(cell.comm) if cell.dim == 3 else None)
    strains = [np.asarray(E, float).reshape(cell.dim, cell.dim) for E in strains]
    C, res, checks, *_, fields = _run_periodic(cell, None, solver, 1e-12, True, strains)
    return [{"u": f, "sigma": C[:, j], "eps": checks["avg_strain"][j], "residual": res[j]}
            for j, f in enumerate(fields)]


def _run_periodic(cell: _Cell, K, solver, rtol, keep_fields, strains=None, energy_tol=None):
    """Periodic fluctuation on the reduced system; each macro strain -> a column of averaged stress.

    The reduced operator P^T K P and the right-hand sides -P^T K u_E are assembled directly
    (rvehom.reduced.ReducedSystem; K is not used). energy_tol (iterative, unit strains only): CG
    stopped on the energy error and C* from the energy form C_ij = a(u_i, u_j) / V (error
    quadratic in the solution error; rvehom.reduced); None: CG stopped on the residual (rtol) and
    C* from the volume-averaged stress."""
    unit = strains is None
    strains = unit_tensors(cell.dim, 0.5) if unit else strains
    energy = energy_tol is not None and solver == "iterative" and unit
    t0 = time.perf_counter()
    pm = PeriodicMap(cell.V, cell.rve, tol=cell.tol)
    rs = ReducedSystem(cell.a, pm, keep_block=solver == "iterative" and BLOCK_PRODUCTS)
    A = rs.A
    # pin the reduced node of the lower-left corner (rigid translation)
    g = _find_node(cell, cell.x0)
    if g < 0:
        raise MeshCheckError(getattr(cell.rve, "path", None) or "<mesh>", "no node at the lower-left corner")
    # reduced index of that node: it is independent, so its own reduced number
    r = -1
    own = np.flatnonzero(cell.start + np.arange(cell.n_owned) == g)
    if len(own):
        r = int(pm.reduced_of[own[0]])
    r = cell.comm.allreduce(r, op=MPI.MAX)
    lo, hi = pm.reduced_range
    d = cell.dim
    pin = d * r + np.arange(d) if lo <= r < hi else np.zeros(0, int)
    near = pm.rigid_modes() if solver == "iterative" else None
    G = rs.voigt_energy(strains) if energy else None     # u_Ei^T K u_Ej = V <C>_ij
    rhs = [rs.rhs(E)[0] for E in strains]
    rs.release_local()                                   # the local blocks are not needed any more
    S = _Solver(A, pin, solver, near, rtol, "rvehom_per_", _smooths(cell), copy=False, amat=rs.B)
    u_aff = dolfinx.fem.Function(cell.V)     # the affine part u_E of each case (added to the fluctuation)
    t_asm = time.perf_counter() - t0
    t1 = time.perf_counter()
    S.setup()
    t_solve = t_setup = time.perf_counter() - t1
    C = np.zeros((len(cell.voigt), len(strains)))
    res, eps_err, fields, eps_avg, W, B = [], 0.0, [], [], [], []
    for j, E in enumerate(strains):
        ta = time.perf_counter()
        cell.affine(E, u_aff)
        b = rhs[j]
        t_asm += time.perf_counter() - ta
        ts = time.perf_counter()
        w, rr = S.solve_energy(b, energy_tol, G[j, j]) if energy else S.solve(b, None)
        t_solve += time.perf_counter() - ts
        pm.expand(w, cell.u)
        cell.u.x.array[:] += u_aff.x.array
        ints = cell.integrals()
        s, e = cell.averages(ints)
        C[:, j] = s
        e_imp = cell.voigt_of(E, 2.0)
        eps_err = max(eps_err, float(np.abs(e - e_imp).max()))
        eps_avg.append(e)
        res.append(rr)
        _keep(cell, keep_fields, fields, ints)
        if energy:
            W.append(w)
            B.append(b)
    extra = {}
    if energy:
        C_stress = C
        C = energy_C(A, W, B, G) / cell.volume
        extra = {"stop": "energy", "energy_tol": energy_tol, "energy_estimates": S.energy_estimates,
                 "block_products": rs.B is not None,
                 "C_stress_average_vs_energy_rel": float(np.abs(C_stress - C).max() / np.abs(C).max())}
    S.destroy()
    rs.destroy()
    stages = {k: cell.comm.allreduce(v, op=MPI.MAX) for k, v in rs.times.items()}
    checks = {"max_avg_strain_error": eps_err, "periodic_max_mismatch_m": pm.max_mismatch,
              "iterations": S.its, "setup_s": cell.comm.allreduce(t_setup, op=MPI.MAX), "n_reduced_nodes": pm.n_reduced_global,
              "reduced_assembly_s": stages,
              "n_offrank_pairs": pm.n_offrank_pairs_global,
              "avg_strain": [e.tolist() for e in eps_avg], **extra}
    return C, res, checks, t_asm, t_solve, d * pm.n_reduced_global, fields


def energy_C(A: PETSc.Mat, W: list, B: list, G: np.ndarray) -> np.ndarray:
    """The energy form a(u_i, u_j) of u_j = u_Ej + P w_j: G_ij - w_i.b_j - b_i.w_j + w_i^T A w_j
    (G_ij = u_Ei^T K u_Ej, b_j = -P^T K u_Ej), J per unit strains; symmetric by construction."""
    n = len(W)
    AW = []
    for w in W:
        v = w.duplicate()
        A.mult(w, v)
        AW.append(v)
    M = np.array(G, float)
    for i in range(n):
        for j in range(n):
            M[i, j] += -W[i].dot(B[j]) - B[i].dot(W[j]) + W[i].dot(AW[j])
    return 0.5 * (M + M.T)


def _smooths(cell) -> int | None:
    """GAMG smoothing steps for the cell's dimension (None: PETSc's default)."""
    return GAMG_SMOOTHS_3D if cell.dim == 3 else None


def _solve_full(cell, K, rows, solver, rtol, prefix):
    """Set up a constrained full-space solver and time its setup."""
    near = _rigid_modes_full(cell.V, cell.x0) if solver == "iterative" else None
    S = _Solver(K, rows, solver, near, rtol, prefix, _smooths(cell))
    t1 = time.perf_counter()
    S.setup()
    return S, time.perf_counter() - t1


def _run_kinematic(cell: _Cell, K, solver, rtol, keep_fields):
    """Affine displacement on the whole boundary; unit strains -> C columns."""
    bnd = cell.boundary
    rows = np.sort(np.concatenate([cell.rows(bnd, k) for k in range(cell.dim)]))
    S, t_solve = _solve_full(cell, K, rows, solver, rtol, "rvehom_kin_")
    u_aff = dolfinx.fem.Function(cell.V)
    zero = K.createVecLeft()
    zero.set(0.0)
    n = len(cell.voigt)
    C, res, fields, t_asm = np.zeros((n, n)), [], [], 0.0
    for j, E in enumerate(unit_tensors(cell.dim, 0.5)):
        cell.affine(E, u_aff)
        ts = time.perf_counter()
        u, rr = S.solve(zero, u_aff.x.petsc_vec)
        t_solve += time.perf_counter() - ts
        cell.u.x.petsc_vec.array[:] = u.getArray()
        cell.u.x.scatter_forward()
        ints = cell.integrals()
        C[:, j], _ = cell.averages(ints)
        res.append(rr)
        _keep(cell, keep_fields, fields, ints)
    S.destroy()
    return C, res, {"iterations": S.its}, t_asm, t_solve, cell.ndofs, fields


def _traction_supports(cell: _Cell) -> list[int]:
    """Owned global rows of the minimal supports: corner x0 fixed; 2D the next corner along x
    in y; 3D that corner in y and z, and the next corner along y in z (six rigid motions)."""
    d, x0, L = cell.dim, cell.x0, cell.L
    e = np.eye(d)
    spec = [(x0, range(d)), (x0 + L[0] * e[0], range(1, d))] + ([(x0 + L[1] * e[1], [2])] if d == 3 else [])
    lo, hi = cell.start, cell.start + cell.n_owned
    rows = []
    for point, comps in spec:
        g = _find_node(cell, point)
        if g < 0:
            raise MeshCheckError(getattr(cell.rve, "path", None) or "<mesh>",
                                 f"no node at the cell corner {np.round(point, 12).tolist()} m")
        rows += [d * g + c for c in comps] if lo <= g < hi else []
    return rows


def _run_traction(cell: _Cell, K, solver, rtol, keep_fields):
    """Uniform traction Sigma n for unit stresses; C = inverse of the averaged-strain compliance."""
    t0 = time.perf_counter()
    rows = _traction_supports(cell)
    d = cell.dim
    Sig = dolfinx.fem.Constant(cell.mesh, np.zeros((d, d)))
    v = ufl.TestFunction(cell.V)
    n = ufl.FacetNormal(cell.mesh)
    L = dolfinx.fem.form(ufl.inner(ufl.dot(Sig, n), v) * ufl.ds)
    t_asm = time.perf_counter() - t0
    S, t_solve = _solve_full(cell, K, np.array(sorted(rows), dtype=np.int64), solver, rtol, "rvehom_tra_")
    nv = len(cell.voigt)
    Scomp, res, fields, sig_err = np.zeros((nv, nv)), [], [], 0.0
    for j, T in enumerate(unit_tensors(d, 1.0)):
        ta = time.perf_counter()
        Sig.value[:] = T
        f = dolfinx.fem.petsc.assemble_vector(L)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        t_asm += time.perf_counter() - ta
        ts = time.perf_counter()
        u, rr = S.solve(f, None)
        t_solve += time.perf_counter() - ts
        cell.u.x.petsc_vec.array[:] = u.getArray()
        cell.u.x.scatter_forward()
        ints = cell.integrals()
        s, e = cell.averages(ints)
        Scomp[:, j] = e
        sig_err = max(sig_err, float(np.abs(s - cell.voigt_of(T, 1.0)).max()))
        res.append(rr)
        f.destroy()
        _keep(cell, keep_fields, fields, ints)
    S.destroy()
    C = np.linalg.inv(Scomp)
    return C, res, {"iterations": S.its, "max_avg_stress_error_Pa_per_Pa": sig_err}, t_asm, t_solve, \
        cell.ndofs, fields


def _run_simplified(cell: _Cell, K, solver, rtol, keep_fields):
    """Paper sec 2.4: restrained sides, prescribed u on the released side; C from reactions."""
    d, L = cell.dim, cell.L
    rows = np.sort(np.concatenate([cell.rows(cell.low[k] | cell.high[k], k) for k in range(d)]))
    S, t_solve = _solve_full(cell, K, rows, solver, rtol, "rvehom_sim_")
    zero = K.createVecLeft()
    zero.set(0.0)
    react = K.createVecLeft()
    n = len(cell.voigt)
    C, res, fields, t_asm = np.full((n, n), np.nan), [], [], 0.0
    face = [float(np.prod(np.delete(L, k))) for k in range(d)]   # side areas (2D: lengths), m^(d-1)
    reactions = []
    for j in range(d):
        g = K.createVecLeft()
        g.set(0.0)
        ga = g.getArray()
        # unit strain: the released side moves by length * 1 in its normal direction
        ga[cell.rows(cell.high[j], j) - d * cell.start] = L[j] * 1.0
        g.setArray(ga)
        ts = time.perf_counter()
        u, rr = S.solve(zero, g)
        t_solve += time.perf_counter() - ts
        K.mult(u, react)
        r = cell.owned_vec_array(react)
        # normal force on each high side: N/m (2D) or N (3D)
        R = [cell.comm.allreduce(float(r[cell.high[k], k].sum())) for k in range(d)]
        for k in range(d):
            C[k, j] = R[k] / face[k]                                  # sigma_kk for eps_jj = 1
        reactions.append({f"R{k + 1}_{'N_per_m' if d == 2 else 'N'}": R[k] for k in range(d)})
        cell.u.x.petsc_vec.array[:] = u.getArray()
        cell.u.x.scatter_forward()
        res.append(rr)
        _keep(cell, keep_fields, fields)
    S.destroy()
    return C, res, {"iterations": S.its, "reactions": reactions}, t_asm, t_solve, cell.ndofs, fields
