"""Reference values for a two-phase cell: rule of mixtures, Voigt, Reuss, Hashin-Shtrikman
and the exact laminate, in 2D (plane strain) and 3D. SI units (Pa).

2D: every function returns an ``Estimate`` with E, nu (the paper's eqs 14-15 applied to the
estimate's C11, C12, i.e. the same definition as the homogenised E*, nu*) and C (3x3 Voigt
[11, 22, 12], engineering shear) where a stiffness matrix is meaningful.
The plane-strain 2D bulk modulus is kappa = lambda + mu (sigma_11 + sigma_22 = 2 kappa
(eps_11 + eps_22)); an isotropic 2D stiffness has C11 = kappa + mu, C12 = kappa - mu, C66 = mu.

3D (``*_3d``, ``laminate_C3``): C is 6x6 Voigt [11, 22, 33, 23, 13, 12] with engineering
shear; E, nu are the 3D Young's modulus E1 and Poisson's ratio nu12 of the estimate (for an
isotropic C the isotropic E, nu). The 3D HS bounds are those on the bulk modulus K and the
shear modulus G of an isotropic two-phase composite (Hashin & Shtrikman 1963).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anisotropy3d import E_nu_from_KG, engineering_constants, isotropic_C3, isotropic_C3_from_KG
from .errors import InputError, check_range
from .materials import E_nu_from_C, Material, plane_strain_C


@dataclass(frozen=True)
class Estimate:
    """An effective-property estimate: E (Pa), nu, and C (3x3 Voigt, Pa) or None."""

    name: str
    E: float
    nu: float
    C: np.ndarray | None = None

    def to_dict(self) -> dict:
        """{'E': Pa, 'nu': -, 'C': 3x3 list or None} for result files."""
        return {"E": float(self.E), "nu": float(self.nu),
                "C": None if self.C is None else np.asarray(self.C).tolist()}


def _from_C(name: str, C) -> Estimate:
    """Estimate whose E, nu come from C11, C12 of C (eqs 14-15)."""
    C = np.asarray(C, float)
    E, nu = E_nu_from_C(C)
    return Estimate(name, E, nu, C)


def _vf(vf: float) -> float:
    """Validated ceramic volume fraction in [0, 1]."""
    return check_range("volume fraction", vf, 0.0, 1.0)


def rule_of_mixtures(ceramic: Material, polymer: Material, vf: float) -> Estimate:
    """Empirical rule of mixtures: E = f E_c + (1-f) E_p, nu likewise (paper's 'empirical')."""
    f = _vf(vf)
    return Estimate("rule_of_mixtures", f * ceramic.E + (1 - f) * polymer.E,
                    f * ceramic.nu + (1 - f) * polymer.nu)


def voigt(ceramic: Material, polymer: Material, vf: float) -> Estimate:
    """Voigt (uniform strain) bound: C = f C_c + (1-f) C_p, plane strain."""
    f = _vf(vf)
    return _from_C("voigt", f * ceramic.C_plane_strain() + (1 - f) * polymer.C_plane_strain())


def reuss(ceramic: Material, polymer: Material, vf: float) -> Estimate:
    """Reuss (uniform stress) bound: C = (f S_c + (1-f) S_p)^-1, plane strain."""
    f = _vf(vf)
    S = f * np.linalg.inv(ceramic.C_plane_strain()) + (1 - f) * np.linalg.inv(polymer.C_plane_strain())
    return _from_C("reuss", np.linalg.inv(S))


def kappa_mu(m: Material) -> tuple[float, float]:
    """Plane-strain 2D bulk modulus kappa = lambda + mu and shear modulus mu, Pa."""
    lam, mu = m.lame
    return lam + mu, mu


def isotropic_C(kappa: float, mu: float) -> np.ndarray:
    """2D isotropic stiffness from kappa and mu: C11 = kappa+mu, C12 = kappa-mu, C66 = mu."""
    return np.array([[kappa + mu, kappa - mu, 0.0], [kappa - mu, kappa + mu, 0.0], [0.0, 0.0, mu]])


def _hs(k1, m1, f1, k2, m2, f2) -> tuple[float, float]:
    """2D HS estimate with phase 1 as the reference (comparison) medium: (kappa, mu), Pa."""
    k = k1 + f2 / (1.0 / (k2 - k1) + f1 / (k1 + m1)) if k2 != k1 else k1
    m = m1 + f2 / (1.0 / (m2 - m1) + f1 * (k1 + 2 * m1) / (2 * m1 * (k1 + m1))) if m2 != m1 else m1
    return k, m


def hashin_shtrikman(ceramic: Material, polymer: Material, vf: float) -> tuple[Estimate, Estimate]:
    """Plane-strain (2D) Hashin-Shtrikman lower and upper bounds on kappa and mu.

    Valid bounds when the phases are well ordered (one has both the larger kappa and mu);
    otherwise InputError.
    """
    (kl, ml), (ku, mu_) = _hs_lower_upper(ceramic, polymer, vf, kappa_mu, _hs, "kappa", "mu")
    return _from_C("hs_lower", isotropic_C(kl, ml)), _from_C("hs_upper", isotropic_C(ku, mu_))


def _hs_lower_upper(ceramic: Material, polymer: Material, vf: float, moduli, hs, kname: str, mname: str):
    """((bulk, shear) lower, (bulk, shear) upper) HS moduli, Pa: the soft / stiff phase as the
    reference medium of hs(k1, m1, f1, k2, m2, f2); moduli(material) -> (bulk, shear)."""
    f = _vf(vf)
    kc, mc = moduli(ceramic)
    kp, mp = moduli(polymer)
    if (kc - kp) * (mc - mp) < 0:
        raise InputError("phases", f"{kname} {kc:.3g}/{kp:.3g}, {mname} {mc:.3g}/{mp:.3g}",
                         "well-ordered phases (one stiffer in both bulk and shear)")
    stiff, soft = ((kc, mc, f), (kp, mp, 1 - f)) if kc >= kp else ((kp, mp, 1 - f), (kc, mc, f))
    return hs(*soft, *stiff), hs(*stiff, *soft)


def _laminate(phases: list, a: list[int], b: list[int], n: int) -> np.ndarray:
    """Exact Voigt C* (n x n, Pa) of layers [(fraction, C)] whose along-layer strains a and
    on-plane tractions b are uniform (see laminate_C)."""
    inv_bb = sum(w * np.linalg.inv(C[np.ix_(b, b)]) for w, C in phases)
    Cbb = np.linalg.inv(inv_bb)
    AB = sum(w * C[np.ix_(a, b)] @ np.linalg.inv(C[np.ix_(b, b)]) for w, C in phases)
    BA = sum(w * np.linalg.inv(C[np.ix_(b, b)]) @ C[np.ix_(b, a)] for w, C in phases)
    Caa = sum(w * (C[np.ix_(a, a)] - C[np.ix_(a, b)] @ np.linalg.inv(C[np.ix_(b, b)]) @ C[np.ix_(b, a)])
              for w, C in phases) + AB @ Cbb @ BA
    out = np.zeros((n, n))
    out[np.ix_(a, a)] = Caa
    out[np.ix_(a, b)] = AB @ Cbb
    out[np.ix_(b, a)] = (AB @ Cbb).T
    out[np.ix_(b, b)] = Cbb
    return out


def laminate_C(ceramic: Material, polymer: Material, vf: float, normal: int = 1) -> np.ndarray:
    """Exact plane-strain C* (3x3 Voigt, Pa) of a laminate with layer normal along axis `normal`.

    Strain along the layers is uniform, the traction on the layer planes (sigma_nn,
    sigma_12) is uniform: C*_bb = <C_bb^-1>^-1, C*_ab = <C_ab C_bb^-1> C*_bb,
    C*_aa = <C_aa - C_ab C_bb^-1 C_ba> + <C_ab C_bb^-1> C*_bb <C_bb^-1 C_ba>.
    """
    f = _vf(vf)
    if normal not in (0, 1):
        raise InputError("laminate normal axis", normal, "0 (x) or 1 (y)")
    phases = [(f, ceramic.C_plane_strain()), (1 - f, polymer.C_plane_strain())]
    # a: in-plane normal strain along the layers; b: normal and shear traction on the planes
    return _laminate(phases, [1 - normal], [normal, 2], 3)


def laminate_C3(ceramic: Material, polymer: Material, vf: float, normal: int = 2) -> np.ndarray:
    """Exact 3D C* (6x6 Voigt [11,22,33,23,13,12], Pa) of a laminate with layer normal `normal`.

    The same formula as laminate_C: the two normal strains and the shear strain in the layer
    plane are uniform (a), the three tractions on it are uniform (b).
    """
    f = _vf(vf)
    if normal not in (0, 1, 2):
        raise InputError("laminate normal axis", normal, "0 (x), 1 (y) or 2 (z)")
    m1, m2 = [k for k in range(3) if k != normal]
    phases = [(f, isotropic_C3(ceramic.E, ceramic.nu)), (1 - f, isotropic_C3(polymer.E, polymer.nu))]
    # Voigt shear index of the plane (i, j) is 3 + the third axis
    return _laminate(phases, [m1, m2, 3 + normal], [normal, 3 + m2, 3 + m1], 6)


def laminate(ceramic: Material, polymer: Material, vf: float, normal: int = 1) -> Estimate:
    """Exact laminate as an Estimate (E, nu from its C11, C12)."""
    return _from_C("laminate", laminate_C(ceramic, polymer, vf, normal))


def all_bounds(ceramic: Material, polymer: Material, vf: float) -> dict[str, Estimate]:
    """rule_of_mixtures, voigt, reuss, hs_lower, hs_upper for a ceramic fraction vf."""
    lo, hi = hashin_shtrikman(ceramic, polymer, vf)
    return {"rule_of_mixtures": rule_of_mixtures(ceramic, polymer, vf),
            "voigt": voigt(ceramic, polymer, vf), "reuss": reuss(ceramic, polymer, vf),
            "hs_lower": lo, "hs_upper": hi}


def single_phase_check(m: Material) -> Estimate:
    """A one-phase 'cell': E, nu of m itself via its plane-strain C (checks eqs 14-15)."""
    return _from_C("single", plane_strain_C(m.E, m.nu))


# ----------------------------------------------------------------------------------------
# 3D

def _from_C3(name: str, C) -> Estimate:
    """3D Estimate whose E, nu are E1, nu12 of the 6x6 C."""
    C = np.asarray(C, float)
    eng = engineering_constants(C)
    return Estimate(name, eng["E1"], eng["nu12"], C)


def kappa_mu_3d(m: Material) -> tuple[float, float]:
    """3D bulk modulus K = lambda + 2 mu / 3 and shear modulus mu, Pa."""
    lam, mu = m.lame
    return lam + 2 * mu / 3, mu


def voigt_3d(ceramic: Material, polymer: Material, vf: float) -> Estimate:
    """3D Voigt (uniform strain) bound: C = f C_c + (1-f) C_p."""
    f = _vf(vf)
    return _from_C3("voigt", f * isotropic_C3(ceramic.E, ceramic.nu) + (1 - f) * isotropic_C3(polymer.E, polymer.nu))


def reuss_3d(ceramic: Material, polymer: Material, vf: float) -> Estimate:
    """3D Reuss (uniform stress) bound: C = (f S_c + (1-f) S_p)^-1."""
    f = _vf(vf)
    S = f * np.linalg.inv(isotropic_C3(ceramic.E, ceramic.nu)) + \
        (1 - f) * np.linalg.inv(isotropic_C3(polymer.E, polymer.nu))
    return _from_C3("reuss", np.linalg.inv(S))


def _hs3(k1, m1, f1, k2, m2, f2) -> tuple[float, float]:
    """3D HS estimate with phase 1 as the reference medium: (K, G), Pa."""
    k = k1 + f2 / (1.0 / (k2 - k1) + 3 * f1 / (3 * k1 + 4 * m1)) if k2 != k1 else k1
    m = m1 + f2 / (1.0 / (m2 - m1) + 6 * f1 * (k1 + 2 * m1) / (5 * m1 * (3 * k1 + 4 * m1))) if m2 != m1 else m1
    return k, m


def hashin_shtrikman_3d(ceramic: Material, polymer: Material, vf: float) -> tuple[Estimate, Estimate]:
    """3D Hashin-Shtrikman lower and upper bounds on K and G (well-ordered phases, else InputError)."""
    (kl, gl), (ku, gu) = _hs_lower_upper(ceramic, polymer, vf, kappa_mu_3d, _hs3, "K", "G")
    lo, hi = isotropic_C3_from_KG(kl, gl), isotropic_C3_from_KG(ku, gu)
    return (Estimate("hs_lower", *E_nu_from_KG(kl, gl), lo), Estimate("hs_upper", *E_nu_from_KG(ku, gu), hi))


def all_bounds_3d(ceramic: Material, polymer: Material, vf: float) -> dict[str, Estimate]:
    """3D rule_of_mixtures, voigt, reuss, hs_lower, hs_upper for a ceramic fraction vf."""
    lo, hi = hashin_shtrikman_3d(ceramic, polymer, vf)
    return {"rule_of_mixtures": rule_of_mixtures(ceramic, polymer, vf),
            "voigt": voigt_3d(ceramic, polymer, vf), "reuss": reuss_3d(ceramic, polymer, vf),
            "hs_lower": lo, "hs_upper": hi}
