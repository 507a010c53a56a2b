"""Central-difference lumped-mass RVE under a macro-strain path (eq 27), state-update law cells.

A step is a few sparse mat-vecs and vectorised numpy (operators.py for the layout):

    eps = E(t) + Se u_r                  (strain operator, 1/area folded in)
    sig, state = law.update(eps, state)  (rvehom.laws, in place, fast elastic path)
    f_r = ST sig (+ contributors)        (force operator; ghost sums by PETSc)
    v  -= dt f_r / m_r                   (optionally mass-proportional damping of the fluctuation)
    u_r += dt v

The integrator owns the law state, the nodal state and the energy ledger (ledger.py); the
stable step comes from stable.py; a Remesh from a callback rebuilds the operators and moves the
state (transfer.py). Energies are J/m (per unit thickness).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from scipy.sparse._sparsetools import csr_matvec as _csr_matvec   # private, stable since scipy 0.7

from .. import fused, laws
from ..averaging import find_peak
from ..errors import InputError, SimulationError, check_range
from ..loading import StrainPath, check_bc
from ..progress import ProgressLine
from . import stable
from .contrib import ForceContributor, StepCallback
from .ledger import ENERGY_KEYS, EnergyLedger, balance, check_row, dot
from .operators import ReducedOperators, voigt_names
from .transfer import Remesh, gather_global, take_global


@dataclass
class ExplicitOptions:
    """Options of the explicit pass (SI units)."""

    bc: str = "periodic"            # "periodic" or "simplified"
    dt: float | None = None         # requested step (s); None: dt_factor * dt_crit
    dt_factor: float = 0.9          # safety factor on dt_crit
    dt_factor_damaged: float | None = 0.35  # once cells are damaged dt <= this x the cells' own dt_crit
                                            # (and <= dt_factor x dt_crit; None: keep dt_factor), see
                                            # docs/explicit.md "Critical step", "Energy over the whole run"
    damping: float = 0.0            # mass-proportional damping alpha (1/s) on the fluctuation
    law: str = "linear"             # softening law: linear | exponential
    snap_margin: float = 0.05       # snap-back strength reduction margin (rvehom.laws)
    power_iterations: int = 100     # for dt_crit (at most, after a remesh: see power_rtol)
    power_rtol: float = 1e-4        # after a remesh, warm-started from the carried eigenvector: stop on
                                    # this relative change of the Rayleigh quotient (>= 20 iterations;
                                    # 0: a cold start and all the iterations, as at the start)
    check_every: int = 20           # steps between NaN checks
    blowup_tol: float = 0.25        # energy created / external work that stops the run
    kernel: str = "auto"            # step kernel: auto (compiled if available) | numpy | compiled (rvehom.fused)
    assembly: str = "scatter"       # compiled force sums: scatter | deterministic (rank-count independent, slower)

    def __post_init__(self):
        check_bc(self.bc)
        if self.bc not in ("periodic", "simplified"):
            raise InputError("bc", self.bc, "'periodic' or 'simplified' for the explicit pass",
                             "kinematic and traction bounds are elastic-only")
        check_range("dt_factor", self.dt_factor, 0.0, 1.0, lo_open=True)
        if self.dt_factor_damaged is not None:
            check_range("dt_factor_damaged", self.dt_factor_damaged, 0.0, 1.0, lo_open=True)
        check_range("damping", self.damping, 0.0, None)
        check_range("power_rtol", self.power_rtol, 0.0, 0.1)
        if self.dt is not None:
            check_range("dt", self.dt, 0.0, None, lo_open=True)
        if self.law not in laws.LAWS:
            raise InputError("law", self.law, f"one of {laws.LAWS}")
        if self.kernel not in ("auto", *fused.KERNELS):
            raise InputError("kernel", self.kernel, f"one of {('auto', *fused.KERNELS)}")
        if self.assembly not in fused.ASSEMBLIES:
            raise InputError("assembly", self.assembly, f"one of {fused.ASSEMBLIES}")

    def to_dict(self) -> dict:
        """Plain dict for result files."""
        return dict(self.__dict__)


@dataclass
class History:
    """Output rows of a run (dicts with the CSV columns), peak and timings."""

    rows: list = field(default_factory=list)
    peak: dict | None = None
    timings: dict = field(default_factory=dict)


class ExplicitRVE:
    """Central-difference lumped-mass RVE under a macro-strain path, with state-update law cells."""

    def __init__(self, rve, materials, path: StrainPath, options: ExplicitOptions | None = None):
        self.options = opt = options or ExplicitOptions()
        self.path = path
        if opt.bc == "simplified" and path.shear != 0:
            raise InputError("shear", path.shear, "0 with bc='simplified'", "the restrained sides carry no shear")
        self.materials = materials.by_tag() if hasattr(materials, "by_tag") else dict(materials)
        self.Edot = np.asarray(path.strain_rate, dtype=float)
        self._callbacks: list[tuple[StepCallback, int]] = []
        self._forces: list[ForceContributor] = []
        self._row_fields: list = []
        self.rows: list = []         # output rows so far (kept across run() calls, checkpoints)
        self.t = 0.0
        self.nstep = 0
        self.energies = {k: 0.0 for k in ENERGY_KEYS}
        self.ledger = EnergyLedger()
        self._damaged_seen = False   # cells damaged at an output row: dt_factor_damaged applies
        self._timings = {"setup_s": 0.0, "steps_s": 0.0, "output_s": 0.0, "rebuilds": 0}
        t0 = time.perf_counter()
        self._build(rve)
        if len(self.Edot) != self.ops.nv:
            raise InputError("strain path", f"{len(self.Edot)} Voigt components",
                             f"{self.ops.nv} for a {self.ops.dim}D cell (StrainPath(..., dim={self.ops.dim}))")
        # the compiled kernel is 2D and needs the periodic reduced space; the numpy path does every kind
        self.kernel = fused.select_kernel(opt.kernel) if opt.bc == "periodic" and self.ops.dim == 2 else "numpy"
        self._fused: fused.FusedStep | None = None
        self._setup_g3()
        make_law = laws.from_materials if self.ops.dim == 2 else laws.from_materials_3d
        field = {}
        if self.ops.dim == 2 and laws.scatter.scatter_phases(self.materials):   # per-tile f_t (laws.scatter)
            geo = self.mesh.geometry
            xy = geo.x[np.asarray(geo.dofmaps[0])[self.cells], :2]
            ft, self.strength_field = laws.local_strength(self.materials, self.cell_tag, xy, self.lengths,
                                                          self.x0, self.comm)
            field = {"f_t": ft}
        else:
            self.strength_field = None
        self.law = make_law(self.materials, self.cell_tag, self.cell_area, law=opt.law,
                            snap_margin=opt.snap_margin, warn=self.comm.rank == 0, **field)
        self.state = self.law.initial_state()
        self.u_r[:] = 0.0                                  # fluctuation at rest, uniform motion dE/dt x
        self.v_r = np.zeros(self.n_own)
        self._v_prev = np.zeros(self.n_own)
        self._dt_prev = None
        self.dt = self._initial_dt()
        self._timings["setup_s"] = time.perf_counter() - t0

    # ------------------------------------------------------------------ assembly
    def _setup_g3(self) -> None:
        """3D cells: the strain, elastic-stress and force passes compiled per tetrahedron
        (rvehom.gather3d; the numpy law only on the cells its screen selects and the damaged ones)
        unless the numpy kernel is asked for or they cannot run on every rank."""
        self._g3 = None
        kernel = self.options.kernel
        self._g3_reason = "numpy requested" if kernel == "numpy" else ""
        if self.ops.dim == 3 and kernel != "numpy" and fused.select_kernel(kernel) == "compiled":
            from ..gather3d import Gather3D
            g3, why = Gather3D.build(self.ops)
            every = self.comm.allreduce(g3 is not None, op=MPI.LAND)
            self._g3, self._g3_reason = (g3, "") if every else (None, why or "another rank has no compiled passes")

    def _build(self, rve, periodic_factory=None) -> None:
        """Operators, cell arrays and the affine-motion terms on rve."""
        ops = ReducedOperators(rve, self.materials, self.options.bc, periodic_factory)
        self.ops = ops
        self.rve, self.mesh, self.comm = rve, ops.mesh, ops.comm
        self.V, self.pm = ops.V, ops.pm
        self.cells, self.nc, self.cell_global = ops.cells, ops.nc, ops.cell_global
        self.cell_tag, self.cell_area, self.volume = ops.cell_tag, ops.cell_area, ops.volume
        self.n_own, self.n_red_global = ops.n_own, ops.n_red_global
        self.x0, self.lengths = ops.x0, ops.lengths
        self._par = self.comm.size > 1
        self.dim = ops.dim
        self._aff_rate = ops.affine(self.Edot)            # (n_nodes_local, dim), m/s
        self.w, self.KE_aff = ops.affine_momentum(self.Edot)
        self.eps = np.zeros((ops.nv, self.nc))
        self.sig = np.zeros((ops.nv, self.nc))
        self._acc = None
        self._nbuf = np.empty(self.n_own)

    @property
    def u_r(self) -> np.ndarray:
        """Reduced fluctuation displacement (owned entries, then ghosts), m."""
        return self.ops.vec.u

    def _rho_rows(self) -> np.ndarray:
        """Density per cell row, kg/m^3."""
        rho = np.zeros(self.nc)
        for tag, m in self.materials.items():
            rho[self.cell_tag == tag] = m.rho
        return rho

    # ------------------------------------------------------------------ time step
    def _stable(self) -> stable.StableStep:
        """Critical steps with the undamaged law and the contributors: those with a linear
        stiffness (`linear_stiffness(model)` -> (key, fn) or None) inside the power iteration,
        the others by their omega^2 bound (added: a looser bound)."""
        extra = bound = 0.0
        coupled = []
        for c in self._forces:
            w2 = float(c.omega2_bound(self))
            bound += w2
            lin = c.linear_stiffness(self) if hasattr(c, "linear_stiffness") else None
            if lin is None:
                extra += w2
            else:
                coupled.append(lin)
        C, rho = self.law.stiffness(), self._rho_rows()
        iters = self.options.power_iterations
        ckey = tuple(k for k, _ in coupled)
        got = getattr(self, "_stable_cache", None)
        if (got is not None and got[0][0] is self.ops and got[0][3] == iters and np.array_equal(got[0][1], C)
                and np.array_equal(got[0][2], rho) and len(got[0][4]) == len(ckey)
                and all(a is b for a, b in zip(got[0][4], ckey))):   # same K, M and coupled stiffness
            g = got[1]                                                  # only the bounds changed
            return stable.StableStep(g.lambda_K, g.lambda_elem, float(extra), float(bound), g.iterations, g.vector,
                                     g.lambda_bulk)
        carry, self._carry = getattr(self, "_carry", None), None      # from a remesh (rebuild)
        warm = carry["vec"] if carry is not None else None
        if coupled and warm is not None and self.options.power_rtol > 0:
            # after a remesh with coupled contributors: one iteration, the coupled one (stability);
            # the cells' own eigenvalue (for dt_factor_damaged, an accuracy factor) is the previous
            # one, a lower bound (a remesh only adds modes: +0.3 % on the test scene), and the
            # carried vector is kept for the next remesh
            lb, it, xb = carry["lam_bulk"], 0, warm
        else:
            lb, it, xb = self._power(None, warm, carry["lam_bulk"] if carry is not None else 0.0)
        lam = lb
        if coupled:                      # from the bulk eigenvector (+ the cold start) after a remesh
            lam, itc, _ = self._power(self._couple([fn for _, fn in coupled]), xb if carry is not None else None,
                                      carry["lam"] if carry is not None else 0.0)
            it += itc
        le = carry["elem"] if carry is not None else stable.element_bound(self.ops, C, rho)
        s = stable.StableStep(lam, le, float(extra), float(bound), it, xb, lb)
        self._stable_cache = ((self.ops, C, rho, iters, ckey), s)
        return s

    def _power(self, couple, warm, floor: float):
        """(lambda, iterations, M-normalised last iterate) of M_r^-1 (K_r + couple): cold (the
        deterministic start, all power_iterations), or, with warm (a remesh's carried vector) and
        power_rtol > 0, from warm plus the cold start (every mode in it, the crack faces' new ones
        too) stopped on power_rtol after >= 20 iterations, and never below floor: a remesh only
        duplicates nodes and adds pairs, so the old space embeds in the new one (duplicates equal,
        masses summing to the parent's) and the old estimate is a Rayleigh quotient of the new
        operator too, a lower bound of its largest eigenvalue."""
        ops, iters = self.ops, self.options.power_iterations
        if warm is None or not self.options.power_rtol > 0:
            return stable.power_lambda(ops, self.law.effective, iters, couple, full=True)
        cold = stable._start_vector(ops)
        nw = math.sqrt(self.comm.allreduce(float(np.dot(warm * ops.m_r, warm))))
        nc = math.sqrt(self.comm.allreduce(float(np.dot(cold * ops.m_r, cold))))
        x0 = warm / nw + cold / nc if nw > 0 else cold
        lam, it, x = stable.power_lambda(ops, self.law.effective, iters, couple, x0, self.options.power_rtol,
                                         full=True, min_iter=20)
        return max(lam, floor), it, x

    def _couple(self, fns):
        """K_c x on owned reduced dofs for the contributors' linear stiffnesses fns (each
        fn(x (k, 2) at its nodes) -> forces (k, 2), N/m), through the nodal access (collective)."""
        acc, vec, n_own = self._acc, self.ops.vec, self.n_own

        def couple(x):
            vec.x[:n_own] = x
            vec.forward("x")
            xc = vec.x[acc.idx] * acc.mask
            fc = np.zeros_like(xc)
            for fn, sl in zip(fns, acc.parts):
                if sl.stop > sl.start:
                    fc[sl] += np.asarray(fn(xc[sl]), float).reshape(-1, 2)
            fc *= acc.mask
            vec.x[:] = 0.0
            np.add.at(vec.x, acc.idx, fc)
            vec.reverse_add("x")
            return vec.x[:n_own].copy()
        return couple

    def _initial_dt(self) -> float:
        """dt_crit from the operator; dt from the options (a dt above dt_crit is refused)."""
        self._set_stable(self._stable())
        opt = self.options
        if opt.dt is None:
            return opt.dt_factor * self.dt_crit
        if opt.dt > self.dt_crit:
            raise InputError("dt", opt.dt, f"<= dt_crit = {self.dt_crit:.6g} s",
                             f"the stable central-difference step of this mesh; dt_factor*dt_crit = "
                             f"{opt.dt_factor * self.dt_crit:.6g} s is used when dt is not given")
        return float(opt.dt)

    def _set_stable(self, s: stable.StableStep) -> None:
        self.lambda_K, self.lambda_elem, self.lambda_bulk = s.lambda_K, s.lambda_elem, s.lambda_bulk
        self.dt_crit, self.dt_crit_element, self.dt_crit_bulk = s.dt_crit, s.dt_crit_element, s.dt_crit_bulk

    def _dt_target(self) -> float:
        """The step dt is lowered to: dt_factor x dt_crit (stability, the contributors' stiffness
        in it) and, once cells are damaged, at most dt_factor_damaged x the cells' own dt_crit
        (dt_crit_bulk: the accuracy of the softening cells, their own highest frequency; the
        contact springs do not change it). Without contributors: dt_factor_in_force x dt_crit."""
        o = self.options
        tgt = o.dt_factor * self.dt_crit
        if self._damaged_seen and o.dt_factor_damaged is not None:
            tgt = min(tgt, o.dt_factor_damaged * self.dt_crit_bulk)
        return tgt

    @property
    def dt_factor(self) -> float:
        """The safety factor in force: dt_factor, or dt_factor_damaged once cells are damaged."""
        o = self.options
        if self._damaged_seen and o.dt_factor_damaged is not None:
            return min(o.dt_factor, o.dt_factor_damaged)
        return o.dt_factor

    def update_dt(self) -> None:
        """Recompute dt_crit (new mesh or contact stiffness); lower dt if it is now too large."""
        self._set_stable(self._stable())
        self.dt = min(self.dt, self._dt_target())

    # ------------------------------------------------------------------ fields
    def macro_strain(self, t=None) -> np.ndarray:
        """E(t), Voigt (3,)."""
        return self.Edot * (self.t if t is None else t)

    def full_displacement(self) -> np.ndarray:
        """Total displacement E(t)(x - x0) + u~ at local nodes (owned+ghost), m, at time self.t."""
        return self.ops.affine(self.macro_strain()) + self.ops.full_from_red(self.u_r)

    def _velocity_ext(self, v: np.ndarray) -> np.ndarray:
        """Extended (owned + ghost) reduced array of the owned velocity v."""
        vec = self.ops.vec
        vec.v[: self.n_own] = v
        vec.forward("v")
        return vec.v

    def full_velocity(self) -> np.ndarray:
        """Total velocity at local nodes (half-step value of the fluctuation), m/s."""
        return self._aff_rate + self.ops.full_from_red(self._velocity_ext(self.v_r))

    def nodal_mass(self) -> np.ndarray:
        """Lumped nodal mass at local nodes (owned+ghost), kg per m thickness."""
        return self.ops.nodal_mass()

    def failed_cells(self, residual: float = 1e-3) -> np.ndarray:
        """Mask per cell row: tensile strength exhausted, f(kappa) <= residual * f_t (only the
        damaged cells can be: residual < 1)."""
        if residual < 1.0:
            if self.kernel == "compiled" and self._fused is not None and self._fused.valid_for(self):
                return self._fused.failed(self, residual)
            return self.law.failed(self.state, residual, self.state.damaged)
        return self.law.failed(self.state, residual)

    def crack_angles(self) -> np.ndarray:
        """Current crack normal angle per cell row (rad, from x), NaN on undamaged cells."""
        return self.law.crack_angles(self.eps.T, self.state)

    def damage_field(self) -> np.ndarray:
        """Tensile damage omega per cell row."""
        return self.state.omega

    def set_cell_strength(self, f_t: np.ndarray, warn: bool = True) -> None:
        """Replace the nominal tensile strength per cell row (Pa) before the run (e.g. a weak band)."""
        if self.nstep:
            raise InputError("set_cell_strength", f"step {self.nstep}", "a model that has not stepped yet")
        self.law = self.law.with_strength(f_t, warn=warn)
        self.state = self.law.initial_state()

    # ------------------------------------------------------------------ hooks
    def add_callback(self, fn: StepCallback, every: int = 1) -> None:
        """Call fn(model) after every `every` steps; a returned Remesh rebuilds the model."""
        self._callbacks.append((fn, max(1, int(every))))

    def add_row_field(self, name: str, fn) -> None:
        """Add a column `name` = fn(model) to every output row (e.g. opened_facets)."""
        self._row_fields.append((name, fn))

    def add_force(self, contrib: ForceContributor) -> None:
        """Register an extra-force contributor (penalty contact, 2D); dt_crit is recomputed."""
        if self.dim != 2:
            raise InputError("force contributor", type(contrib).__name__, "a 2D cell", "contact is 2D only")
        if not isinstance(contrib, ForceContributor):
            raise InputError("force contributor", type(contrib).__name__,
                             "an object with nodes, force_at, omega2_bound, needs_dt_update")
        self._forces.append(contrib)
        self._setup_access()
        self.update_dt()

    def _setup_access(self) -> None:
        """Nodal access for the contributors (collective): see ReducedOperators.node_access."""
        if not self._forces:
            self._acc = None
            return
        acc = self.ops.node_access([c.nodes(self) for c in self._forces], self.Edot)
        self.ops.vec.forward("u")
        acc.uc = self.u_r[acc.idx] * acc.mask
        acc.vc = self._velocity_ext(self.v_r)[acc.idx] * acc.mask
        self._acc = acc
        self._nbuf = np.empty(self.n_own)

    # ------------------------------------------------------------------ stepping
    def _internal(self) -> float:
        """Strains, stresses and reduced internal (+extra) forces at the current u_r, t; returns
        this rank's macro power V <sig>.dE/dt (+ the contributors' affine power), W/m."""
        vec = self.ops.vec
        e = self.eps
        E = self.macro_strain()
        g3 = self._g3
        if g3 is not None:          # 3D: compiled strain, elastic-stress and force passes (rvehom.gather3d)
            g3.strain(vec.u, E, e)
            t = self.law.tensile
            cand = g3.stress(e, t.lam, t.mu, self.state.thr_lo, self.sig)   # the law's screen, compiled
            _, self.state = self.law.update_candidates(self.sig.T, cand, self.state, inplace=True)
            vec.f.fill(0.0)
            g3.force(self.sig, vec.f)
        else:
            for k in range(self.ops.nv):
                e[k].fill(E[k])
            _matvec_add(self.ops.Se, vec.u, e.ravel())     # eps = E(t) + B_r u / measure
            _, self.state = self.law.update(e.T, self.state, out=self.sig.T, inplace=True)
            vec.f.fill(0.0)
            _matvec_add(self.ops.ST, self.sig.ravel(), vec.f)  # f = B_r^T sig
        Ed, P = self.Edot, 0.0
        for k in range(self.ops.nv):                         # sum of measure x stress . dE/dt (no BLAS)
            if Ed[k] != 0.0:
                P += float(Ed[k] * np.einsum("i,i->", self.sig[k], self.cell_area))
        if self._acc is not None and self._acc.n:
            P += self._contributor_forces(E)
        vec.reverse_add("f")
        return P

    def _contributor_forces(self, E) -> float:
        """Add the contributors' forces at t_n (macro strain E) into the force vector; returns
        their affine power (W/m, this rank)."""
        acc = self._acc
        X = acc.X
        u = np.empty_like(X)
        u[:, 0] = E[0] * X[:, 0] + 0.5 * E[2] * X[:, 1]
        u[:, 1] = 0.5 * E[2] * X[:, 0] + E[1] * X[:, 1]
        u += acc.uc
        v = acc.vc + acc.aff_rate
        fint = np.zeros_like(X)
        for c, sl in zip(self._forces, acc.parts):
            fint[sl] -= np.asarray(c.force_at(self, u[sl], v[sl]), float).reshape(-1, 2)
        fint *= acc.mask
        np.add.at(self.ops.vec.f, acc.idx, fint)
        acc.f_int = fint
        return dot(fint, acc.aff_rate)

    def _contributor_work(self, dt: float, dtm: float) -> None:
        """After the displacement update: the contributors' nodes' fluctuation velocity v_{n+1/2}
        from the (ghost-updated) displacements, and the work of f_n on the midpoint velocity."""
        acc = self._acc
        uc = self.ops.vec.u[acc.idx]
        uc *= acc.mask
        vplus = (uc - acc.uc) / dt
        self.ledger.contact += dtm * dot(acc.f_int, 0.5 * (acc.vc + vplus) + acc.aff_rate)
        acc.uc, acc.vc = uc, vplus

    def step(self, n: int = 1, watch=None) -> None:
        """Advance n central-difference steps (compiled kernel or numpy path, see self.kernel).
        watch (compiled kernel): (every, residual, skip per cell row): stop early after
        the first step that makes nstep a multiple of every where a damaged cell not skipped has
        failed (self.watch_hit tells); see run()."""
        self.watch_hit = False
        if self.kernel == "compiled":
            self._step_compiled(int(n), watch)
            return
        alpha = self.options.damping
        t0 = time.perf_counter()
        n_own = self.n_own
        vec = self.ops.vec
        inv_m, m_r = self.ops.inv_m, self.ops.m_r
        for _ in range(int(n)):
            dt = self.dt
            dtm = dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
            Pn = self._internal()           # this rank's part of V <sig>.dE/dt (+ extra forces)
            self.ledger.add_power(Pn, self._dt_prev if self.nstep > 0 else None)
            a = self._nbuf
            np.multiply(vec.f[:n_own], inv_m, out=a)       # -acceleration f_r / m_r
            vm, vp = self.v_r, self._v_prev
            if alpha:
                c = 0.5 * alpha * dtm
                np.multiply(vm, (1.0 - c) / (1.0 + c), out=vp)
                vp -= a * (dtm / (1.0 + c))
                vavg = 0.5 * (vm + vp)
                self.ledger.damping += alpha * dtm * dot(vavg * m_r, vavg)
            else:
                a *= dtm
                np.subtract(vm, a, out=vp)
            self._v_prev, self.v_r = vm, vp
            np.multiply(vp, dt, out=a)
            vec.u[:n_own] += a
            vec.forward("u")
            if self._acc is not None and self._acc.n:
                self._contributor_work(dt, dtm)
            self._dt_prev = dt
            self.t += dt
            self.nstep += 1
            if self.nstep % self.options.check_every == 0:
                self._check_finite()
        self._timings["steps_s"] += time.perf_counter() - t0

    def _step_compiled(self, n: int, watch=None) -> None:
        """n steps with the compiled fused kernel (rvehom.fused), in chunks up to the NaN checks."""
        t0 = time.perf_counter()
        if self._fused is None or not self._fused.valid_for(self):
            self._fused = fused.FusedStep(self, self.options.assembly)    # collective
        if self.options.dt is None and self.options.assembly == "deterministic":
            # the power-iteration dt_crit agrees between rank counts to ~1e-15 only: a dt rounded
            # to 36 mantissa bits is the same on any rank count (a bit-identical run needs it)
            self.dt = fused.round_dt(self.dt)
        # contributors registered (on every rank, even where they hold no node: the ghost scatter is collective)
        pairs = self._pair_run()
        hooks = (self._contributor_forces, self._contributor_work) if self._acc is not None and pairs is None \
            else None
        every = self.options.check_every
        while n > 0:
            k = min(n, every - self.nstep % every)
            n0 = self.nstep
            self.v_r, self._v_prev, self._dt_prev = self._fused.advance(self, k, self.v_r, self._v_prev,
                                                                        self._dt_prev, hooks, pairs, watch)
            n -= self.nstep - n0
            if self.nstep % every == 0:
                self._check_finite()
            if self._fused.hit:
                self.watch_hit = True
                break
        self._fused.sync(self)                  # the law state and cell fields, for rows and callbacks
        self._timings["steps_s"] += time.perf_counter() - t0

    def _pair_run(self) -> fused.PairRun | None:
        """The one contributor's pair contact on the compiled kernels (`compiled_pairs(model)` ->
        (ok, pair contact or None on a rank that computes none)); None: the numpy contributor
        path (no contributor, several, or one without a compiled form)."""
        acc = self._acc
        if acc is None or len(self._forces) != 1 or not hasattr(self._forces[0], "compiled_pairs"):
            return None
        ok, pc = self._forces[0].compiled_pairs(self)
        if not ok or not fused.pairs_available():
            return None
        key = getattr(self, "_pair_key", None)
        if key is None or key[0] is not acc or key[1] is not pc:         # new access or contact (rebuild)
            self._pair_key, self._pairs = (acc, pc), fused.PairRun(acc, pc)
        return self._pairs

    def _check_finite(self) -> None:
        """Stop on a non-finite displacement (collective)."""
        u = self.u_r[: self.n_own]
        s = dot(u, u)
        s = self.comm.allreduce(s) if self._par else s
        if not math.isfinite(s):
            raise SimulationError(
                f"blow-up at step {self.nstep}, t = {self.t:.6g} s: the displacement is not finite "
                f"(dt = {self.dt:.4g} s, dt_crit = {self.dt_crit:.4g} s); history written so far is kept")

    # ------------------------------------------------------------------ outputs
    def energy(self) -> dict:
        """Energies (J/m) at the time of the last computed stress (t_n), and their balance errors."""
        vn = 0.5 * (self.v_r + self._v_prev) if self.nstep else self.v_r
        A = self.cell_area
        eps_T = self.eps.T
        e = balance(self.comm, self.KE_aff, dot(self.w, vn), 0.5 * dot(vn * self.ops.m_r, vn),
                    dot(A, self.law.energy_density(eps_T, self.state)),
                    dot(A, self.law.dissipation_density(self.state)),
                    self.law.damaged_count(self.state), self.ledger)
        self.energies.update({k: e[k] for k in ENERGY_KEYS})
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
        nv = self.ops.nv
        out = {}
        for k, name in enumerate(voigt_names(self.dim)):          # tensor shears in the rows
            f = 1.0 if k < self.dim else 0.5
            out[f"eps{name}"] = f * float(E[k])
            out[f"sig{name}"] = g[nv + k]
            out[f"eps{name}_volume"] = f * g[k]
        if self.options.bc == "simplified":
            r = self.ops.reaction_stress(self.sig)
            out["sig11_volume"], out["sig22_volume"] = out["sig11"], out["sig22"]
            out["sig11"], out["sig22"] = r
        return out

    def row(self) -> dict:
        """One output row: t, averages, energies, damaged cells (CSV columns + energy errors)."""
        r = {"t": self.t - (self._dt_prev or 0.0)}     # stress/energy state is that of t_n
        r.update(self.averages())
        e = self.energy()
        r.update({k: e[k] for k in ENERGY_KEYS})
        for k in ("damaged_cells", "energy_error", "energy_error_work"):
            r[k] = e[k]
        for name, fn in self._row_fields:
            r[name] = fn(self)
        return r

    # ------------------------------------------------------------------ run
    def run(self, t_end: float, writer=None, n_output: int = 200, progress: bool = False,
            stop=None) -> History:
        """Step to t_end, recording n_output rows; stop(model, row) -> True ends early."""
        check_range("t_end", t_end, 0.0, None, lo_open=True)
        hist = History(rows=self.rows)
        # rows at the first step past each multiple of t_end / n_output (from t = 0, so a resumed
        # run writes the same rows); the loop is on time: dt may change on the way (contact
        # stiffness, dt_factor_damaged)
        dt_out = t_end / max(1, int(n_output))
        t_stop = t_end * (1.0 - 1e-12)
        bar = Progress(enabled=progress and self.comm.rank == 0)
        t_first = self.t
        if self.nstep == 0:
            self.step(1)
            self._emit(hist, writer)

        def next_output(t):
            return min((math.floor(t / dt_out * (1 + 1e-12)) + 1) * dt_out, t_end)

        t_out = next_output(self.t)
        stop_now = False
        watch = self._watch()
        while self.t < t_stop and not stop_now:
            k = max(1, int(math.ceil((t_out - self.t) / self.dt * (1 - 1e-12))))
            for fn, ev in self._callbacks:
                if watch is None or fn is not watch[0]:
                    k = min(k, ev - (self.nstep % ev) or ev)
            self.step(k, None if watch is None else watch[1:])
            if self.t >= t_out * (1 - 1e-12) or self.t >= t_stop:
                row = self._emit(hist, writer)
                t_out = next_output(self.t)
                bar.update((self.t - t_first) / max(t_end - t_first, 1e-300), self.nstep, row)
                if stop is not None and stop(self, row):
                    stop_now = True
            for fn, ev in self._callbacks:       # after the row: a remesh does not change it
                if self.nstep % ev == 0:
                    if watch is not None and fn is watch[0] and not self.watch_hit:
                        continue                 # its check ran in the step loop: nothing failed
                    tc = time.perf_counter()
                    res = fn(self)
                    self._timings["callbacks"] = self._timings.get("callbacks", 0) + 1
                    self._timings["callback_s"] = self._timings.get("callback_s", 0.0) + time.perf_counter() - tc
                    if res is not None:
                        self.rebuild(res)
                    if watch is not None and fn is watch[0]:
                        watch = self._watch()     # cells it processed (and the rows of a new mesh)
            if any([c.needs_dt_update(self) for c in self._forces]):   # every contributor asked (collective)
                self.update_dt()
        bar.close()
        hist.peak = find_peak(hist.rows, self.path.direction)
        hist.timings = self.timings()
        return hist

    def _watch(self):
        """(callback, every, residual, skip per cell row) when the one callback's check can run in
        the compiled step loop (`fn.watch(model)` -> (residual, skip) or None: the callback is then
        called only at the multiples of `every` where a damaged cell not skipped has failed, the
        steps where it would open facets; the same steps, the same results), else None."""
        if self.kernel != "compiled" or len(self._callbacks) != 1:
            return None
        fn, ev = self._callbacks[0]
        spec = fn.watch(self) if hasattr(fn, "watch") else None
        return None if spec is None else (fn, ev, float(spec[0]), np.asarray(spec[1], bool))

    def _emit(self, hist: History, writer) -> dict:
        """Write one row (and check it); returns it."""
        t0 = time.perf_counter()
        row = self.row()
        hist.rows.append(row)
        if writer is not None:
            writer.write(row)
        self._timings["output_s"] += time.perf_counter() - t0
        check_row(row, self.nstep, self.options.blowup_tol, self.dt, self.dt_crit)
        if row["damaged_cells"] and not self._damaged_seen:      # the same on every rank (a sum)
            self._damaged_seen = True
            if self.options.dt is None:
                self.dt = min(self.dt, self._dt_target())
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
            "volume_m2": self.volume, "bc": self.options.bc, "damage": self._law_info(),
            "kernel": self.kernel if self._g3 is None else "compiled-3d",
            "assembly": self.options.assembly if self.kernel == "compiled" else "scatter",
        }

    def _law_info(self) -> dict:
        """The law's summary reduced over the ranks."""
        comm = self.comm
        d = self.law.info(self.state)
        d["n_snapback"] = comm.allreduce(d["n_snapback"])
        for k in ("h_max_min_m", "f_t_eff_min_Pa"):
            v = comm.allreduce(math.inf if d[k] is None else d[k], op=MPI.MIN)
            d[k] = v if math.isfinite(v) else None
        d["n_brittle_cells"] = comm.allreduce(d["n_brittle_cells"])
        if comm.allreduce(bool(self.law.has_compressive), op=MPI.LOR):   # same branch on every rank
            d["compressive"] = self._reduce_compressive(d.get("compressive"))
        return d

    def _reduce_compressive(self, c: dict | None) -> dict:
        """The compressive-law summary over all ranks (a rank may hold no brittle cell)."""
        c = c or {}
        comm = self.comm
        out = {k: int(comm.allreduce(int(c.get(k, 0)))) for k in ("n_cells", "n_snapback_c", "n_crushed")}
        for k in ("f_c_eff_min_Pa", "h_max_c_min_m"):
            v = comm.allreduce(c.get(k, math.inf), op=MPI.MIN)
            out[k] = v if math.isfinite(v) else None
        for k in ("f_c_Pa", "phi_deg", "G_c_N_per_m"):
            lo, hi = c.get(k, [math.inf, -math.inf])
            lo, hi = comm.allreduce(lo, op=MPI.MIN), comm.allreduce(hi, op=MPI.MAX)
            out[k] = [lo, hi] if math.isfinite(lo) else None
        out["out_of_plane"] = c.get("out_of_plane", "sigma33 = nu (s11 + s22) of the effective stress")
        return out

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything needed to resume on the same mesh and rank count (numpy arrays)."""
        return {"u_r": self.u_r[: self.n_own].copy(), "v_r": self.v_r.copy(), "v_prev": self._v_prev.copy(),
                "t": self.t, "nstep": self.nstep, "dt": self.dt, "damaged_seen": float(self._damaged_seen),
                "dt_prev": -1.0 if self._dt_prev is None else self._dt_prev,
                **{f"ledger_{k}": v for k, v in self.ledger.as_dict().items()},
                **{f"law_{k}": v for k, v in self.state.per_cell().items()}}

    def load_state(self, d: dict) -> None:
        """Restore a state_dict (same mesh, same ranks)."""
        if np.asarray(d["u_r"]).size != self.n_own or np.asarray(d["law_kappa"]).size != self.nc:
            raise InputError("checkpoint", "size mismatch", "a checkpoint of the same mesh and rank count")
        self.u_r[: self.n_own] = d["u_r"]
        self.ops.vec.forward("u")
        self.v_r[:] = d["v_r"]
        self._v_prev[:] = d["v_prev"]
        self.t, self.nstep, self.dt = float(d["t"]), int(d["nstep"]), float(d["dt"])
        self._dt_prev = None if float(d["dt_prev"]) < 0 else float(d["dt_prev"])
        self._damaged_seen = bool(float(d["damaged_seen"]))
        self.ledger = EnergyLedger.from_dict({k[len("ledger_"):]: v for k, v in d.items() if k.startswith("ledger_")})
        self.state = laws.LawState.from_per_cell({k[len("law_"):]: v for k, v in d.items() if k.startswith("law_")})

    # ------------------------------------------------------------------ remesh (fracture)
    def rebuild(self, remesh: Remesh) -> None:
        """Rebuild operators on a new mesh (same cells, duplicated nodes) and transfer the state:
        nodal fields from the parent nodes, per-cell parameters and state a take on the parent cells."""
        t0 = time.perf_counter()
        comm = self.comm
        imap = self.V.dofmap.index_map
        own = slice(0, self.ops.n_nodes_owned)
        g_nodes = imap.local_to_global(np.arange(self.ops.n_nodes_owned, dtype=np.int32)).astype(np.int64)
        nodal = {"u": self.full_displacement()[own] - self.ops.affine(self.macro_strain())[own],
                 "v": self.full_velocity()[own] - self._aff_rate[own],
                 # the previous half-step velocity (energy() uses both)
                 "v_prev": self.ops.full_from_red(self._velocity_ext(self._v_prev))[own]}
        got = getattr(self, "_stable_cache", None)
        if got is not None and got[1].vector is not None and got[1].vector.size == self.n_own:
            # the bulk dt_crit eigenvector: the next power iteration starts from it (duplicated
            # nodes take their parent's value, as u); the element bound stays (same cells, moduli)
            vec = self.ops.vec
            vec.x[: self.n_own] = got[1].vector
            vec.forward("x")
            nodal["eig"] = self.ops.full_from_red(vec.x)[own]
        carry = {"elem": self.lambda_elem, "lam": self.lambda_K, "lam_bulk": self.lambda_bulk, "vec": None}
        n_nodes = imap.size_global
        ncg = self.mesh.topology.index_map(self.mesh.topology.dim).size_global
        # the cell strain/stress of the last step (state t_n) travel with their cells, so a row or
        # energy() taken right after a rebuild (before the next step) is not zero
        cellwise = {**{f"law.{k}": v for k, v in laws.law_fields(self.law).items()},
                    **{f"state.{k}": v for k, v in self.state.per_cell().items()},
                    "eps": self.eps.T, "sig": self.sig.T}
        old_global = self.cell_global
        nodal_all = {k: gather_global(comm, v, g_nodes, n_nodes) for k, v in nodal.items()}
        t1 = time.perf_counter()
        self._build(remesh.rve, periodic_factory=remesh.periodic_factory)
        self._setup_g3()
        t2 = time.perf_counter()
        cp = np.asarray(remesh.cell_parent, np.int64)
        if cp.size != self.nc:
            raise InputError("Remesh.cell_parent", cp.size, f"one entry per owned cell ({self.nc})")
        cells = take_global(comm, cellwise, old_global, ncg, cp[self.cells])   # rows follow DG0 order
        self.law = laws.law_from_fields(
            self.law, {k[4:]: v for k, v in cells.items() if k.startswith("law.")})
        self.state = laws.LawState.from_per_cell({k[6:]: v for k, v in cells.items() if k.startswith("state.")})
        self.eps[:] = cells["eps"].T
        self.sig[:] = cells["sig"].T
        npar = np.asarray(remesh.node_parent, np.int64)
        # injection onto the reduced dofs (owned): any node of a reduced dof carries its value
        dl = self.ops.dof_local
        ok = (dl >= 0) & (dl < self.n_own)
        self.u_r[:] = 0.0
        self.u_r[dl[ok]] = nodal_all["u"][npar].ravel()[ok]
        self.ops.vec.forward("u")
        self.v_r = np.zeros(self.n_own)
        self.v_r[dl[ok]] = nodal_all["v"][npar].ravel()[ok]
        self._v_prev = np.zeros(self.n_own)
        self._v_prev[dl[ok]] = nodal_all["v_prev"][npar].ravel()[ok]
        if "eig" in nodal_all:
            carry["vec"] = np.zeros(self.n_own)
            carry["vec"][dl[ok]] = nodal_all["eig"][npar].ravel()[ok]
        self._carry = carry
        t3 = time.perf_counter()
        self._setup_access()
        t4 = time.perf_counter()
        self.update_dt()
        t5 = time.perf_counter()
        tm = self._timings
        tm["rebuilds"] += 1
        # phases (wall, s): state transfer (gather + take + injection), operators (DOLFINx spaces,
        # forms, B, periodic map, mass), contributors' node access (contact pairs), stable step
        for k, v in (("rebuild_s", t5 - t0), ("rebuild_transfer_s", (t1 - t0) + (t3 - t2)),
                     ("rebuild_operators_s", t2 - t1), ("rebuild_access_s", t4 - t3), ("rebuild_stable_s", t5 - t4)):
            tm[k] = tm.get(k, 0.0) + v
        tm["rebuild_power_iterations"] = tm.get("rebuild_power_iterations", 0) + self._stable_cache[1].iterations


def _matvec_add(A, x, y) -> None:
    """y += A x for a scipy CSR A, in place (scipy's compiled kernel; no temporaries)."""
    _csr_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, A.data, x, y)


class Progress(ProgressLine):
    """A one-line progress bar on stderr (rank 0), driven by the simulated-time fraction."""

    def update(self, frac: float, step: int, row: dict) -> None:
        """Redraw (at most twice a second) at run fraction frac in [0, 1]."""
        now = self.due(force=frac >= 1.0)
        if now is None:
            return
        n = int(30 * frac)
        eta = (now - self.t0) * (1 - frac) / max(frac, 1e-9)
        self.draw(f"[{'#' * n}{'.' * (30 - n)}] {100 * frac:5.1f}% step {step} "
                  f"sig11 {row['sig11'] / 1e6:8.2f} MPa sig22 {row['sig22'] / 1e6:8.2f} MPa "
                  f"damaged {row['damaged_cells']} eta {eta:5.0f} s")
