"""Rankine / rotating-crack softening for P1 triangles, vectorised over cells (numpy). SI units.

The law (one value per cell, plane strain, isotropic phases), written as a free energy so
that the stress, the rotation of the crack and the dissipated energy are consistent:

* effective (undamaged) stress s = C eps, principal values s1 >= s2, major direction n,
  minor principal strain e2 (closed-form 2x2 eigen-decomposition; when the principal
  values are equal the direction is undefined and n = e_x is used: the stress stays
  continuous because the damage terms depend on principal values only);
* split of the elastic energy in principal axes (M = lambda + 2 mu, the constrained
  modulus, Mt = (M^2 - lambda^2)/M the modulus left across a fully open crack):
      psi0 = 1/2 eps.C.eps = Y1 + Y2 + Yc,   Y1 = <s1>^2/(2M),  Y2 = Mt <e2>^2/2
  (Yc is the compressive remainder), and the damaged energy
      psi = psi0 - omega (Y1 + Y2),
  so sigma = d psi/d eps gives, in the principal frame, sigma_nn = (1 - omega) s1
  (eq 23: the stiffness is degraded along the major principal direction, and the crack
  rotates with the principal axes: a rotating crack); the second term degrades the
  stiffness left in the tangential direction when that one is stretched too, so that
  "the strength degradation occurs in all stress directions" (the paper, section 3.2)
  and a fully damaged cell (omega = 1) carries no tension in any direction, but keeps
  its full stiffness in compression (crack closure: <.> are positive parts).
  Compression never damages.
* initiation (eq 22): the major principal stress s1 reaches f_t, i.e. the equivalent
  strain e = <s1>/M reaches e0 = f_t/M; history kappa = max_t e.
* softening: on the reference path (uniaxial strain normal to the crack, s1 = M e,
  e2 = 0) the normal stress is f(kappa): linear f = f_t (ef - e)/(ef - e0) or
  exponential f = f_t exp(-(e - e0)/es), i.e. omega = 1 - f/(M kappa). The area under
  f is G_f / h (crack band, Bazant-Oh) with h the cell's band width:
  ef = 2 G_f/(h f_t), es = G_f/(h f_t) - e0/2. On that path the dissipated energy per
  unit volume is the closed form D1 = f_t e0/2 + int_e0^kappa f - kappa f/2, which
  reaches exactly G_f/h at full damage; the part due to Y2 (biaxial tension, a second
  crack family) is accumulated incrementally, D2 += Y2 d omega.
* snap-back: the band needs ef > e0, i.e. h < h_max = 2 M G_f / f_t^2 (with the
  constrained modulus M, the modulus of the reference path; materials.snapback_size()
  quotes the same with E). Cells with h >= h_max/(1 + snap_margin) get their strength
  reduced to f_t,eff = sqrt(2 M G_f / (h (1 + snap_margin))) so that ef = (1 + margin) e0
  (the usual crack-band practice: the dissipated energy stays G_f per crack length,
  the cell's strength drops). This is counted (`n_snapback`) and warned about.

Optional compressive (shear) failure (off unless f_c is given per cell; docs/compression.md):

* initiation: Mohr-Coulomb (eq 19) on the principal values of the effective stress,
  in-plane s_a >= s_b and the plane-strain out-of-plane s33 = nu (s11 + s22) (exact for
  the undamaged plane-strain cell): sigma_1 = max(s_a, s33), sigma_3 = min(s_b, s33)
  (tension positive), tau = k sigma_1 - sigma_3 reaches f_c, k = (1 + sin phi)/(1 - sin phi).
  Uniaxial in-plane compression (s22 = 0, s33 = nu s11) fails at s11 = -f_c.
* equivalent strain e_c = tau / Eb (Eb = Mt = E/(1 - nu^2), the plane-strain uniaxial-stress
  modulus; e_c = |eps11| on that path), history kappa_c = max e_c, scalar shear damage
  d = omega_c(kappa_c);
* free energy psi = (1 - d) psi_t + d psi_r, psi_t the tensile law's energy above,
  psi_r = K <tr eps>_-^2 / 2 (K = lambda + 2 mu/3, tr eps = eps11 + eps22): a crushed cell
  keeps its volumetric compression stiffness only (no shear, no tension); stress
  sigma = (1 - d) sigma_t + d K <tr eps>_- [1, 1, 0]. Driving force Y_d = psi_t - psi_r >= 0.
* softening, crack band: on the reference path (uniaxial in-plane compression strain
  history eps = e [1, -lambda/M, 0]) Y_d = Q e^2/2, Q = Eb - K (2 mu/M)^2; the law
  1 - d = f_c(kappa)/(Q kappa) with the tensile law's shapes (linear / exponential) and
  strength q0 = Q e_c0 (e_c0 = f_c/Eb), area G_c/h: the band dissipates G_c per unit
  length there; snap-back handled as for tension (f_c reduced, counted in n_snapback_c).
* dissipation accumulated per step: D_c += Y_d dd, and, when the tensile damage grows in a
  partly crushed cell, D_c -= d (Y1 + Y2) d omega (the tensile terms are scaled by 1 - d).

The per-cell state (kappa, omega, crack angles, D2) lives in `DamageState`; cells keep
their order when the fracture module duplicates nodes, so the state transfers as is.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import InputError, check_range

LAWS = ("linear", "exponential")

# Elastic fast path of RotatingCrack.stress: the exact major principal stress s1 is only
# evaluated on cells whose cheap upper bound max(s11, s22) + |s12| >= s1 reaches
# (1 - BOUND_MARGIN) x their threshold; the margin covers the round-off of both sides
# (a few ulp of |s11| + |s22| + |s12|) for stresses up to ~1e7 x the threshold.
BOUND_MARGIN = 1e-8


@dataclass
class DamageState:
    """Per-cell history: equivalent-strain history, damage, crack normal angles (rad)."""

    kappa: np.ndarray       # max equivalent strain <s1>/M reached, -
    omega: np.ndarray       # damage in [0, 1], -
    angle: np.ndarray       # current crack normal angle from x (rad), NaN while undamaged
    angle0: np.ndarray      # crack normal angle at initiation (rad), NaN while undamaged
    d2: np.ndarray          # dissipation of the biaxial (second-direction) term, J/m^3
    kappa_c: np.ndarray | None = None   # max compressive equivalent strain tau/Eb reached, -
    omega_c: np.ndarray | None = None   # shear (compressive) damage in [0, 1], -
    dc: np.ndarray | None = None        # dissipation of the compressive law, J/m^3

    def __post_init__(self):
        n = np.shape(self.kappa)[0]
        for name in ("kappa_c", "omega_c", "dc"):
            if getattr(self, name) is None:     # 5-field states (older checkpoints / transfers)
                setattr(self, name, np.zeros(n))

    @property
    def has_compressive(self) -> bool:
        """True when any compressive history is non-zero."""
        return bool(np.any(self.kappa_c > 0))

    @classmethod
    def zeros(cls, n: int) -> "DamageState":
        """Virgin state for n cells."""
        nan = np.full(n, np.nan)
        return cls(np.zeros(n), np.zeros(n), nan, nan.copy(), np.zeros(n))

    def copy(self) -> "DamageState":
        """Deep copy."""
        return DamageState(*(a.copy() for a in dataclasses.astuple(self)))

    def take(self, idx) -> "DamageState":
        """State of the cells idx (for transfer to a renumbered/redistributed mesh)."""
        return DamageState(*(np.asarray(a)[idx].copy() for a in dataclasses.astuple(self)))

    def as_dict(self) -> dict:
        """Arrays by name (checkpoints)."""
        return dataclasses.asdict(self)


def principal(eps_or_sig: np.ndarray):
    """Major principal value, cos(2 phi), sin(2 phi) of Voigt (n,3) tensors; stress-like shear.

    phi is the angle of the major principal direction from x. When both principal values
    are equal the direction is undefined and phi = 0 is returned.
    """
    a = np.asarray(eps_or_sig)
    d = 0.5 * (a[:, 0] - a[:, 1])
    t = a[:, 2]
    r = np.sqrt(d * d + t * t)
    ok = r > 1e-14 * (np.abs(a[:, 0]) + np.abs(a[:, 1]) + np.abs(t)) + 1e-300
    inv = np.divide(1.0, r, out=np.zeros_like(r), where=ok)
    c2 = np.where(ok, d * inv, 1.0)
    s2 = t * inv
    return 0.5 * (a[:, 0] + a[:, 1]) + r, c2, s2


class RotatingCrack:
    """Rankine initiation + rotating-crack softening on n cells (per-cell parameters).

    lam, mu: Lame constants per cell (Pa); f_t: tensile strength per cell (Pa, inf or NaN
    = never cracks); G_f: fracture energy per cell (N/m); h: crack-band width per cell (m).
    """

    def __init__(self, lam, mu, f_t, G_f, h, law: str = "linear", snap_margin: float = 0.05,
                 warn: bool = True, f_c=None, phi_deg=30.0, G_c=None):
        if law not in LAWS:
            raise InputError("softening law", law, f"one of {LAWS}")
        self.law = law
        self.snap_margin = check_range("snap_margin", snap_margin, 0.0, None, lo_open=True)
        n = len(np.atleast_1d(lam))
        bc = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy()  # noqa: E731
        self.lam, self.mu = bc(lam), bc(mu)
        self.M = self.lam + 2.0 * self.mu
        self.Mt = (self.M ** 2 - self.lam ** 2) / self.M
        ft = bc(f_t)
        ft[~np.isfinite(ft)] = np.inf
        self.G_f, self.h = bc(G_f), bc(h)
        self.brittle = np.isfinite(ft)
        if np.any(self.brittle & ~(self.G_f > 0)):
            raise InputError("G_f", "missing or <= 0 for a cell with finite f_t", "> 0 N/m")
        if np.any(self.brittle & ~(self.h > 0)):
            raise InputError("crack band width h", "<= 0", "> 0 m")
        self.f_t_nominal = ft.copy()
        self.state = DamageState.zeros(n)
        self._init_compressive(f_c, phi_deg, G_c, n)
        self._set_strength(ft, warn)
        self._set_compressive(warn)

    # ----------------------------------------------------------------- parameters
    def _set_strength(self, ft, warn):
        """Derive e0, ef/es per cell and apply the snap-back strength reduction."""
        b = self.brittle
        Gh = np.where(b, self.G_f / np.where(b, self.h, 1.0), 0.0)       # G_f/h, J/m^3
        need = (1.0 + self.snap_margin) * ft ** 2 / (2.0 * self.M)        # min G_f/h without snap-back
        snap = b & (Gh < need)
        self.snapback = snap
        self.n_snapback = int(snap.sum())
        ft = ft.copy()
        ft[snap] = np.sqrt(2.0 * self.M[snap] * Gh[snap] / (1.0 + self.snap_margin))
        self.f_t = ft
        self.h_max = np.where(b, 2.0 * self.M * self.G_f / np.where(b, self.f_t_nominal, 1.0) ** 2,
                              np.inf)
        self.e0 = np.where(b, ft / self.M, np.inf)
        ftb = np.where(b, ft, 1.0)
        self.ef = np.where(b, 2.0 * Gh / ftb, np.inf)                      # linear: zero-stress strain
        self.es = np.where(b, Gh / ftb - 0.5 * np.where(b, self.e0, 0.0), np.inf)  # exponential scale
        self.Gh = Gh
        self._sync_cache()
        if warn and self.n_snapback:
            warnings.warn(
                f"crack band: {self.n_snapback} cell(s) wider than h_max = 2 M G_f / f_t^2 "
                f"(min {np.min(self.h_max[snap]):.3e} m, widest cell h {np.max(self.h[snap]):.3e} m): "
                f"their strength is reduced to f_t,eff = sqrt(2 M G_f / (h (1+{self.snap_margin}))) "
                f"(min {np.min(ft[snap]) / 1e6:.1f} MPa) so that G_f is still dissipated; refine the "
                f"mesh to avoid this", stacklevel=3)

    def _sync_cache(self) -> None:
        """Hot-path caches from the state: stress threshold M max(kappa, e0), damaged cells."""
        st = self.state
        self._thr = self.M * np.maximum(st.kappa, self.e0)
        self._thr_lo = self._thr * (1.0 - BOUND_MARGIN)          # candidate test of the fast path
        n = self.M.size
        self._b1, self._b2, self._bm = np.empty(n), np.empty(n), np.empty(n, bool)   # hot-path buffers
        # one phase on these cells: C eps with scalar moduli (same products, a third less memory traffic)
        uni = n > 0 and np.all(self.lam == self.lam[0]) and np.all(self.mu == self.mu[0])
        self._C0 = (float(self.M[0]), float(self.lam[0]), float(self.mu[0])) if uni else None
        self._dam = np.flatnonzero(st.omega > 0)
        if getattr(self, "compressive", False) and hasattr(self, "ec0"):
            ci = self._comp_idx
            self._thr_c = self.Eb[ci] * np.maximum(st.kappa_c[ci], self.ec0[ci])
            self._thr_c_lo = np.full(n, np.inf)                  # per cell, inf where compression never fails
            self._thr_c_lo[ci] = self._thr_c * (1.0 - BOUND_MARGIN)
            self._pos_c = np.full(n, -1, np.int64)               # cell -> position in _comp_idx
            self._pos_c[ci] = np.arange(ci.size)
            self._cb = np.empty((4, n))                          # buffers of the compressive bound
            self._damc = np.flatnonzero(st.omega_c > 0)
        else:
            self._damc = np.zeros(0, np.int64)

    def _init_compressive(self, f_c, phi_deg, G_c, n):
        """Per-cell Mohr-Coulomb parameters (f_c None/inf/NaN = compression never fails)."""
        bc = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy()  # noqa: E731
        fc = np.full(n, np.inf) if f_c is None else bc(f_c)
        fc[~np.isfinite(fc)] = np.inf
        comp = np.isfinite(fc)
        if np.any(comp & ~(fc > 0)):
            raise InputError("f_c", "<= 0 for a cell", "> 0 Pa (or None: compression never fails)")
        phi = bc(phi_deg)
        if np.any(comp & ~((phi > 0) & (phi < 90))):
            raise InputError("phi_deg", float(np.min(phi[comp])) if comp.any() else phi_deg, "(0, 90) deg")
        Gc = np.zeros(n) if G_c is None else bc(G_c)
        if np.any(comp & ~(Gc > 0)):
            raise InputError("G_c", "missing or <= 0 for a cell with finite f_c", "> 0 N/m")
        if np.any(comp & ~(self.h > 0)):
            raise InputError("crack band width h", "<= 0", "> 0 m")
        self.comp = comp
        self.compressive = bool(comp.any())
        self._comp_idx = np.flatnonzero(comp)
        self.f_c_nominal = fc
        sp = np.sin(np.radians(np.where(comp, phi, 30.0)))
        self.phi_deg = np.where(comp, phi, np.nan)
        self.k_mc = (1.0 + sp) / (1.0 - sp)
        self.G_c = Gc
        self.nu_p = self.lam / (2.0 * (self.lam + self.mu))       # Poisson ratio: s33 = nu (s11 + s22)
        self.K = self.lam + 2.0 * self.mu / 3.0                    # bulk modulus, Pa
        self.Eb = self.Mt                                          # E / (1 - nu^2), Pa
        self.Q = self.Eb - self.K * (2.0 * self.mu / self.M) ** 2  # reference-path modulus of Y_d, Pa

    def _set_compressive(self, warn):
        """Derive e_c0, e_cf/e_cs per cell and apply the snap-back reduction of f_c."""
        c = self.comp
        fc = self.f_c_nominal.copy()
        Gh = np.where(c, self.G_c / np.where(c, self.h, 1.0), 0.0)
        need = (1.0 + self.snap_margin) * self.Q * fc ** 2 / (2.0 * self.Eb ** 2)
        snap = c & (Gh < need)
        self.snapback_c = snap
        self.n_snapback_c = int(snap.sum())
        fc[snap] = self.Eb[snap] * np.sqrt(2.0 * Gh[snap] / ((1.0 + self.snap_margin) * self.Q[snap]))
        self.f_c = fc
        self.ec0 = np.where(c, fc / self.Eb, np.inf)
        q0 = np.where(c, self.Q * self.ec0, 1.0)
        self.q0 = np.where(c, q0, np.inf)
        self.ecf = np.where(c, 2.0 * Gh / q0, np.inf)
        self.ecs = np.where(c, Gh / q0 - 0.5 * np.where(c, self.ec0, 0.0), np.inf)
        self.Gch = Gh
        self.h_max_c = np.where(c, 2.0 * self.G_c * self.Eb ** 2 / (self.Q * np.where(c, self.f_c_nominal, 1.0) ** 2),
                                np.inf)
        self._sync_cache()
        if warn and self.n_snapback_c:
            warnings.warn(
                f"crack band (compression): {self.n_snapback_c} cell(s) wider than h_max,c = 2 G_c Eb^2/(Q f_c^2) "
                f"(min {np.min(self.h_max_c[snap]):.3e} m, widest cell h {np.max(self.h[snap]):.3e} m): their "
                f"compressive strength is reduced (min {np.min(fc[snap]) / 1e6:.1f} MPa) so that G_c is still "
                f"dissipated; refine the mesh or raise G_c to avoid this", stacklevel=3)

    def set_strength(self, f_t, warn: bool = True) -> None:
        """Replace the nominal tensile strength per cell (Pa; inf = elastic) before loading."""
        ft = np.broadcast_to(np.asarray(f_t, dtype=float), self.M.shape).copy()
        ft[~np.isfinite(ft)] = np.inf
        if np.any(self.state.kappa > 0):
            raise InputError("set_strength", "called on a loaded state", "a virgin state")
        self.brittle = np.isfinite(ft) & (self.G_f > 0)
        ft[~self.brittle] = np.inf
        self.f_t_nominal = ft.copy()
        self._set_strength(ft, warn)

    def info(self) -> dict:
        """Summary for result files: law, snap-back count and limits."""
        b = self.brittle
        return {
            "law": self.law, "snap_margin": self.snap_margin, "n_brittle_cells": int(b.sum()),
            "n_snapback": self.n_snapback,
            "h_max_min_m": float(np.min(self.h_max[b])) if b.any() else None,
            "f_t_eff_min_Pa": float(np.min(self.f_t[b])) if b.any() else None,
            "h_range_m": [float(np.min(self.h[b])), float(np.max(self.h[b]))] if b.any() else None,
            **({"compressive": self.compressive_info()} if self.compressive else {}),
        }

    def compressive_info(self) -> dict:
        """Summary of the compressive (Mohr-Coulomb) law on this rank's cells (SI)."""
        c = self.comp
        if not np.any(c):
            return {"n_cells": 0, "n_snapback_c": 0, "n_crushed": 0}
        return {
            "n_cells": int(c.sum()), "n_snapback_c": self.n_snapback_c,
            "f_c_Pa": [float(np.min(self.f_c_nominal[c])), float(np.max(self.f_c_nominal[c]))],
            "f_c_eff_min_Pa": float(np.min(self.f_c[c])),
            "phi_deg": [float(np.min(self.phi_deg[c])), float(np.max(self.phi_deg[c]))],
            "G_c_N_per_m": [float(np.min(self.G_c[c])), float(np.max(self.G_c[c]))],
            "h_max_c_min_m": float(np.min(self.h_max_c[c])),
            "n_crushed": int(np.count_nonzero(self.state.omega_c[c] >= 1.0 - 1e-3)),
            "out_of_plane": "sigma33 = nu (s11 + s22) of the effective stress",
        }

    # ----------------------------------------------------------------- law
    def softening(self, e: np.ndarray, idx=slice(None)) -> np.ndarray:
        """Normal stress f(e) (Pa) of the reference path at equivalent strain e >= e0 (cells idx)."""
        return _soften(self.law, self.f_t[idx], self.e0[idx], e, self.ef, self.es, idx)

    def omega_of(self, kappa: np.ndarray, idx=None) -> np.ndarray:
        """Damage omega(kappa) for cells idx (index array; None = all): 0 below e0, 1 when broken."""
        idx = np.arange(self.M.size) if idx is None else np.asarray(idx)
        return _damage_of(kappa, idx, self.e0, self.M, self.softening)

    def softening_c(self, e: np.ndarray, idx) -> np.ndarray:
        """Compressive reference-path conjugate stress f_c(e) (Pa) at e >= e_c0 (cells idx)."""
        return _soften(self.law, self.q0[idx], self.ec0[idx], e, self.ecf, self.ecs, idx)

    def omega_c_of(self, kappa_c: np.ndarray, idx) -> np.ndarray:
        """Shear damage d(kappa_c) for cells idx (index array): 0 below e_c0, 1 when crushed."""
        return _damage_of(kappa_c, np.asarray(idx), self.ec0, self.Q, self.softening_c)

    def mc_measure(self, s: np.ndarray, idx) -> np.ndarray:
        """tau = k sigma_1 - sigma_3 (Pa) of effective stresses s (m,3) on cells idx (sigma33 = nu tr s)."""
        t11, t22, t12 = s[:, 0], s[:, 1], s[:, 2]
        mean = 0.5 * (t11 + t22)
        r = np.sqrt((0.5 * (t11 - t22)) ** 2 + t12 * t12)
        s33 = self.nu_p[idx] * (t11 + t22)
        s1 = np.maximum(mean + r, s33)
        s3 = np.minimum(mean - r, s33)
        return self.k_mc[idx] * s1 - s3

    def _psi_t_sub(self, eps, s, idx):
        """Tensile-law energy psi_t (J/m^3) of strains eps / effective stresses s (m,3) on cells idx."""
        _, _, s1p, e2p = self._sub_cells(s, idx)
        Y = s1p * s1p / (2.0 * self.M[idx]) + 0.5 * self.Mt[idx] * e2p * e2p
        return 0.5 * np.einsum("ij,ij->i", s, eps) - self.state.omega[idx] * Y, Y

    def _sub_cells(self, t, idx):
        """cos 2phi, sin 2phi, <s1>, <e2> of effective stresses t (m,3) that belong to cells idx."""
        s1, c2, sn2 = principal(t)
        s1p = np.maximum(s1, 0.0)
        M, lam = self.M[idx], self.lam[idx]
        smin = t[:, 0] + t[:, 1] - s1
        e2p = np.maximum((M * smin - lam * s1) / (M * M - lam * lam), 0.0)
        return c2, sn2, s1p, e2p

    def residual_energy(self, eps: np.ndarray, idx=slice(None)) -> np.ndarray:
        """psi_r = K <tr eps>_-^2 / 2 (J/m^3): the energy a crushed cell keeps (cells idx)."""
        tr = np.minimum(eps[:, 0] + eps[:, 1], 0.0)
        return 0.5 * self.K[idx] * tr * tr

    def dissipation_density(self, kappa: np.ndarray | None = None) -> np.ndarray:
        """Energy dissipated per unit volume (J/m^3): closed form D1(kappa) + accumulated D2 (+ D_c)."""
        if kappa is None:
            out = self.reference_dissipation(self.state.kappa) + self.state.d2
            if self.compressive:
                out = out + self.state.dc
            return out
        return self.reference_dissipation(kappa)

    def reference_dissipation(self, k: np.ndarray) -> np.ndarray:
        """D1(kappa), J/m^3: dissipation on the reference path up to history kappa (closed form)."""
        out = np.zeros_like(k)
        act = k > self.e0
        if not np.any(act):
            return out
        i = np.flatnonzero(act)
        ki, ft, e0 = k[i], self.f_t[i], self.e0[i]
        f = self.softening(ki, i)
        if self.law == "linear":
            ef = self.ef[i]
            x = np.minimum(ki, ef) - e0
            F = ft * x - ft * x * x / (2.0 * (ef - e0))
        else:
            es = self.es[i]
            F = ft * es * (1.0 - np.exp(-(ki - e0) / es))
        out[i] = 0.5 * ft * e0 + F - 0.5 * ki * f
        return out

    # ----------------------------------------------------------------- update
    def effective(self, eps: np.ndarray):
        """Undamaged stress s = C eps (n,3) Pa, from Voigt strain eps (n,3) with gamma12."""
        lam, mu, M = self.lam, self.mu, self.M
        s = np.empty_like(eps)
        s[:, 0] = M * eps[:, 0] + lam * eps[:, 1]
        s[:, 1] = lam * eps[:, 0] + M * eps[:, 1]
        s[:, 2] = mu * eps[:, 2]
        return s

    def _split(self, eps):
        """Effective stress, s1, cos 2phi, sin 2phi, positive parts <s1>, <e2> of strains eps."""
        s = self.effective(eps)
        s1, c2, sn2 = principal(s)
        s1p = np.maximum(s1, 0.0)
        smin = s[:, 0] + s[:, 1] - s1
        e2p = np.maximum((self.M * smin - self.lam * s1) / (self.M ** 2 - self.lam ** 2), 0.0)
        return s, s1, c2, sn2, s1p, e2p

    def _sub(self, s, idx):
        """cos 2phi, sin 2phi, <s1>, <e2> of effective stresses s (n,3) on cells idx."""
        return self._sub_cells(s[idx], idx)

    def stress(self, eps: np.ndarray, update: bool = True, out: np.ndarray | None = None,
               fast: bool = True) -> np.ndarray:
        """Stress (n,3) Pa for strains eps (n,3); update=True advances kappa/omega (irreversible).

        Fast path for explicit steps: pass eps and out as transposed views of (3, n)
        component-major buffers so that each column is contiguous. kappa stays 0 until
        the cell first reaches e0 (initiation). fast=True (default) evaluates the exact
        principal stress only on the cells whose bound max(s11, s22) + |s12| reaches their
        threshold (the others stay elastic / on their current damage); fast=False evaluates
        it on every cell. Both give bit-identical results (tests/test_damage.py).
        """
        st = self.state
        sig = np.empty_like(eps) if out is None else out
        e11, e22, g = eps[:, 0], eps[:, 1], eps[:, 2]
        s11, s22, s12 = sig[:, 0], sig[:, 1], sig[:, 2]
        b1, b2 = self._b1, self._b2
        if b1.shape[0] != s11.shape[0]:
            raise InputError("strain", f"{s11.shape[0]} cells", f"{b1.shape[0]} cells (one row per cell)")
        M, lam, mu = (self.M, self.lam, self.mu) if self._C0 is None else self._C0
        np.multiply(M, e11, out=s11)                 # s = C eps, written in place (no temporaries)
        np.multiply(lam, e22, out=b1)
        s11 += b1
        np.multiply(lam, e11, out=s22)
        np.multiply(M, e22, out=b1)
        s22 += b1
        np.multiply(mu, g, out=s12)
        if update:
            if fast:
                np.maximum(s11, s22, out=b1)          # s1 <= max(s11, s22) + |s12|
                np.abs(s12, out=b2)
                b1 += b2
                cand = np.greater_equal(b1, self._thr_lo, out=self._bm)
                j = np.flatnonzero(cand) if cand.any() else None
            else:
                j = np.arange(s11.shape[0])
            if j is not None and j.size:
                t11, t22, t12 = s11[j], s22[j], s12[j]
                r = t11 - t22
                r *= 0.5
                r *= r
                r += t12 * t12
                np.sqrt(r, out=r)
                s1 = t11 + t22
                s1 *= 0.5
                s1 += r
                grow = s1 > self._thr[j]
                if grow.any():
                    self._grow_tensile(sig, j[grow])
            if self.compressive:
                self._grow_compressive(eps, sig, fast)
        dam = self._dam
        if dam.size:
            c, sn, s1p, e2p = self._sub(sig, dam)
            lam, mu, om = self.lam[dam], self.mu[dam], st.omega[dam]
            a = om * s1p / self.M[dam]
            b = 0.5 * om * self.Mt[dam] * e2p
            sig[dam, 0] -= a * (lam + mu * (1.0 + c)) + b * (1.0 - c)
            sig[dam, 1] -= a * (lam + mu * (1.0 - c)) + b * (1.0 + c)
            sig[dam, 2] -= (a * mu - b) * sn
        damc = self._damc
        if damc.size:              # crushed part: sigma = (1 - d) sigma_t + d K <tr eps>_- [1, 1, 0]
            d = st.omega_c[damc]
            p = d * self.K[damc] * np.minimum(eps[damc, 0] + eps[damc, 1], 0.0)
            keep = 1.0 - d
            sig[damc, 0] = keep * sig[damc, 0] + p
            sig[damc, 1] = keep * sig[damc, 1] + p
            sig[damc, 2] *= keep
        return sig

    def _grow_tensile(self, sig, i):
        """Advance kappa, omega, D2 (and D_c) of the cells i whose s1 exceeds their threshold."""
        st = self.state
        c2, sn2, s1p, e2p = self._sub(sig, i)
        e = s1p / self.M[i]
        st.kappa[i] = e
        self._thr[i] = s1p
        self._thr_lo[i] = s1p * (1.0 - BOUND_MARGIN)
        new = np.maximum(st.omega[i], self.omega_of(e, i))
        first = st.omega[i] == 0
        st.d2[i] += 0.5 * self.Mt[i] * e2p ** 2 * (new - st.omega[i])
        if self.compressive:      # tensile terms are scaled by (1 - d) in a partly crushed cell
            Y = s1p * s1p / (2.0 * self.M[i]) + 0.5 * self.Mt[i] * e2p ** 2
            st.dc[i] -= st.omega_c[i] * Y * (new - st.omega[i])
        st.omega[i] = new
        if first.any():
            st.angle0[i[first]] = 0.5 * np.arctan2(sn2[first], c2[first])
            self._dam = np.union1d(self._dam, i[first])

    def _grow_compressive(self, eps, sig, fast=True):
        """Advance kappa_c, omega_c and D_c where the Mohr-Coulomb measure of the effective stress sig grows.

        fast: the exact measure only on cells whose bound k max(b, s33) - min(l, s33) >= tau reaches
        (1 - BOUND_MARGIN) x their threshold (b = max(s11, s22) + |s12| >= s_a, l = min(s11, s22) - |s12|
        <= s_b); bit-identical to evaluating every compressive cell.
        """
        st = self.state
        ci = self._comp_idx
        if fast:
            s11, s22, s12 = sig[:, 0], sig[:, 1], sig[:, 2]
            hi, lo, s33, a = self._cb
            np.abs(s12, out=a)
            np.maximum(s11, s22, out=hi)
            hi += a
            np.minimum(s11, s22, out=lo)
            lo -= a
            np.add(s11, s22, out=s33)
            s33 *= self.nu_p
            np.maximum(hi, s33, out=hi)
            hi *= self.k_mc
            np.minimum(lo, s33, out=lo)
            hi -= lo
            cand = np.flatnonzero(hi >= self._thr_c_lo)
            pos = self._pos_c[cand]
            cand, pos = cand[pos >= 0], pos[pos >= 0]
            if not cand.size:
                return
            tau_c = self.mc_measure(sig[cand], cand)
            g = tau_c > self._thr_c[pos]
            j, tau_j = pos[g], tau_c[g]
        else:
            tau = self.mc_measure(sig[ci], ci)
            j = np.flatnonzero(tau > self._thr_c)
            tau_j = tau[j]
        if not j.size:
            return
        i = ci[j]
        e = tau_j / self.Eb[i]
        st.kappa_c[i] = e
        self._thr_c[j] = tau_j
        self._thr_c_lo[i] = tau_j * (1.0 - BOUND_MARGIN)
        old = st.omega_c[i]
        new = np.maximum(old, self.omega_c_of(e, i))
        dd = new - old
        if np.any(dd > 0):
            ei, si = eps[i], sig[i]
            psi_t, _ = self._psi_t_sub(ei, si, i)
            Yd = np.maximum(psi_t - self.residual_energy(ei, i), 0.0)
            st.dc[i] += Yd * dd
        first = (old == 0) & (new > 0)
        st.omega_c[i] = new
        if first.any():
            self._damc = np.union1d(self._damc, i[first])

    def energy_density(self, eps: np.ndarray) -> np.ndarray:
        """Recoverable (elastic) energy per unit volume psi(eps, omega), J/m^3."""
        s, _, _, _, s1p, e2p = self._split(eps)
        Y = s1p * s1p / (2.0 * self.M) + 0.5 * self.Mt * e2p * e2p
        psi = 0.5 * np.einsum("ij,ij->i", s, eps) - self.state.omega * Y
        damc = self._damc
        if damc.size:
            d = self.state.omega_c[damc]
            psi[damc] = (1.0 - d) * psi[damc] + d * self.residual_energy(eps[damc], damc)
        return psi

    def update_angles(self, eps: np.ndarray) -> None:
        """Set the current crack normal angle (rad) of damaged cells from strains eps (n,3)."""
        st = self.state
        _, c2, s2 = principal(self.effective(eps))
        phi = 0.5 * np.arctan2(s2, c2)
        st.angle[:] = np.where(st.omega > 0, phi, np.nan)

    def failed(self, residual: float = 1e-3) -> np.ndarray:
        """Mask of cells whose tensile strength is exhausted: f(kappa) <= residual * f_t."""
        st = self.state
        out = np.zeros(st.kappa.shape, bool)
        act = st.kappa > self.e0
        if np.any(act):
            i = np.flatnonzero(act)
            out[i] = self.softening(st.kappa[i], i) <= residual * self.f_t[i]
        return out

    def crushed(self, residual: float = 1e-3) -> np.ndarray:
        """Mask of cells whose shear (compressive) strength is exhausted: omega_c >= 1 - residual."""
        return self.state.omega_c >= 1.0 - residual

    def residual_strength(self) -> np.ndarray:
        """Current tensile strength per cell (Pa): f_t before initiation, f(kappa) after."""
        st = self.state
        out = self.f_t.copy()
        act = st.kappa > self.e0
        if np.any(act):
            i = np.flatnonzero(act)
            out[i] = self.softening(st.kappa[i], i)
        return out

    def damaged_count(self) -> int:
        """Number of cells with omega > 0 (or, with the compressive law, omega_c > 0)."""
        if self.compressive:
            return int(np.count_nonzero((self.state.omega > 0) | (self.state.omega_c > 0)))
        return int(np.count_nonzero(self.state.omega > 0))

    def reorder(self, idx) -> None:
        """Permute/select per-cell parameters and state (cells renumbered by a new mesh)."""
        for name in ("lam", "mu", "M", "Mt", "G_f", "h", "brittle", "f_t_nominal", "snapback", "f_t",
                     "h_max", "e0", "ef", "es", "Gh", "comp", "f_c_nominal", "phi_deg", "k_mc", "G_c", "nu_p",
                     "K", "Eb", "Q", "snapback_c", "f_c", "ec0", "q0", "ecf", "ecs", "Gch", "h_max_c"):
            setattr(self, name, np.asarray(getattr(self, name))[idx].copy())
        self.n_snapback = int(self.snapback.sum())
        self.n_snapback_c = int(self.snapback_c.sum())
        self._comp_idx = np.flatnonzero(self.comp)
        self.compressive = bool(self.comp.any())
        self.state = self.state.take(idx)
        self._sync_cache()

    def set_state(self, state: DamageState) -> None:
        """Install a (transferred or restored) per-cell state."""
        self.state = state
        self._sync_cache()


def band_width(area: np.ndarray) -> np.ndarray:
    """Crack-band width per triangle (m): sqrt(2 area), the leg of the equal right triangle."""
    return np.sqrt(2.0 * np.asarray(area, dtype=float))


def from_materials(materials: dict, cell_tag: np.ndarray, area: np.ndarray, law="linear",
                   snap_margin=0.05, h=None, warn=True) -> RotatingCrack:
    """Per-cell law from {tag: Material} and cell tags; polymer/no-f_t phases stay elastic."""
    cell_tag = np.asarray(cell_tag)
    n = cell_tag.size
    lam, mu, ft, G = np.zeros(n), np.zeros(n), np.full(n, np.inf), np.zeros(n)
    fc, phi, Gc = np.full(n, np.inf), np.full(n, 30.0), np.zeros(n)
    seen = np.zeros(n, bool)
    for tag, m in materials.items():
        sel = cell_tag == tag
        seen |= sel
        lam[sel], mu[sel] = m.lame
        if m.f_t is not None:
            if m.G_f is None:
                raise InputError(f"{m.name}.G_f", None, "a fracture energy (give G_f or K_IC)",
                                 "a phase with f_t needs G_f")
            ft[sel], G[sel] = m.f_t, m.G_f
        if getattr(m, "f_c", None) is not None:
            fc[sel], phi[sel], Gc[sel] = m.f_c, m.phi_deg, m.G_c
    if not np.all(seen):
        bad = sorted(set(np.unique(cell_tag[~seen]).tolist()))
        raise InputError("cell tags", bad, f"tags with a material: {sorted(materials)}")
    hh = band_width(area) if h is None else np.broadcast_to(h, (n,))
    comp = bool(np.isfinite(fc).any())
    return RotatingCrack(lam, mu, ft, G, hh, law=law, snap_margin=snap_margin, warn=warn,
                         f_c=fc if comp else None, phi_deg=phi, G_c=Gc if comp else None)


def _soften(law: str, q0, e0, e, ef_all, es_all, idx):
    """Softening curve q(e) (Pa) from q0 at e0: linear to zero at ef, or exponential with scale es."""
    if law == "linear":
        ef = ef_all[idx]
        return q0 * np.clip((ef - e) / (ef - e0), 0.0, 1.0)
    return q0 * np.exp(-np.maximum(e - e0, 0.0) / es_all[idx])


def _damage_of(kappa, idx, e0_all, modulus_all, soften):
    """Secant damage 1 - q(kappa) / (modulus kappa) on cells idx, 0 below e0, clipped to [0, 1]."""
    act = kappa > e0_all[idx]
    out = np.zeros_like(kappa)
    if np.any(act):
        k, ii = kappa[act], idx[act]
        out[act] = 1.0 - soften(k, ii) / (modulus_all[ii] * k)
    return np.clip(out, 0.0, 1.0)
