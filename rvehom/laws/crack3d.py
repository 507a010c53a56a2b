"""The rotating-crack law on 3D cells (Voigt [11, 22, 33, 23, 13, 12], engineering shears). SI units.

One crack family per cell, written as a free energy (so the stress, the crack rotation and the
dissipation are consistent, as in 2D):

* effective stress s = C eps = lambda tr(eps) I + 2 mu eps; major principal value s1 and its
  direction n (eigen-decomposition of the 3x3 tensor on the cells that need it);
* psi = psi0 - omega Y1, Y1 = <s1>^2 / (2 M) (M = lambda + 2 mu); sigma = d psi / d eps =
  s - omega (<s1>/M) (lambda I + 2 mu n (x) n): the stiffness normal to the crack is degraded,
  the crack rotates with the principal axes, compression is untouched;
* initiation (eq 22) when s1 reaches f_t; softening, crack band and snap-back exactly as the 2D
  tensile law (rvehom.laws.tensile: the reference path, uniaxial strain normal to the crack,
  is the same in 3D, so D1(kappa) reaches G_f / h at full damage), with h the band width of the
  tetrahedron (band_width_3d: the cube root of 6 x its volume, the edge of the equal
  right-corner tetrahedron).

Limits (stated in docs/3d.md): one crack family (a fully damaged cell still carries stress
parallel to its crack plane), no compressive (Mohr-Coulomb) part in 3D; no discrete fracture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .state import BOUND_MARGIN, LawState
from .tensile import PhaseLaw, TensileParams, tensile_params

#: Voigt order of 3D tensors and the index pairs of its components
VOIGT3 = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def band_width_3d(volume: np.ndarray) -> np.ndarray:
    """Crack-band width per tetrahedron (m): (6 V)^(1/3), the leg of the equal right-corner tetrahedron."""
    return np.cbrt(6.0 * np.asarray(volume, dtype=float))


def tensor(s: np.ndarray) -> np.ndarray:
    """(n, 3, 3) symmetric tensors from stress-like Voigt (n, 6) (shears as tensor components)."""
    t = np.empty((s.shape[0], 3, 3))
    for k, (i, j) in enumerate(VOIGT3):
        t[:, i, j] = t[:, j, i] = s[:, k]
    return t


def principal3(s: np.ndarray):
    """Major principal value (n,) and its unit direction (n, 3) of stress-like Voigt (n, 6)."""
    w, v = np.linalg.eigh(tensor(s))
    return w[:, -1], v[:, :, -1]


@dataclass(frozen=True)
class CellLaw3D(PhaseLaw):
    """The 3D rotating-crack law on n tetrahedra (tensile parameters as the 2D law's)."""

    tensile: TensileParams
    has_compressive: bool = False

    def __post_init__(self):
        object.__setattr__(self, "_b", np.empty(self.n))

    @classmethod
    def build(cls, lam, mu, f_t, G_f, h, law: str = "linear", snap_margin: float = 0.05,
              warn: bool = True) -> "CellLaw3D":
        """The law from per-cell Lame constants (Pa), strength (Pa, inf = never cracks), fracture
        energy (N/m) and band width (m)."""
        return cls(tensile_params(lam, mu, f_t, G_f, h, law=law, snap_margin=snap_margin, warn=warn))

    def initial_state(self) -> LawState:
        """The virgin state."""
        t = self.tensile
        return LawState.virgin(t.M * t.e0, np.full(self.n, np.inf))

    def take(self, idx) -> "CellLaw3D":
        """The law of cells idx."""
        return CellLaw3D(self.tensile.take(idx))

    def with_strength(self, f_t, warn: bool = True) -> "CellLaw3D":
        """The same law with the nominal tensile strength per cell replaced (Pa; inf = elastic)."""
        t = self.tensile
        ft = np.broadcast_to(np.asarray(f_t, dtype=float), (self.n,)).copy()
        ft[~(t.G_f > 0)] = np.inf
        return CellLaw3D(tensile_params(t.lam, t.mu, ft, np.where(t.G_f > 0, t.G_f, 1.0), t.h, t.law,
                                        t.snap_margin, warn=warn))

    def effective(self, eps: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Undamaged stress s = C eps (n, 6) Pa from Voigt strain eps (n, 6), engineering shears."""
        s = np.empty_like(eps) if out is None else out
        lam, mu = self.tensile.lam, self.tensile.mu
        tr = eps[:, 0] + eps[:, 1] + eps[:, 2]
        for k in range(3):
            s[:, k] = lam * tr + 2.0 * mu * eps[:, k]
        for k in range(3, 6):
            s[:, k] = mu * eps[:, k]
        return s

    def stiffness(self) -> np.ndarray:
        """Undamaged Voigt stiffness per cell (n, 6, 6), Pa."""
        lam, mu = self.tensile.lam, self.tensile.mu
        C = np.zeros((self.n, 6, 6))
        for i in range(3):
            for j in range(3):
                C[:, i, j] = lam
            C[:, i, i] += 2.0 * mu
            C[:, i + 3, i + 3] = mu
        return C

    def _degrade(self, sig, st, dam) -> None:
        """sigma -= omega (<s1>/M) (lambda I + 2 mu n n) on the damaged cells (in place)."""
        s1, n = principal3(sig[dam])
        t = self.tensile
        a = st.omega[dam] * np.maximum(s1, 0.0) / t.M[dam]
        lam, mu = t.lam[dam], t.mu[dam]
        for k, (i, j) in enumerate(VOIGT3):
            nn = n[:, i] * n[:, j]
            sig[dam, k] -= a * ((lam if i == j else 0.0) + 2.0 * mu * nn)

    def update(self, eps: np.ndarray, state: LawState, out: np.ndarray | None = None,
               inplace: bool = False) -> tuple[np.ndarray, LawState]:
        """Stress (n, 6) Pa at strains eps (n, 6) and the state after this increment (pure unless
        inplace, as the 2D law)."""
        if eps.shape[0] != self.n:
            raise InputError("strain", f"{eps.shape[0]} cells", f"{self.n} cells (one row per cell)")
        sig = self.effective(eps, out)
        # Gershgorin bound of s1 on every cell: max_i (s_ii + sum_j |s_ij|); exact s1 on candidates
        b = self._b
        ax, ay, az = np.abs(sig[:, 3]), np.abs(sig[:, 4]), np.abs(sig[:, 5])
        np.maximum(np.maximum(sig[:, 0] + ay + az, sig[:, 1] + ax + az), sig[:, 2] + ax + ay, out=b)
        return self.update_candidates(sig, np.flatnonzero(b >= state.thr_lo), state, inplace)

    def update_candidates(self, sig: np.ndarray, j: np.ndarray, state: LawState,
                          inplace: bool = False) -> tuple[np.ndarray, LawState]:
        """The rest of `update` from the effective stress sig = C eps (n, 6, changed in place) and
        the cells j whose Gershgorin bound reached their lower threshold (a compiled pass may
        compute both: rvehom.gather3d)."""
        st = state
        if j.size:
            s1, n = principal3(sig[j])
            g = s1 > st.thr[j]
            if g.any():
                st = st if inplace else st.copy()
                i = j[g]
                t = self.tensile
                e = np.maximum(s1[g], 0.0) / t.M[i]
                st.kappa[i] = e
                st.thr[i] = s1[g]
                st.thr_lo[i] = s1[g] * (1.0 - BOUND_MARGIN)
                new = np.maximum(st.omega[i], t.omega_of(e, i))
                first = st.omega[i] == 0
                st.omega[i] = new
                if first.any():
                    nf = n[g][first]
                    st.angle0[i[first]] = np.arctan2(nf[:, 1], nf[:, 0])
                    st.damaged = np.union1d(st.damaged, i[first])
        if st.damaged.size:
            self._degrade(sig, st, st.damaged)
        return sig, st

    def stress(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Stress (n, 6) Pa on a frozen state (no history growth)."""
        sig = self.effective(eps)
        if state.damaged.size:
            self._degrade(sig, state, state.damaged)
        return sig

    def energy_density(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Recoverable energy psi = 1/2 eps.C.eps - omega <s1>^2/(2M) (J/m^3)."""
        s = self.effective(eps, np.empty_like(eps))
        psi = 0.5 * np.einsum("ij,ij->i", s, eps)
        dam = state.damaged
        if dam.size:
            s1, _ = principal3(s[dam])
            psi[dam] -= state.omega[dam] * np.maximum(s1, 0.0) ** 2 / (2.0 * self.tensile.M[dam])
        return psi

    def dissipation_density(self, state: LawState) -> np.ndarray:
        """Dissipated energy per unit volume (J/m^3): the closed form D1(kappa)."""
        return self.tensile.reference_dissipation(state.kappa)

    def damaged_count(self, state: LawState) -> int:
        """Cells with omega > 0."""
        return int(np.count_nonzero(state.omega > 0))

    def crack_angles(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Azimuth of the current crack normal in the x-y plane per cell (rad), NaN undamaged."""
        out = np.full(self.n, np.nan)
        dam = state.damaged
        if dam.size:
            _, n = principal3(self.effective(np.ascontiguousarray(eps))[dam])
            out[dam] = np.arctan2(n[:, 1], n[:, 0])
        return out

    def info(self, state: LawState) -> dict:
        """Summary for result files (this rank's cells)."""
        return {**self.tensile.info(), "dimension": 3, "crack_families": 1}


def from_materials_3d(materials: dict, cell_tag: np.ndarray, volume: np.ndarray, law: str = "linear",
                      snap_margin: float = 0.05, h=None, warn: bool = True) -> CellLaw3D:
    """Per-cell 3D law from {tag: Material} and cell tags (phases without f_t stay elastic); a
    phase with a compressive strength f_c is refused (no Mohr-Coulomb part in 3D)."""
    cell_tag = np.asarray(cell_tag)
    n = cell_tag.size
    lam, mu, ft, G = np.zeros(n), np.zeros(n), np.full(n, np.inf), np.zeros(n)
    seen = np.zeros(n, bool)
    for tag, m in materials.items():
        sel = cell_tag == tag
        seen |= sel
        if m.f_c is not None:
            raise InputError(f"{m.name}.f_c", m.f_c, "None for a 3D cell", "the compressive law is 2D only")
        if getattr(m, "f_t_weibull_m", None) is not None:
            raise InputError(f"{m.name}.f_t_weibull_m", m.f_t_weibull_m, "none for a 3D cell",
                             "the per-tile strength scatter is 2D only")
        lam[sel], mu[sel] = m.lame
        if m.f_t is not None:
            if m.G_f is None:
                raise InputError(f"{m.name}.G_f", None, "a fracture energy (give G_f or K_IC)")
            ft[sel], G[sel] = m.f_t, m.G_f
    if not np.all(seen):
        raise InputError("cell tags", sorted(set(np.unique(cell_tag[~seen]).tolist())),
                         f"tags with a material: {sorted(materials)}")
    hh = band_width_3d(volume) if h is None else np.broadcast_to(np.asarray(h, float), (n,))
    return CellLaw3D.build(lam, mu, ft, G, hh, law=law, snap_margin=snap_margin, warn=warn)
