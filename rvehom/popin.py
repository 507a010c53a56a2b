"""Does a crack that pops in on the static path arrest? An explicit continuation from a static state.

The static path (rvehom.static) follows the equilibrium path with a local control, so it passes
every snap-back: where the macro strain has to fall (a crack pops in at a tile corner) the path
dips and reloads, possibly to a higher top. Under a macro strain that only grows (the explicit
pass, a structure) the cell cannot follow that branch: at the turning point of the macro strain
the crack jumps, and the elastic energy it releases becomes kinetic energy that may carry the
crack on through the cell (docs/static.md "Pop-in"). Whether it arrests is a dynamic question.

`PopinDynamics.check` answers it with the explicit pass started from a static state: the same
canonical cells, the same law (the compiled `fused_step` of the explicit path in `fused.hold_steps`,
or its numpy form, operation by operation: the same bits), a lumped mass, no damping, central
differences at DT_FACTOR of the critical step, the macro strain magnitude rising at RATE and the
fluctuation starting at the static path's own rate. The crack **runs** when the loading stress
falls below `fall` x the static maximum; it has **arrested** once the magnitude has passed the
static path's next crossing of that maximum and MIN_TIME time units have passed; the run is
**undecided** at its time cap or at the strain end. A time unit is L / c_s, the cell's larger side
over the fastest phase's shear-wave speed. Its largest mean stress (every CHUNK steps) is the
continuation's top.

It runs on rank 0 on the static path's canonical (partition-independent) problem, so it gives the
same answer on any rank count. SI units.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import fused

#: the static path's explicit continuations (rvehom.static.PopinWatch): "stretch" (default), "always",
#: "reload", "off"
POPIN_MODES = ("stretch", "always", "reload", "off")
DT_FACTOR = 0.7        # share of the critical step (the tops move <= 0.2 % between 0.35, 0.7 and 0.9: docs/static.md)
RATE = 10.0            # 1/s: the macro strain magnitude's rate (the explicit pass equals the static path there)
CHUNK = 32             # steps between two looks at the stress (even); a row of the continuation at each
MIN_TIME = 3.0         # time units at least before an arrest is taken
MAX_TIME = 40.0        # time units: the run ends undecided (the static path goes on)
POWER_ITERATIONS = 40  # for the critical step (largest eigenvalue of M^-1 K_el)


class PopinDynamics:
    """The explicit continuation on a StaticModel's canonical problem (built once per model)."""

    def __init__(self, model, materials: dict):
        self.model = model
        p = model.prob
        n = model.n
        cols = np.asarray(p.dofs).reshape(n, 3, 2)
        self.reason = ""
        if np.any(cols < 0) or np.any(cols[..., 0] % 2) or np.any(cols[..., 1] != cols[..., 0] + 1):
            self.reason = "a node with a fixed dof (bc 'simplified'): the continuation needs the periodic kind"
            return
        self.dofs = np.ascontiguousarray(cols[..., 0].astype(np.uint32).ravel())
        B = p.B
        self.grad = np.ascontiguousarray(np.stack([B[:, 0, 2], B[:, 1, 3], B[:, 0, 4], B[:, 1, 5]], axis=1).ravel())
        rho = np.zeros(n)
        cs = 0.0
        for tag, mat in materials.items():
            rho[p.tag == tag] = mat.rho
            if np.any(p.tag == tag):
                cs = max(cs, math.sqrt(mat.E / (2.0 * (1.0 + mat.nu)) / mat.rho))
        if np.any(rho <= 0):
            self.reason = "a cell without a density"
            return
        nodes = cols[..., 0] // 2
        self.m = np.bincount(nodes.ravel(), weights=np.repeat(rho * p.area / 3.0, 3), minlength=p.n_red // 2)
        if np.any(self.m <= 0):
            self.reason = "a node without mass"
            return
        self.inv_m = 1.0 / self.m
        self.m_dof = np.repeat(self.m, 2)
        self.tau = float(np.max(p.lengths)) / cs                 # the time unit (s)
        self._dt = None                                          # at the first continuation (power iteration)
        self.nd = float(np.linalg.norm(model.d[:2]) or 1.0)

    @property
    def dt(self) -> float:
        """The step (s): DT_FACTOR x the critical step of M^-1 K_el (computed once, on first use)."""
        if self._dt is None:
            self.lambda_max = self._largest_eigenvalue()
            self._dt = DT_FACTOR * 2.0 / math.sqrt(self.lambda_max)
        return self._dt

    @property
    def supported(self) -> bool:
        return not self.reason

    def _stiffness(self, x: np.ndarray) -> np.ndarray:
        """K_el x (all reduced dofs) with the undamaged stiffness."""
        m, p = self.model, self.model.prob
        eps = (p.G @ x).reshape(-1, 3)
        sig = np.einsum("nij,nj->ni", m.C, eps) * p.area[:, None]
        return m.GT @ sig.ravel()

    def _largest_eigenvalue(self) -> float:
        """Largest eigenvalue of M^-1 K_el (1/s^2) by power iteration from a fixed start (the
        problem is canonical, so the same on any rank count), with a 5 % margin."""
        x = np.random.default_rng(12345).standard_normal(self.m_dof.size)
        lam = 0.0
        for _ in range(POWER_ITERATIONS):
            y = self._stiffness(x) / self.m_dof
            lam = float(np.dot(x * self.m_dof, y) / np.dot(x * self.m_dof, x))
            x = y / np.linalg.norm(y)
        return 1.05 * lam

    def check(self, lam: float, u: np.ndarray, state, s_ref: float, fall: float, lam_cross: float,
              max_time: float = MAX_TIME, lam_end: float = np.inf) -> dict:
        """The explicit continuation from the static state (lam, u, state), the macro strain
        magnitude rising at RATE from there (the fluctuation moving at RATE u / lam): "runs" when the loading stress falls below fall x s_ref (Pa);
        "arrests" once the magnitude passed lam_cross (where the static path rose above s_ref
        again) and MIN_TIME time units have passed; "undecided" at max_time units or once the
        magnitude reaches lam_end (the path's strain end, as the explicit pass). With the times (s),
        steps, the loading stress's largest, smallest and last values (Pa), the magnitude reached,
        the largest kinetic energy (J/m) and the cells whose history grew."""
        t0 = time.perf_counter()
        model = self.model
        d = np.ascontiguousarray(model.d, dtype=float)
        compiled = model.kernel == "compiled"
        st = tuple(np.array(getattr(state, k), dtype=float, copy=True) for k in fused.STATE_FIELDS)
        kappa0 = st[fused.S_KAPPA].copy()
        uu = np.array(u, dtype=float, copy=True)
        # the fluctuation's rate on the static path at rest there: u = lam u1 (u1 the unit macro
        # strain's fluctuation of the secant stiffness), so d/dt u = RATE u / lam; an elastic cell
        # then follows lam(t) u1 exactly (no start transient)
        va = uu * (RATE / lam) if lam > 0 else np.zeros(uu.size)
        vb, f = va.copy(), np.zeros(uu.size)
        V = model.prob.volume
        dlam = RATE * self.dt                               # magnitude increment per step
        if compiled:
            ka = fused._kernel_arrays(model.law)
            flags = ka.comp_flags | np.uint8(fused.F_OWNED)
            flags[state.damaged] |= fused.F_DAM
            flags[state.crushed] |= fused.F_CRUSH
            rows = np.arange(model.n, dtype=np.int64)
            eps_c, sig_c = np.zeros((3, model.n)), np.zeros((3, model.n))
            out = np.empty(CHUNK)
            E = np.zeros(3)
        else:
            law_state = state
        t, steps = 0.0, 0
        s_min, s_max, s_last, k_max = np.inf, -np.inf, np.nan, 0.0
        outcome = "undecided"
        lam_t = lam
        best = None
        while t < max_time * self.tau:
            if compiled:
                fused.hold_steps(CHUNK, E, lam_t * d, dlam * d, d, uu, f, self.dofs, self.grad, model.prob.area,
                                 ka.phase, ka.ptab, ka.lawp, st, flags, ka.law_exp, ka.comp, rows, st, eps_c,
                                 sig_c, va, vb, self.inv_m, self.m, self.dt, out)
                s = out / V / self.nd
                kap = st[fused.S_KAPPA]
                sig_end = np.ascontiguousarray(sig_c.T)      # the numpy path's layout: the same sums
            else:
                s = np.empty(CHUNK)
                for k in range(CHUNK):
                    sig, law_state, P = self._numpy_step(lam_t * d, dlam * d, k, d, uu, va, law_state)
                    s[k] = P / V / self.nd
                kap = law_state.kappa
                sig_end = sig
            mean = model.mean_stress_of(sig_end)              # the chunk's last step: a row of the continuation
            s_end = float(np.dot(mean, d)) / self.nd
            if best is None or s_end > best[0]:
                best = (s_end, mean, lam_t + (CHUNK - 1) * dlam, t + CHUNK * self.dt)
            steps += CHUNK
            t += CHUNK * self.dt
            lam_t += CHUNK * dlam
            if not np.all(np.isfinite(s)) or float(np.max(np.abs(s))) > 100.0 * abs(s_ref):
                from .errors import SimulationError
                raise SimulationError(f"pop-in continuation unstable at {t:.3g} s (loading stress {float(s[-1]):.3g} Pa, "
                                      f"static maximum {s_ref:.3g} Pa, dt {self.dt:.3g} s): run with --popin off")
            s_min, s_max = min(s_min, float(s.min())), max(s_max, float(s.max()))
            s_last = float(s[-1])
            k_max = max(k_max, 0.5 * float(np.dot(self.m_dof * va, va)))
            if s_min < fall * s_ref:
                outcome = "runs"
                break
            if lam_t >= lam_cross and t >= MIN_TIME * self.tau:
                outcome = "arrests"
                break
            if lam_t >= lam_end:
                break
        E = best[2] * d
        top = {"sig11": float(best[1][0]), "sig22": float(best[1][1]), "sig12": float(best[1][2]),
               "eps11": float(E[0]), "eps22": float(E[1]), "eps12": 0.5 * float(E[2]), "measure": best[0],
               "time_s": best[3]}
        return {"outcome": outcome, "top": top, "strain_start": float(lam), "strain_reached": float(lam_t - dlam),
                "strain_cross": float(lam_cross), "time_s": t, "time_units": t / self.tau, "steps": steps,
                "stress_max_Pa": s_max, "stress_min_Pa": s_min, "stress_last_Pa": s_last, "kinetic_max": k_max,
                "cells_grown": int(np.count_nonzero(kap > kappa0)), "wall_s": time.perf_counter() - t0}

    def _numpy_step(self, E0, dE, k, d, u, v, law_state):
        """One step of hold_steps in numpy, operation by operation (CellLaw.update for the law):
        the same bits as the compiled kernel with linear softening. u, v updated in place;
        returns the stresses (n, 3), the new law state and the sum of area sigma . d."""
        model = self.model
        E = E0 + k * dE
        if getattr(self, "_np", None) is None:            # the index and gradient columns, once per model
            i = self.dofs.reshape(-1, 3).astype(np.int64)
            i0, i1, i2 = i[:, 0], i[:, 1], i[:, 2]
            g = self.grad.reshape(-1, 4)
            # idx: the kernel's per-cell order of the force sums at every dof (bincount adds in input order)
            self._np = (i0, i1, i2, *(np.ascontiguousarray(g[:, c]) for c in range(4)),
                        np.stack([i1, i1 + 1, i2, i2 + 1, i0, i0 + 1], axis=1).ravel(), np.repeat(self.inv_m, 2))
        i0, i1, i2, g1x, g1y, g2x, g2y, idx, inv_m = self._np
        d1x, d1y = u[i1] - u[i0], u[i1 + 1] - u[i0 + 1]
        d2x, d2y = u[i2] - u[i0], u[i2 + 1] - u[i0 + 1]
        eps = np.stack([E[0] + (g1x * d1x + g2x * d2x), E[1] + (g1y * d1y + g2y * d2y),
                        E[2] + ((g1y * d1x + g2y * d2x) + (g1x * d1y + g2x * d2y))], axis=1)
        sig, law_state = model.law_update(model.law, eps, law_state)
        a = model.prob.area
        t11, t22, t12 = a * sig[:, 0], a * sig[:, 1], a * sig[:, 2]
        f1x, f1y = g1x * t11 + g1y * t12, g1y * t22 + g1x * t12
        f2x, f2y = g2x * t11 + g2y * t12, g2y * t22 + g2x * t12
        w = np.stack([f1x, f1y, f2x, f2y, -(f1x + f2x), -(f1y + f2y)], axis=1).ravel()
        f = np.bincount(idx, weights=w, minlength=u.size)
        vn = v - (f * inv_m) * self.dt
        v[:] = vn
        u += vn * self.dt
        P = d[0] * np.cumsum(t11)[-1] + d[1] * np.cumsum(t22)[-1] + d[2] * np.cumsum(t12)[-1]
        return sig, law_state, float(P)

    def info(self) -> dict:
        """Settings for the result file (dt only once a continuation ran)."""
        return {"dt_s": self._dt, "dt_factor": DT_FACTOR, "time_unit_s": self.tau, "rate_per_s": RATE,
                "min_time_units": MIN_TIME}
