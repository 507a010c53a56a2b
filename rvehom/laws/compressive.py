"""Optional compressive (shear) failure composed with the tensile law (docs/compression.md).

Off unless f_c is given per cell:

* initiation: Mohr-Coulomb (eq 19) on the principal values of the effective stress, in-plane
  s_a >= s_b and the plane-strain out-of-plane s33 = nu (s11 + s22) (exact for the undamaged
  plane-strain cell): sigma_1 = max(s_a, s33), sigma_3 = min(s_b, s33) (tension positive),
  tau = k sigma_1 - sigma_3 reaches f_c, k = (1 + sin phi)/(1 - sin phi). Uniaxial in-plane
  compression (s22 = 0, s33 = nu s11) fails at s11 = -f_c.
* equivalent strain e_c = tau / Eb (Eb = Mt = E/(1 - nu^2); e_c = |eps11| on that path),
  history kappa_c = max e_c, scalar shear damage d = omega_c(kappa_c);
* free energy psi = (1 - d) psi_t + d psi_r, psi_t the tensile law's energy, psi_r =
  K <tr eps>_-^2 / 2 (K = lambda + 2 mu/3): a crushed cell keeps its volumetric compression
  stiffness only; sigma = (1 - d) sigma_t + d K <tr eps>_- [1, 1, 0]; Y_d = psi_t - psi_r >= 0.
* softening, crack band: on the reference path (uniaxial in-plane compression strain
  eps = e [1, -lambda/M, 0]) Y_d = Q e^2/2, Q = Eb - K (2 mu/M)^2; 1 - d = f_c(kappa)/(Q kappa)
  with the tensile law's shapes and strength q0 = Q e_c0 (e_c0 = f_c/Eb), area G_c/h: the band
  dissipates G_c per unit length; snap-back handled as for tension (f_c reduced, counted).
* dissipation per step: D_c += Y_d dd, and, when the tensile damage grows in a partly crushed
  cell, D_c -= d (Y1 + Y2) d omega (the tensile law's grow step does that part).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .state import BOUND_MARGIN
from .tensile import BandParams, TensileParams


@dataclass(frozen=True)
class CompressiveParams(BandParams):
    """Frozen per-cell parameters of the compressive law (SI); inf/NaN where it is off."""

    law: str
    snap_margin: float
    comp: np.ndarray        # cells with a finite f_c
    f_c_nominal: np.ndarray
    f_c: np.ndarray         # snap-back reduced, Pa
    phi_deg: np.ndarray
    k_mc: np.ndarray        # (1 + sin phi)/(1 - sin phi)
    G_c: np.ndarray         # N/m
    nu_p: np.ndarray        # Poisson ratio: s33 = nu (s11 + s22)
    K: np.ndarray           # bulk modulus lambda + 2 mu / 3, Pa
    Eb: np.ndarray          # E/(1 - nu^2), Pa
    Q: np.ndarray           # reference-path modulus of Y_d, Pa
    snapback_c: np.ndarray
    ec0: np.ndarray
    q0: np.ndarray
    ecf: np.ndarray
    ecs: np.ndarray
    Gch: np.ndarray         # G_c / h, J/m^3
    h_max_c: np.ndarray     # m

    BAND = ("q0", "ec0", "ecf", "ecs", "Q")   # softening f_c(e) of the conjugate stress; d(kappa_c)

    @property
    def n_snapback_c(self) -> int:
        """Cells whose compressive strength is reduced by the snap-back rule."""
        return int(np.count_nonzero(self.snapback_c))

    @property
    def active(self) -> bool:
        """True when the law applies to any of these cells."""
        return bool(np.any(self.comp))


    def measure(self, s, idx):
        """tau = k sigma_1 - sigma_3 (Pa) of effective stresses s (m,3) on cells idx."""
        t11, t22, t12 = s[:, 0], s[:, 1], s[:, 2]
        mean = 0.5 * (t11 + t22)
        r = np.sqrt((0.5 * (t11 - t22)) ** 2 + t12 * t12)
        s33 = self.nu_p[idx] * (t11 + t22)
        s1 = np.maximum(mean + r, s33)
        s3 = np.minimum(mean - r, s33)
        return self.k_mc[idx] * s1 - s3

    def residual_energy(self, eps, idx):
        """psi_r = K <tr eps>_-^2 / 2 (J/m^3): the energy a crushed cell keeps (cells idx)."""
        tr = np.minimum(eps[:, 0] + eps[:, 1], 0.0)
        return 0.5 * self.K[idx] * tr * tr

    def info(self, omega_c) -> dict:
        """Summary of the compressive law on these cells (SI)."""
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
            "n_crushed": int(np.count_nonzero(omega_c[c] >= 1.0 - 1e-3)),
            "out_of_plane": "sigma33 = nu (s11 + s22) of the effective stress",
        }


def compressive_params(t: TensileParams, f_c, phi_deg, G_c, warn: bool = True) -> CompressiveParams:
    """Checked per-cell compressive parameters on the cells of t (f_c None/inf/NaN: off there)."""
    n = t.M.size

    def bc(a):
        return np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy()
    fc = np.full(n, np.inf) if f_c is None else bc(f_c)
    fc[~np.isfinite(fc)] = np.inf
    c = np.isfinite(fc)
    if np.any(c & ~(fc > 0)):
        raise InputError("f_c", "<= 0 for a cell", "> 0 Pa (or None: compression never fails)")
    phi = bc(phi_deg)
    if np.any(c & ~((phi > 0) & (phi < 90))):
        raise InputError("phi_deg", float(np.min(phi[c])), "(0, 90) deg")
    Gc = np.zeros(n) if G_c is None else bc(G_c)
    if np.any(c & ~(Gc > 0)):
        raise InputError("G_c", "missing or <= 0 for a cell with finite f_c", "> 0 N/m")
    if np.any(c & ~(t.h > 0)):
        raise InputError("crack band width h", "<= 0", "> 0 m")
    sp = np.sin(np.radians(np.where(c, phi, 30.0)))
    k_mc = (1.0 + sp) / (1.0 - sp)
    nu_p = t.lam / (2.0 * (t.lam + t.mu))
    K = t.lam + 2.0 * t.mu / 3.0
    Eb = t.Mt
    Q = Eb - K * (2.0 * t.mu / t.M) ** 2
    Gh = np.where(c, Gc / np.where(c, t.h, 1.0), 0.0)
    need = (1.0 + t.snap_margin) * Q * fc ** 2 / (2.0 * Eb ** 2)
    snap = c & (Gh < need)
    fce = fc.copy()
    fce[snap] = Eb[snap] * np.sqrt(2.0 * Gh[snap] / ((1.0 + t.snap_margin) * Q[snap]))
    ec0 = np.where(c, fce / Eb, np.inf)
    q0 = np.where(c, Q * ec0, 1.0)
    ecf = np.where(c, 2.0 * Gh / q0, np.inf)
    ecs = np.where(c, Gh / q0 - 0.5 * np.where(c, ec0, 0.0), np.inf)
    h_max_c = np.where(c, 2.0 * Gc * Eb ** 2 / (Q * np.where(c, fc, 1.0) ** 2), np.inf)
    p = CompressiveParams(t.law, t.snap_margin, c, fc, fce, np.where(c, phi, np.nan), k_mc, Gc, nu_p,
                          K, Eb, Q, snap, ec0, np.where(c, q0, np.inf), ecf, ecs, Gh, h_max_c)
    if warn and p.n_snapback_c:
        warnings.warn(
            f"crack band (compression): {p.n_snapback_c} cell(s) wider than h_max,c = 2 G_c Eb^2/(Q f_c^2) "
            f"(min {np.min(h_max_c[snap]):.3e} m, widest cell h {np.max(t.h[snap]):.3e} m): their "
            f"compressive strength is reduced (min {np.min(fce[snap]) / 1e6:.1f} MPa) so that G_c is still "
            f"dissipated; refine the mesh or raise G_c to avoid this", stacklevel=3)
    return p


def candidates(p: CompressiveParams, st, sig, buf) -> np.ndarray:
    """Cells whose Mohr-Coulomb bound k max(b, s33) - min(l, s33) >= tau reaches (1 - BOUND_MARGIN)
    x their threshold (b = max(s11, s22) + |s12| >= s_a, l = min(s11, s22) - |s12| <= s_b);
    buf: four scratch arrays of the cell count."""
    s11, s22, s12 = sig[:, 0], sig[:, 1], sig[:, 2]
    hi, lo, s33, a = buf
    np.abs(s12, out=a)
    np.maximum(s11, s22, out=hi)
    hi += a
    np.minimum(s11, s22, out=lo)
    lo -= a
    np.add(s11, s22, out=s33)
    s33 *= p.nu_p
    np.maximum(hi, s33, out=hi)
    hi *= p.k_mc
    np.minimum(lo, s33, out=lo)
    hi -= lo
    return np.flatnonzero(hi >= st.thr_c_lo)


def grow(p: CompressiveParams, st, eps, sig, cand, psi_t) -> None:
    """Advance kappa_c, omega_c and D_c of the candidate cells whose Mohr-Coulomb measure of the
    effective stress sig exceeds their threshold (in place on st); psi_t(eps, s, idx) is the
    tensile law's energy on cells idx."""
    if not cand.size:
        return
    tau = p.measure(sig[cand], cand)
    g = tau > st.thr_c[cand]
    if not g.any():
        return
    i, tau_i = cand[g], tau[g]
    e = tau_i / p.Eb[i]
    st.kappa_c[i] = e
    st.thr_c[i] = tau_i
    st.thr_c_lo[i] = tau_i * (1.0 - BOUND_MARGIN)
    old = st.omega_c[i]
    new = np.maximum(old, p.omega_of(e, i))
    dd = new - old
    if np.any(dd > 0):
        ei, si = eps[i], sig[i]
        Yd = np.maximum(psi_t(ei, si, i) - p.residual_energy(ei, i), 0.0)
        st.dc[i] += Yd * dd
    first = (old == 0) & (new > 0)
    st.omega_c[i] = new
    if first.any():
        st.crushed = np.union1d(st.crushed, i[first])


def crush(p: CompressiveParams, st, eps, sig) -> None:
    """sigma = (1 - d) sigma_t + d K <tr eps>_- [1, 1, 0] on the crushed cells (in place)."""
    damc = st.crushed
    d = st.omega_c[damc]
    pr = d * p.K[damc] * np.minimum(eps[damc, 0] + eps[damc, 1], 0.0)
    keep = 1.0 - d
    sig[damc, 0] = keep * sig[damc, 0] + pr
    sig[damc, 1] = keep * sig[damc, 1] + pr
    sig[damc, 2] *= keep
