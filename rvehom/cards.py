"""Material cards (SI: Pa, kg/m^3, N/m): Abaqus keywords and JSON, isotropic or anisotropic.

* ``abaqus_card`` / ``json_card``: the homogenised Modified Mohr-Coulomb + Rankine card of
  rvehom.fit (re-exported there), with anisotropic elasticity when given a 6x6 C.
* ``abaqus_elastic_card`` / ``json_elastic_card``: the homogenised linear elastic card of a 3D
  cell from its C* (6x6, Pa, Voigt [11, 22, 33, 23, 13, 12], engineering shear).

Abaqus conventions (*ELASTIC): TYPE=ENGINEERING CONSTANTS takes E1, E2, E3, nu12, nu13, nu23,
G12, G13 on the first line and G23 on the second (nu_ij = -e_j / e_i under stress along i);
TYPE=ANISOTROPIC takes the 21 D_ijkl of the upper triangle column by column in Abaqus'
component order [11, 22, 33, 12, 13, 23] (engineering shear): D1111, D1122, D2222, D1133,
D2233, D3333, D1112, D2212, D3312, D1212, D1113, ..., D2323, eight per line. A C* whose
symmetry class (rvehom.anisotropy3d, in the cell axes) is orthotropic or more symmetric is
written as engineering constants (the off-orthotropic remainder, within the class
tolerance, is dropped and its size stated in a comment); a general C* as ANISOTROPIC.
"""

from __future__ import annotations

import numpy as np

from .anisotropy3d import SYMMETRY_TOL, engineering_constants, symmetry_class
from .errors import InputError

#: Abaqus component order [11, 22, 33, 12, 13, 23] as indices into our Voigt [11,22,33,23,13,12]
ABAQUS_ORDER = (0, 1, 2, 5, 4, 3)
ELASTIC_KINDS = ("auto", "engineering", "anisotropic")


def _C6(C) -> np.ndarray:
    """A finite, symmetric, positive definite 6x6 C (Pa), else InputError."""
    C = np.asarray(C, dtype=float)
    if C.shape != (6, 6) or not np.isfinite(C).all():
        raise InputError("C", getattr(C, "shape", C), "a finite 6x6 stiffness (all six load cases)")
    scale = np.abs(C).max()
    if np.abs(C - C.T).max() > 1e-6 * scale:
        raise InputError("C", "asymmetric", "a symmetric stiffness (|C - C^T| <= 1e-6 max|C|)")
    C = 0.5 * (C + C.T)
    if np.linalg.eigvalsh(C).min() <= 0:
        raise InputError("C", "not positive definite", "a positive definite stiffness")
    return C


def _numbers(values, per_line: int = 8) -> list[str]:
    """Abaqus data lines: values with 8 significant digits, `per_line` per line."""
    v = [f"{x:.8g}" for x in values]
    return [" " + ", ".join(v[i:i + per_line]) for i in range(0, len(v), per_line)]


def anisotropic_D(C) -> list[float]:
    """The 21 Abaqus D_ijkl (Pa) of a 6x6 C, in the TYPE=ANISOTROPIC order."""
    D = _C6(C)[np.ix_(ABAQUS_ORDER, ABAQUS_ORDER)]
    return [float(D[i, j]) for j in range(6) for i in range(j + 1)]


def abaqus_elastic_lines(C, kind: str = "auto", tol: float = SYMMETRY_TOL) -> list[str]:
    """*ELASTIC keyword and data lines for a 6x6 C: engineering constants or anisotropic."""
    if kind not in ELASTIC_KINDS:
        raise InputError("elastic card kind", kind, f"one of {ELASTIC_KINDS}")
    C = _C6(C)
    sym = symmetry_class(C, tol)
    if kind == "auto":
        kind = "anisotropic" if sym["class"] == "general" else "engineering"
    if kind == "anisotropic":
        return ["*ELASTIC, TYPE=ANISOTROPIC", *_numbers(anisotropic_D(C))]
    e = engineering_constants(C)
    off = sym["distances"]["orthotropic"]
    return [f"** symmetry {sym['class']}{'' if sym['axis'] is None else ' about ' + sym['axis']} "
            f"(tolerance {tol:g}); off-orthotropic part dropped: {off:.2e} of |C|",
            "*ELASTIC, TYPE=ENGINEERING CONSTANTS",
            *_numbers([e[k] for k in ("E1", "E2", "E3", "nu12", "nu13", "nu23", "G12", "G13")]),
            *_numbers([e["G23"]])]


def elastic_block(C, tol: float = SYMMETRY_TOL) -> dict:
    """JSON elasticity of a 6x6 C: C (Pa, Voigt order), engineering constants, symmetry class."""
    C = _C6(C)
    return {"voigt_order": ["11", "22", "33", "23", "13", "12"], "shear": "engineering",
            "C": C.tolist(), "engineering": engineering_constants(C),
            "symmetry": symmetry_class(C, tol)}


def abaqus_elastic_card(name: str, C, rho: float | None = None, kind: str = "auto",
                        tol: float = SYMMETRY_TOL) -> str:
    """An Abaqus *MATERIAL with *DENSITY (if rho, kg/m^3) and the anisotropic *ELASTIC of C (Pa)."""
    lines = ["** rvehom homogenised linear elastic card (SI: Pa, kg/m^3), from a 3D cell's C*",
             f"*MATERIAL, NAME={name.upper()}"]
    if rho is not None:
        lines += ["*DENSITY", f" {float(rho):.8g},"]
    return "\n".join(lines + abaqus_elastic_lines(C, kind, tol)) + "\n"


def json_elastic_card(name: str, C, rho: float | None = None, inputs: dict | None = None,
                      tol: float = SYMMETRY_TOL) -> dict:
    """The linear elastic card as a plain dict (JSON): C, engineering constants, symmetry, inputs."""
    return {"name": name, "law": "linear_elastic_anisotropic",
            "units": {"stress": "Pa", "rho": "kg/m^3"}, "rho": rho,
            "elasticity": elastic_block(C, tol), "inputs": inputs or {}}


def abaqus_card(name: str, props: dict, dif: dict | None = None) -> str:
    """Abaqus keywords: *DENSITY, *ELASTIC, *MOHR COULOMB (phi, psi), *MOHR COULOMB HARDENING (c), *TENSION CUTOFF.

    *ELASTIC is isotropic (E, nu) unless props holds a 6x6 "C" (Pa, Voigt [11,22,33,23,13,12]):
    then the anisotropic lines of abaqus_elastic_lines (engineering constants or the 21 D).
    Abaqus Mohr-Coulomb plasticity has no rate term: the DIF table goes in as comments.
    Missing values (None) are refused for c, phi, sigma_t; a missing dilation angle is
    written as 0 with a warning comment.
    """
    for key in ("c", "phi_deg", "sigma_t"):
        if props.get(key) is None:
            raise InputError(f"card {key}", None, "a fitted value (the fit did not determine it)")
    lines = ["** rvehom homogenised Modified Mohr-Coulomb card (SI: Pa, kg/m^3, N/m)",
             f"*MATERIAL, NAME={name.upper()}"]
    if props.get("rho") is not None:
        lines += ["*DENSITY", f" {props['rho']:.6g},"]
    if props.get("C") is not None:
        lines += abaqus_elastic_lines(props["C"])
    elif props.get("E") is not None and props.get("nu") is not None:
        lines += ["*ELASTIC", f" {props['E']:.6g}, {props['nu']:.6g}"]
    psi = props.get("psi_deg")
    if psi is None:
        lines.append("** WARNING: dilation angle not determinable from these runs; 0 (non-dilatant) written")
        psi = 0.0
    if psi > props["phi_deg"]:
        lines.append(f"** WARNING: dilation angle {psi:.4g} deg exceeds the friction angle {props['phi_deg']:.4g} deg "
                     f"(measured from crack opening; check before use)")
    lines += ["*MOHR COULOMB", f" {props['phi_deg']:.6g}, {max(psi, 0.0):.6g}",
              "*MOHR COULOMB HARDENING", f" {props['c']:.6g}, 0.",
              "*TENSION CUTOFF", f" {props['sigma_t']:.6g}, 0."]
    if props.get("G_f") is not None:
        lines.append(f"** homogenised fracture energy G_f = {props['G_f']:.6g} N/m (for a tension-softening model)")
    if dif:
        lines.append("** dynamic increase factor of sigma_t (no rate term in Abaqus Mohr-Coulomb):")
        for r in dif.get("rows", []):
            rate = r["rate"] if isinstance(r["rate"], str) else f"{r['rate']:g} 1/s"
            lines.append(f"**   rate {rate}: DIF {r['dif']:.4f}, sigma_t {r['strength']:.6g} Pa")
        jh = dif.get("jh2", {})
        if jh.get("C") is not None:
            lines.append(f"**   JH-2 style: DIF = 1 + {jh['C']:.5g} ln(rate / {jh['rate0']:g} 1/s)")
    return "\n".join(lines) + "\n"


def json_card(name: str, props: dict, dif: dict | None = None, inputs: dict | None = None) -> dict:
    """The material card as a plain dict (JSON): law, parameters in SI, DIF law, inputs."""
    card = {"name": name, "law": "modified_mohr_coulomb_rankine",
            "units": {"stress": "Pa", "angle": "deg", "G_f": "N/m", "rho": "kg/m^3", "rate": "1/s"},
            "parameters": {k: props.get(k) for k in ("E", "nu", "rho", "c", "phi_deg", "psi_deg", "sigma_t",
                                                      "sigma_c", "k", "G_f")},
            "dif": dif, "inputs": inputs or {}}
    if props.get("C") is not None:
        card["elasticity"] = elastic_block(props["C"])
    return card
