"""3D stiffness matrices: isotropic C, engineering constants and the symmetry class of a C* (SI, Pa).

Voigt order [11, 22, 33, 23, 13, 12] with engineering shear (gamma_ij = 2 eps_ij): a 6x6
C maps [e11, e22, e33, g23, g13, g12] to [s11, s22, s33, s23, s13, s12]. Its compliance
S = C^-1 gives the engineering constants (Abaqus' convention nu_ij = -e_j / e_i under a
uniaxial stress along i):

    E_i = 1 / S_ii,  nu_ij = -S_ij / S_ii = -S_ij E_i,  G23 = 1 / S44, G13 = 1 / S55, G12 = 1 / S66.

The symmetry class is judged in the cell axes: C is written in Mandel form (shear rows and
columns times sqrt 2, so that the Frobenius norm is the tensor norm) and projected onto the
linear subspace of each class; the distance ||C - P C|| / ||C|| of each class is reported and
the most symmetric class within ``tol`` is chosen, in the order isotropic, cubic,
transversely isotropic (about x, y or z), orthotropic, general. A tetragonal C (cubic but
for one axis) is reported as orthotropic: the list has no tetragonal class.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

#: Voigt index -> tensor index pair
VOIGT_3D = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
#: engineering constants in the order of the JSON block and of the docs
ENGINEERING_KEYS = ("E1", "E2", "E3", "nu12", "nu13", "nu23", "G23", "G13", "G12")
#: symmetry classes, most symmetric first
SYMMETRY_CLASSES = ("isotropic", "cubic", "transversely_isotropic", "orthotropic", "general")
#: default tolerance on the relative distance to a class
SYMMETRY_TOL = 1e-3

_MANDEL = np.array([1.0, 1.0, 1.0, math.sqrt(2), math.sqrt(2), math.sqrt(2)])


def isotropic_C3(E: float, nu: float) -> np.ndarray:
    """6x6 isotropic stiffness (Voigt [11,22,33,23,13,12], engineering shear), Pa."""
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    C = np.zeros((6, 6))
    C[:3, :3] = lam
    C[np.arange(3), np.arange(3)] = lam + 2 * mu
    C[np.arange(3, 6), np.arange(3, 6)] = mu
    return C


def isotropic_C3_from_KG(K: float, G: float) -> np.ndarray:
    """6x6 isotropic stiffness from bulk modulus K and shear modulus G, Pa."""
    C = np.zeros((6, 6))
    C[:3, :3] = K - 2 * G / 3
    C[np.arange(3), np.arange(3)] = K + 4 * G / 3
    C[np.arange(3, 6), np.arange(3, 6)] = G
    return C


def E_nu_from_KG(K: float, G: float) -> tuple[float, float]:
    """Young's modulus (Pa) and Poisson's ratio of an isotropic solid from K and G."""
    return 9 * K * G / (3 * K + G), (3 * K - 2 * G) / (2 * (3 * K + G))


def _as_C6(C) -> np.ndarray:
    """C as a finite-or-NaN float 6x6 array, else InputError."""
    C = np.asarray(C, dtype=float)
    if C.shape != (6, 6):
        raise InputError("C", C.shape, "a 6x6 stiffness matrix (Voigt [11,22,33,23,13,12])")
    return C


def engineering_constants(C) -> dict:
    """E1, E2, E3 (Pa), nu12, nu13, nu23, G23, G13, G12 (Pa) from a 6x6 C.

    When the shear entries are unknown (NaN: the `simplified` bc kind), the normal block
    alone is inverted (exact when normal and shear do not couple) and the G are None.
    """
    C = _as_C6(C)
    if np.isfinite(C).all():
        S = np.linalg.inv(C)
        G = {"G23": 1 / S[3, 3], "G13": 1 / S[4, 4], "G12": 1 / S[5, 5]}
    elif np.isfinite(C[:3, :3]).all():
        S = np.full((6, 6), np.nan)
        S[:3, :3] = np.linalg.inv(C[:3, :3])
        G = {"G23": None, "G13": None, "G12": None}
    else:
        raise InputError("C", "non-finite normal block", "finite C11..C33")
    E = [1 / S[i, i] for i in range(3)]
    out = {"E1": E[0], "E2": E[1], "E3": E[2],
           "nu12": -S[0, 1] * E[0], "nu13": -S[0, 2] * E[0], "nu23": -S[1, 2] * E[1], **G}
    return {k: (None if out[k] is None else float(out[k])) for k in ENGINEERING_KEYS}


def C_from_engineering(eng: dict) -> np.ndarray:
    """The orthotropic 6x6 C (Pa) of engineering constants (keys ENGINEERING_KEYS)."""
    missing = [k for k in ENGINEERING_KEYS if eng.get(k) is None]
    if missing:
        raise InputError("engineering constants", missing, "all of " + ", ".join(ENGINEERING_KEYS))
    E1, E2, E3 = eng["E1"], eng["E2"], eng["E3"]
    S = np.zeros((6, 6))
    S[0, 0], S[1, 1], S[2, 2] = 1 / E1, 1 / E2, 1 / E3
    S[0, 1] = S[1, 0] = -eng["nu12"] / E1
    S[0, 2] = S[2, 0] = -eng["nu13"] / E1
    S[1, 2] = S[2, 1] = -eng["nu23"] / E2
    S[3, 3], S[4, 4], S[5, 5] = 1 / eng["G23"], 1 / eng["G13"], 1 / eng["G12"]
    return np.linalg.inv(S)


def to_mandel(C) -> np.ndarray:
    """Voigt (engineering shear) 6x6 -> Mandel 6x6 (shear rows/columns x sqrt 2)."""
    return _as_C6(C) * np.outer(_MANDEL, _MANDEL)


def _unit(entries: list[tuple[int, int, float]]) -> np.ndarray:
    """A symmetric 6x6 Mandel basis matrix with the given (i, j, value) entries (and (j, i))."""
    B = np.zeros((6, 6))
    for i, j, v in entries:
        B[i, j] = B[j, i] = v
    return B


def _ti_basis(axis: int) -> list[np.ndarray]:
    """Mandel basis of transverse isotropy about `axis` (0 x, 1 y, 2 z): five constants."""
    a, b = [k for k in range(3) if k != axis]
    # Voigt shear index of the plane (i, j) is 3 + the third axis
    sa, sb = 3 + b, 3 + a          # shears in the planes (axis, a) and (axis, b)
    sp = 3 + axis                  # shear in the transverse plane (a, b)
    return [_unit([(a, a, 1), (b, b, 1), (sp, sp, 1)]),       # C_aa = C_bb, 2 C_pp = C_aa - C_ab
            _unit([(a, b, 1), (sp, sp, -1)]),
            _unit([(axis, axis, 1)]),
            _unit([(a, axis, 1), (b, axis, 1)]),
            _unit([(sa, sa, 1), (sb, sb, 1)])]


def _class_bases() -> dict[str, list[np.ndarray]]:
    """Mandel bases of each class subspace in the cell axes (TI once per axis)."""
    J = np.outer([1, 1, 1, 0, 0, 0], [1, 1, 1, 0, 0, 0]) / 3.0   # volumetric projector
    iso = [J, np.eye(6) - J]                                       # C = 3K J + 2G (I - J)
    cubic = [_unit([(i, i, 1) for i in range(3)]), _unit([(0, 1, 1), (0, 2, 1), (1, 2, 1)]),
             _unit([(i, i, 1) for i in range(3, 6)])]
    ortho = [_unit([(i, j, 1)]) for i in range(3) for j in range(i, 3)] + \
            [_unit([(i, i, 1)]) for i in range(3, 6)]
    general = [_unit([(i, j, 1)]) for i in range(6) for j in range(i, 6)]
    out = {"isotropic": iso, "cubic": cubic}
    for ax, name in enumerate("xyz"):
        out[f"transversely_isotropic_{name}"] = _ti_basis(ax)
    out["orthotropic"], out["general"] = ortho, general
    return out


def class_distance(M: np.ndarray, basis: list[np.ndarray]) -> float:
    """Relative Frobenius distance of a Mandel matrix M from the span of basis."""
    A = np.stack([b.ravel() for b in basis], axis=1)
    coef, *_ = np.linalg.lstsq(A, M.ravel(), rcond=None)
    return float(np.linalg.norm(M.ravel() - A @ coef) / np.linalg.norm(M))


def symmetry_class(C, tol: float = SYMMETRY_TOL) -> dict:
    """The most symmetric class of C within tol, in the cell axes; distances of every class.

    Returns {'class', 'axis' (x/y/z for transversely isotropic, else None), 'tolerance',
    'distances': {class: relative distance}}. A C with unknown (NaN) entries has class None.
    """
    C = _as_C6(C)
    if not (0 < tol < 1):
        raise InputError("symmetry tolerance", tol, "a relative distance in (0, 1)")
    if not np.isfinite(C).all():
        return {"class": None, "axis": None, "tolerance": tol, "distances": {},
                "note": "C has unknown entries: no shear cases"}
    M = to_mandel(0.5 * (C + C.T))
    dist = {name: class_distance(M, b) for name, b in _class_bases().items()}
    ti = min(("x", "y", "z"), key=lambda a: dist[f"transversely_isotropic_{a}"])
    for name in SYMMETRY_CLASSES:
        d = dist[f"transversely_isotropic_{ti}"] if name == "transversely_isotropic" else dist[name]
        if d <= tol:
            return {"class": name, "axis": ti if name == "transversely_isotropic" else None,
                    "tolerance": tol, "distances": dist}
    raise AssertionError("the general class always fits")  # pragma: no cover
