"""CellLaw: the tensile rotating-crack law composed with the optional compressive damage.

One update for every cell of a rank, vectorised numpy: effective stress s = C eps (written in
place), the history grows only on cells whose cheap bound reaches their threshold (the
elastic fast path: the exact principal stress is evaluated on those cells only), then the
damage is applied to the damaged / crushed cells. The update is pure by default (the state
passed in is not modified: it is copied on the first growth), or in place for the explicit
step. Parameters are frozen and `take`n by cell index like the state.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from . import compressive as comp_law
from . import tensile as ten_law
from .compressive import CompressiveParams, compressive_params
from .state import LawState
from .tensile import PhaseLaw, TensileParams, principal, tensile_params

__all__ = ["CellLaw", "band_width", "from_materials", "principal"]


class _Scratch:
    """Work arrays of the update, sized to the cell count (not state: reused across calls)."""

    def __init__(self, n: int):
        self.b1, self.b2, self.bm = np.empty(n), np.empty(n), np.empty(n, bool)
        self.cb = np.empty((4, n))


@dataclass(frozen=True)
class CellLaw(PhaseLaw):
    """The composed law on n cells: tensile and compressive parameters (the compressive law is
    off on cells without f_c, and skipped entirely when no cell has one)."""

    tensile: TensileParams
    compressive: CompressiveParams

    def __post_init__(self):
        t = self.tensile
        # one phase on these cells: C eps with scalar moduli (same products, less memory traffic)
        uni = self.n > 0 and bool(np.all(t.lam == t.lam[0]) and np.all(t.mu == t.mu[0]))
        object.__setattr__(self, "uniform", (float(t.M[0]), float(t.lam[0]), float(t.mu[0])) if uni else None)
        object.__setattr__(self, "has_compressive", self.compressive.active)
        object.__setattr__(self, "_scratch", _Scratch(self.n))

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, lam, mu, f_t, G_f, h, law: str = "linear", snap_margin: float = 0.05, warn: bool = True,
              f_c=None, phi_deg=30.0, G_c=None) -> "CellLaw":
        """The law from per-cell Lame constants (Pa), tensile strength (Pa, inf = never cracks),
        fracture energy (N/m), band width (m) and, optionally, compressive strength f_c (Pa, inf =
        never fails), friction angle (deg) and crushing energy G_c (N/m)."""
        t = tensile_params(lam, mu, f_t, G_f, h, law=law, snap_margin=snap_margin, warn=warn)
        return cls(t, compressive_params(t, f_c, phi_deg, G_c, warn=warn))

    def initial_state(self) -> LawState:
        """The virgin state of these cells."""
        t = self.tensile
        thr = t.M * t.e0
        c = self.compressive
        thr_c = np.where(c.comp, c.Eb * c.ec0, np.inf)
        return LawState.virgin(thr, thr_c)

    def take(self, idx) -> "CellLaw":
        """The law of cells idx (in that order)."""
        return CellLaw(self.tensile.take(idx), self.compressive.take(idx))

    def with_strength(self, f_t, warn: bool = True) -> "CellLaw":
        """The same law with the nominal tensile strength per cell replaced (Pa; inf = elastic);
        cells without a fracture energy stay elastic."""
        t = self.tensile
        ft = np.broadcast_to(np.asarray(f_t, dtype=float), (self.n,)).copy()
        ft[~(t.G_f > 0)] = np.inf
        tp = tensile_params(t.lam, t.mu, ft, np.where(t.G_f > 0, t.G_f, 1.0), t.h, t.law, t.snap_margin,
                            warn=warn)
        return CellLaw(tp, self.compressive)

    # ------------------------------------------------------------------ update
    def effective(self, eps: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Undamaged stress s = C eps (n,3) Pa from Voigt strain eps (n,3) with gamma12."""
        s = np.empty_like(eps) if out is None else out
        b1 = self._scratch.b1 if s.shape[0] == self.n else np.empty(s.shape[0])
        M, lam, mu = (self.tensile.M, self.tensile.lam, self.tensile.mu) if self.uniform is None \
            else self.uniform
        e11, e22, g = eps[:, 0], eps[:, 1], eps[:, 2]
        s11, s22, s12 = s[:, 0], s[:, 1], s[:, 2]
        np.multiply(M, e11, out=s11)             # written in place: no temporaries
        np.multiply(lam, e22, out=b1)
        s11 += b1
        np.multiply(lam, e11, out=s22)
        np.multiply(M, e22, out=b1)
        s22 += b1
        np.multiply(mu, g, out=s12)
        return s

    def stiffness(self) -> np.ndarray:
        """Undamaged plane-strain Voigt stiffness per cell (n, 3, 3), Pa."""
        lam, mu = self.tensile.lam, self.tensile.mu
        C = np.zeros((self.n, 3, 3))
        C[:, 0, 0] = C[:, 1, 1] = lam + 2 * mu
        C[:, 0, 1] = C[:, 1, 0] = lam
        C[:, 2, 2] = mu
        return C

    def update(self, eps: np.ndarray, state: LawState, out: np.ndarray | None = None,
               inplace: bool = False) -> tuple[np.ndarray, LawState]:
        """Stress (n,3) Pa at strains eps (n,3) and the state after this strain increment.

        inplace=False: `state` is not modified (copied on the first growth; the same object is
        returned when nothing grew). inplace=True: the history advances in `state`. For speed in
        the explicit step pass eps and out as transposed views of (3, n) component-major buffers.
        """
        if eps.shape[0] != self.n:
            raise InputError("strain", f"{eps.shape[0]} cells", f"{self.n} cells (one row per cell)")
        sig = self.effective(eps, out)
        st = state
        j = self._tensile_candidates(sig, st)
        if j.size:
            t11, t22, t12 = sig[j, 0], sig[j, 1], sig[j, 2]
            r = t11 - t22
            r *= 0.5
            r *= r
            r += t12 * t12
            np.sqrt(r, out=r)
            s1 = t11 + t22
            s1 *= 0.5
            s1 += r
            grow = s1 > st.thr[j]
            if grow.any():
                st = st if inplace else st.copy()
                ten_law.grow(self.tensile, st, sig, j[grow], st.omega_c if self.has_compressive else None)
        c = self.compressive
        if self.has_compressive:
            cand = self._compressive_candidates(sig, st)
            if cand.size:
                if not inplace and st is state:
                    st = st.copy()
                comp_law.grow(c, st, eps, sig, cand, _psi_t_of(self, st))
        if st.damaged.size:
            ten_law.degrade(self.tensile, st, sig, st.damaged)
        if self.has_compressive and st.crushed.size:
            comp_law.crush(c, st, eps, sig)
        return sig, st

    def stress(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Stress (n,3) Pa at strains eps on a frozen state (no history growth)."""
        sig = self.effective(eps)
        if state.damaged.size:
            ten_law.degrade(self.tensile, state, sig, state.damaged)
        if self.has_compressive and state.crushed.size:
            comp_law.crush(self.compressive, state, eps, sig)
        return sig

    def _tensile_candidates(self, sig, st) -> np.ndarray:
        """Cells whose bound max(s11, s22) + |s12| >= s1 reaches their threshold (fast path)."""
        sc = self._scratch
        if sig.shape[0] != sc.b1.shape[0]:
            raise InputError("stress buffer", f"{sig.shape[0]} cells", f"{sc.b1.shape[0]} cells")
        np.maximum(sig[:, 0], sig[:, 1], out=sc.b1)
        np.abs(sig[:, 2], out=sc.b2)
        sc.b1 += sc.b2
        cand = np.greater_equal(sc.b1, st.thr_lo, out=sc.bm)
        return np.flatnonzero(cand) if cand.any() else np.zeros(0, np.int64)

    def _compressive_candidates(self, sig, st) -> np.ndarray:
        """Cells whose Mohr-Coulomb bound reaches their threshold (fast path)."""
        return comp_law.candidates(self.compressive, st, sig, self._scratch.cb)

    # ------------------------------------------------------------------ energies and measures
    def energy_density(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Recoverable (elastic) energy per unit volume psi(eps, state), J/m^3."""
        s = self.effective(eps, np.empty_like(eps))
        idx = np.arange(self.n)
        _, _, s1p, e2p = ten_law.split(self.tensile, s, idx)
        Y = ten_law.driving_force(self.tensile, s1p, e2p, idx)
        psi = 0.5 * np.einsum("ij,ij->i", s, eps) - state.omega * Y
        c = self.compressive
        if self.has_compressive and state.crushed.size:
            damc = state.crushed
            d = state.omega_c[damc]
            psi[damc] = (1.0 - d) * psi[damc] + d * c.residual_energy(eps[damc], damc)
        return psi

    def dissipation_density(self, state: LawState) -> np.ndarray:
        """Energy dissipated per unit volume (J/m^3): closed form D1(kappa) + accumulated D2 (+ D_c)."""
        out = self.tensile.reference_dissipation(state.kappa) + state.d2
        if self.has_compressive:
            out = out + state.dc
        return out

    def crushed(self, state: LawState, residual: float = 1e-3) -> np.ndarray:
        """Mask of cells whose shear (compressive) strength is exhausted: omega_c >= 1 - residual."""
        return state.omega_c >= 1.0 - residual

    def damaged_count(self, state: LawState) -> int:
        """Cells with omega > 0 (or, with the compressive law, omega_c > 0)."""
        if self.has_compressive:
            return int(np.count_nonzero((state.omega > 0) | (state.omega_c > 0)))
        return int(np.count_nonzero(state.omega > 0))

    def crack_angles(self, eps: np.ndarray, state: LawState) -> np.ndarray:
        """Current crack normal angle per cell (rad) from strains eps: the major principal
        direction of the effective stress; NaN on undamaged cells."""
        _, c2, s2 = principal(self.effective(np.ascontiguousarray(eps)))
        return np.where(state.omega > 0, 0.5 * np.arctan2(s2, c2), np.nan)

    def info(self, state: LawState) -> dict:
        """Summary for result files (this rank's cells)."""
        d = self.tensile.info()
        if self.has_compressive:
            d["compressive"] = self.compressive.info(state.omega_c)
        return d


def _psi_t_of(law: CellLaw, st: LawState):
    """The tensile-law energy psi_t(eps, s, idx) (J/m^3) on the state st (its current omega)."""
    def psi_t(eps, s, idx):
        _, _, s1p, e2p = ten_law.split(law.tensile, s, idx)
        Y = ten_law.driving_force(law.tensile, s1p, e2p, idx)
        return 0.5 * np.einsum("ij,ij->i", s, eps) - st.omega[idx] * Y
    return psi_t


def band_width(area: np.ndarray) -> np.ndarray:
    """Crack-band width per triangle (m): sqrt(2 area), the leg of the equal right triangle."""
    return np.sqrt(2.0 * np.asarray(area, dtype=float))


def from_materials(materials: dict, cell_tag: np.ndarray, area: np.ndarray, law: str = "linear",
                   snap_margin: float = 0.05, h=None, warn: bool = True, f_t=None) -> CellLaw:
    """Per-cell law from {tag: Material} and cell tags; phases without f_t stay elastic, the
    compressive law is on for phases with f_c. h: band width per cell (default band_width(area)).
    f_t: nominal tensile strength per cell (Pa) of the phases with f_t, the per-tile field of
    rvehom.laws.scatter (required when a phase has f_t_weibull_m; see local_strength)."""
    cell_tag = np.asarray(cell_tag)
    n = cell_tag.size
    lam, mu, ft, G = np.zeros(n), np.zeros(n), np.full(n, np.inf), np.zeros(n)
    fc, phi, Gc = np.full(n, np.inf), np.full(n, 30.0), np.zeros(n)
    seen = np.zeros(n, bool)
    scattered = [m.name for m in materials.values() if getattr(m, "f_t_weibull_m", None) is not None]
    if scattered and f_t is None:
        raise InputError("strength field", None, "a per-cell f_t from rvehom.laws.scatter.local_strength",
                         f"{scattered} scatter(s) per tile (f_t_weibull_m): the tiles need the mesh")
    if f_t is not None:
        f_t = np.broadcast_to(np.asarray(f_t, float), (n,))
    for tag, m in materials.items():
        sel = cell_tag == tag
        seen |= sel
        lam[sel], mu[sel] = m.lame
        if m.f_t is not None:
            if m.G_f is None:
                raise InputError(f"{m.name}.G_f", None, "a fracture energy (give G_f or K_IC)",
                                 "a phase with f_t needs G_f")
            ft[sel], G[sel] = (m.f_t if f_t is None else f_t[sel]), m.G_f
        if m.f_c is not None:
            fc[sel], phi[sel], Gc[sel] = m.f_c, m.phi_deg, m.G_c
    if not np.all(seen):
        bad = sorted(set(np.unique(cell_tag[~seen]).tolist()))
        raise InputError("cell tags", bad, f"tags with a material: {sorted(materials)}")
    hh = band_width(area) if h is None else np.broadcast_to(np.asarray(h, float), (n,))
    return CellLaw.build(lam, mu, ft, G, hh, law=law, snap_margin=snap_margin, warn=warn, f_c=fc,
                         phi_deg=phi, G_c=Gc)


def law_fields(law: CellLaw) -> dict[str, np.ndarray]:
    """Every per-cell parameter array of the law by a flat name (gathering across ranks)."""
    out = {}
    for part, p in (("tensile", law.tensile), ("compressive", law.compressive)):
        out.update({f"{part}.{f.name}": getattr(p, f.name) for f in dataclasses.fields(p)
                    if isinstance(getattr(p, f.name), np.ndarray)})
    return out


def law_from_fields(law: CellLaw, fields: dict[str, np.ndarray]) -> CellLaw:
    """A law like `law` (same scalar settings) with the per-cell arrays of law_fields replaced."""
    parts = {}
    for part, p in (("tensile", law.tensile), ("compressive", law.compressive)):
        parts[part] = dataclasses.replace(p, **{k.split(".", 1)[1]: np.asarray(v) for k, v in fields.items()
                                                if k.startswith(part + ".")})
    return CellLaw(parts["tensile"], parts["compressive"])
