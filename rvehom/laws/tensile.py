"""Rankine initiation + rotating-crack softening: per-cell parameters and their growth step.

The law (one value per cell, plane strain, isotropic phases), written as a free energy so
that the stress, the rotation of the crack and the dissipated energy are consistent:

* effective (undamaged) stress s = C eps, principal values s1 >= s2, major direction n,
  minor principal strain e2 (closed-form 2x2 eigen-decomposition; when the principal
  values are equal the direction is undefined and n = e_x is used: the stress stays
  continuous because the damage terms depend on principal values only);
* split of the elastic energy in principal axes (M = lambda + 2 mu, the constrained
  modulus, Mt = (M^2 - lambda^2)/M the modulus left across a fully open crack):
      psi0 = 1/2 eps.C.eps = Y1 + Y2 + Yc,   Y1 = <s1>^2/(2M),  Y2 = Mt <e2>^2/2
  (Yc is the compressive remainder), and the damaged energy psi = psi0 - omega (Y1 + Y2),
  so sigma = d psi/d eps gives, in the principal frame, sigma_nn = (1 - omega) s1 (eq 23:
  the stiffness is degraded along the major principal direction, and the crack rotates with
  the principal axes); the second term degrades the tangential stiffness when that direction
  is stretched too, so a fully damaged cell carries no tension in any direction but keeps its
  full stiffness in compression (crack closure: <.> are positive parts).
* initiation (eq 22): s1 reaches f_t, i.e. the equivalent strain e = <s1>/M reaches
  e0 = f_t/M; history kappa = max_t e.
* softening: on the reference path (uniaxial strain normal to the crack, s1 = M e, e2 = 0)
  the normal stress is f(kappa): linear f = f_t (ef - e)/(ef - e0) or exponential
  f = f_t exp(-(e - e0)/es), i.e. omega = 1 - f/(M kappa). The area under f is G_f / h
  (crack band, Bazant-Oh) with h the cell's band width: ef = 2 G_f/(h f_t),
  es = G_f/(h f_t) - e0/2. The dissipated energy per unit volume on that path is the closed
  form D1 = f_t e0/2 + int_e0^kappa f - kappa f/2 (exactly G_f/h at full damage); the part
  due to Y2 (biaxial tension) is accumulated incrementally, D2 += Y2 d omega.
* snap-back: the band needs ef > e0, i.e. h < h_max = 2 M G_f / f_t^2. Cells with
  h >= h_max/(1 + snap_margin) get their strength reduced to
  f_t,eff = sqrt(2 M G_f / (h (1 + snap_margin))) so that ef = (1 + margin) e0 (G_f per
  crack length is kept, the cell's strength drops); counted (`n_snapback`) and warned about.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, check_range
from .state import BOUND_MARGIN, take_arrays

LAWS = ("linear", "exponential")


def soften(law: str, q0, e0, e, ef, es):
    """Softening curve q(e) (Pa) from q0 at e0: linear to zero at ef, or exponential with scale es."""
    if law == "linear":
        return q0 * np.clip((ef - e) / (ef - e0), 0.0, 1.0)
    return q0 * np.exp(-np.maximum(e - e0, 0.0) / es)


def secant_damage(kappa, idx, e0_all, modulus_all, softening):
    """Secant damage 1 - q(kappa) / (modulus kappa) on cells idx, 0 below e0, clipped to [0, 1];
    softening(k, ii) is the band's conjugate stress q at equivalent strain k of cells ii."""
    act = kappa > e0_all[idx]
    out = np.zeros_like(kappa)
    if np.any(act):
        k, ii = kappa[act], idx[act]
        out[act] = 1.0 - softening(k, ii) / (modulus_all[ii] * k)
    return np.clip(out, 0.0, 1.0)


class BandParams:
    """Per-cell crack-band softening shared by the tensile and compressive parameters: the class
    names its fields of strength q0, onset e0, linear end ef, exponential scale es and modulus."""

    BAND: tuple = ()

    def take(self, idx):
        """The parameters of cells idx."""
        return take_arrays(self, idx)

    def softening(self, e, idx):
        """The band's conjugate stress q(e) (Pa) at equivalent strain e >= e0 (cells idx)."""
        q0, e0, ef, es, _ = (getattr(self, n) for n in self.BAND)
        return soften(self.law, q0[idx], e0[idx], e, ef[idx], es[idx])

    def omega_of(self, kappa, idx):
        """Damage of cells idx (index array) at history kappa: 0 below e0, 1 when fully softened."""
        _, e0, _, _, modulus = (getattr(self, n) for n in self.BAND)
        return secant_damage(kappa, np.asarray(idx), e0, modulus, self.softening)


@dataclass(frozen=True)
class TensileParams(BandParams):
    """Frozen per-cell parameters of the tensile law (SI). Arrays of one value per cell."""

    law: str
    snap_margin: float
    lam: np.ndarray
    mu: np.ndarray
    M: np.ndarray           # constrained modulus lambda + 2 mu, Pa
    Mt: np.ndarray          # (M^2 - lambda^2)/M, Pa
    G_f: np.ndarray         # N/m
    h: np.ndarray           # crack-band width, m
    brittle: np.ndarray     # finite f_t and G_f > 0
    f_t_nominal: np.ndarray # Pa, inf where the cell never cracks
    f_t: np.ndarray         # effective strength (snap-back reduced), Pa
    snapback: np.ndarray    # cells whose strength was reduced
    h_max: np.ndarray       # 2 M G_f / f_t_nominal^2, m
    e0: np.ndarray          # onset strain, inf where never cracks
    ef: np.ndarray          # linear softening end strain
    es: np.ndarray          # exponential softening scale
    Gh: np.ndarray          # G_f / h, J/m^3

    BAND = ("f_t", "e0", "ef", "es", "M")   # softening f(e) of the normal stress; omega(kappa)

    @property
    def n_snapback(self) -> int:
        """Cells whose strength is reduced by the snap-back rule."""
        return int(np.count_nonzero(self.snapback))


    def reference_dissipation(self, k):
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

    def info(self) -> dict:
        """Summary for result files: law, snap-back count and limits (this rank's cells)."""
        b = self.brittle
        return {
            "law": self.law, "snap_margin": self.snap_margin, "n_brittle_cells": int(b.sum()),
            "n_snapback": self.n_snapback,
            "h_max_min_m": float(np.min(self.h_max[b])) if b.any() else None,
            "f_t_eff_min_Pa": float(np.min(self.f_t[b])) if b.any() else None,
            "h_range_m": [float(np.min(self.h[b])), float(np.max(self.h[b]))] if b.any() else None,
        }


class PhaseLaw:
    """Per-cell elastic constants of a law built on TensileParams (its `tensile` field)."""

    tensile: TensileParams

    @property
    def n(self) -> int:
        """Number of cells."""
        return self.tensile.M.size

    @property
    def lam(self) -> np.ndarray:
        """Lame lambda per cell, Pa."""
        return self.tensile.lam

    @property
    def mu(self) -> np.ndarray:
        """Shear modulus per cell, Pa."""
        return self.tensile.mu

    def failed(self, state, residual: float = 1e-3, candidates=None) -> np.ndarray:
        """Mask of cells whose tensile strength is exhausted: f(kappa) <= residual * f_t.
        candidates: cell indices that can have failed (e.g. the damaged ones, state.damaged:
        f(kappa) <= residual f_t < M kappa means omega > 0), or None: all cells."""
        out = np.zeros(self.n, bool)
        if candidates is None:
            act = state.kappa > self.tensile.e0
            i = np.flatnonzero(act) if np.any(act) else None
        else:
            c = np.asarray(candidates, np.int64)
            i = c[state.kappa[c] > self.tensile.e0[c]] if c.size else None
        if i is not None and i.size:
            out[i] = self.tensile.softening(state.kappa[i], i) <= residual * self.tensile.f_t[i]
        return out



def tensile_params(lam, mu, f_t, G_f, h, law: str = "linear", snap_margin: float = 0.05,
                   warn: bool = True) -> TensileParams:
    """Checked per-cell tensile parameters; warns (once) about snap-back-reduced cells."""
    if law not in LAWS:
        raise InputError("softening law", law, f"one of {LAWS}")
    snap_margin = check_range("snap_margin", snap_margin, 0.0, None, lo_open=True)
    n = len(np.atleast_1d(lam))

    def bc(a):
        return np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy()
    lam, mu = bc(lam), bc(mu)
    M = lam + 2.0 * mu
    Mt = (M ** 2 - lam ** 2) / M
    ft = bc(f_t)
    ft[~np.isfinite(ft)] = np.inf
    G_f, h = bc(G_f), bc(h)
    brittle = np.isfinite(ft)
    if np.any(brittle & ~(G_f > 0)):
        raise InputError("G_f", "missing or <= 0 for a cell with finite f_t", "> 0 N/m")
    if np.any(brittle & ~(h > 0)):
        raise InputError("crack band width h", "<= 0", "> 0 m")
    b = brittle
    Gh = np.where(b, G_f / np.where(b, h, 1.0), 0.0)                  # G_f/h, J/m^3
    need = (1.0 + snap_margin) * ft ** 2 / (2.0 * M)                  # min G_f/h without snap-back
    snap = b & (Gh < need)
    fte = ft.copy()
    fte[snap] = np.sqrt(2.0 * M[snap] * Gh[snap] / (1.0 + snap_margin))
    h_max = np.where(b, 2.0 * M * G_f / np.where(b, ft, 1.0) ** 2, np.inf)
    e0 = np.where(b, fte / M, np.inf)
    ftb = np.where(b, fte, 1.0)
    ef = np.where(b, 2.0 * Gh / ftb, np.inf)                          # linear: zero-stress strain
    es = np.where(b, Gh / ftb - 0.5 * np.where(b, e0, 0.0), np.inf)   # exponential scale
    p = TensileParams(law, snap_margin, lam, mu, M, Mt, G_f, h, brittle, ft.copy(), fte, snap,
                      h_max, e0, ef, es, Gh)
    if warn and p.n_snapback:
        warnings.warn(
            f"crack band: {p.n_snapback} cell(s) wider than h_max = 2 M G_f / f_t^2 "
            f"(min {np.min(h_max[snap]):.3e} m, widest cell h {np.max(h[snap]):.3e} m): "
            f"their strength is reduced to f_t,eff = sqrt(2 M G_f / (h (1+{snap_margin}))) "
            f"(min {np.min(fte[snap]) / 1e6:.1f} MPa) so that G_f is still dissipated; refine the "
            f"mesh to avoid this", stacklevel=3)
    return p


def principal(t: np.ndarray):
    """Major principal value, cos(2 phi), sin(2 phi) of Voigt (n,3) tensors; stress-like shear.

    phi is the angle of the major principal direction from x. When both principal values
    are equal the direction is undefined and phi = 0 is returned.
    """
    a = np.asarray(t)
    d = 0.5 * (a[:, 0] - a[:, 1])
    s = a[:, 2]
    r = np.sqrt(d * d + s * s)
    ok = r > 1e-14 * (np.abs(a[:, 0]) + np.abs(a[:, 1]) + np.abs(s)) + 1e-300
    inv = np.divide(1.0, r, out=np.zeros_like(r), where=ok)
    c2 = np.where(ok, d * inv, 1.0)
    s2 = s * inv
    return 0.5 * (a[:, 0] + a[:, 1]) + r, c2, s2


def split(p: TensileParams, s, idx):
    """cos 2phi, sin 2phi, <s1>, <e2> of effective stresses s (m,3) that belong to cells idx."""
    s1, c2, sn2 = principal(s)
    s1p = np.maximum(s1, 0.0)
    M, lam = p.M[idx], p.lam[idx]
    smin = s[:, 0] + s[:, 1] - s1
    e2p = np.maximum((M * smin - lam * s1) / (M * M - lam * lam), 0.0)
    return c2, sn2, s1p, e2p


def driving_force(p: TensileParams, s1p, e2p, idx):
    """Y1 + Y2 = <s1>^2/(2M) + Mt <e2>^2/2 (J/m^3) of cells idx."""
    return s1p * s1p / (2.0 * p.M[idx]) + 0.5 * p.Mt[idx] * e2p * e2p


def grow(p: TensileParams, st, sig, i, omega_c=None) -> None:
    """Advance kappa, omega, D2 (and the crushed cells' D_c) of cells i whose s1 exceeds
    their threshold; sig holds the effective stresses. In place on the state st."""
    c2, sn2, s1p, e2p = split(p, sig[i], i)
    e = s1p / p.M[i]
    st.kappa[i] = e
    st.thr[i] = s1p
    st.thr_lo[i] = s1p * (1.0 - BOUND_MARGIN)
    new = np.maximum(st.omega[i], p.omega_of(e, i))
    first = st.omega[i] == 0
    st.d2[i] += 0.5 * p.Mt[i] * e2p ** 2 * (new - st.omega[i])
    if omega_c is not None:      # tensile terms are scaled by (1 - d) in a partly crushed cell
        st.dc[i] -= omega_c[i] * driving_force(p, s1p, e2p, i) * (new - st.omega[i])
    st.omega[i] = new
    if first.any():
        st.angle0[i[first]] = 0.5 * np.arctan2(sn2[first], c2[first])
        st.damaged = np.union1d(st.damaged, i[first])


def degrade(p: TensileParams, st, sig, dam) -> None:
    """Apply the tensile damage of cells dam to their effective stresses sig (in place)."""
    c, sn, s1p, e2p = split(p, sig[dam], dam)
    lam, mu, om = p.lam[dam], p.mu[dam], st.omega[dam]
    a = om * s1p / p.M[dam]
    b = 0.5 * om * p.Mt[dam] * e2p
    sig[dam, 0] -= a * (lam + mu * (1.0 + c)) + b * (1.0 - c)
    sig[dam, 1] -= a * (lam + mu * (1.0 - c)) + b * (1.0 + c)
    sig[dam, 2] -= (a * mu - b) * sn

