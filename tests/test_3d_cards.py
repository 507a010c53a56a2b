"""Engineering constants, symmetry classes, 3D bounds and the anisotropic material cards."""

import json

import numpy as np
import pytest

from rvehom import bounds, cards, fit
from rvehom.anisotropy3d import (C_from_engineering, engineering_constants, isotropic_C3,
                                 isotropic_C3_from_KG, symmetry_class)
from rvehom.errors import InputError
from rvehom.materials import ceramic, polymer

ENG = dict(E1=100e9, E2=80e9, E3=50e9, nu12=0.2, nu13=0.25, nu23=0.3, G23=20e9, G13=25e9, G12=30e9)


def rotation_voigt(R: np.ndarray) -> np.ndarray:
    """6x6 matrix rotating a Voigt (engineering shear) stiffness: C' = T C T^T."""
    pairs = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    T = np.zeros((6, 6))
    for a, (i, j) in enumerate(pairs):
        for b, (k, m) in enumerate(pairs):
            T[a, b] = R[i, k] * R[j, m] + (R[i, m] * R[j, k] if k != m else 0.0)
    return T


def test_engineering_round_trip_and_isotropic():
    assert engineering_constants(C_from_engineering(ENG)) == pytest.approx(ENG, rel=1e-12)
    e = engineering_constants(isotropic_C3(300e9, 0.2))
    assert e["E1"] == pytest.approx(300e9) and e["nu23"] == pytest.approx(0.2) and e["G12"] == pytest.approx(125e9)
    nan = C_from_engineering(ENG)
    nan[3:, :] = nan[:, 3:] = np.nan
    e = engineering_constants(nan)
    assert e["E3"] == pytest.approx(50e9) and e["G23"] is None


@pytest.mark.parametrize("C,cls,axis", [
    (isotropic_C3(300e9, 0.2), "isotropic", None),
    (isotropic_C3_from_KG(150e9, 90e9) + np.diag([1, 1, 1, 0, 0, 0]) * 20e9, "cubic", None),
    (bounds.laminate_C3(ceramic(), polymer(), 0.9, 0), "transversely_isotropic", "x"),
    (bounds.laminate_C3(ceramic(), polymer(), 0.9, 1), "transversely_isotropic", "y"),
    (C_from_engineering(ENG), "orthotropic", None),
])
def test_symmetry_class(C, cls, axis):
    s = symmetry_class(C)
    assert s["class"] == cls and s["axis"] == axis
    assert s["distances"][cls if cls != "transversely_isotropic" else f"transversely_isotropic_{axis}"] < 1e-12


def test_rotated_orthotropic_C_is_general_and_perturbation_is_judged_by_tol():
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T = rotation_voigt(R)
    C = T @ C_from_engineering(ENG) @ T.T
    assert symmetry_class(C)["class"] == "general"
    # a cubic C rotated by 90 degrees about z stays cubic
    Cc = isotropic_C3_from_KG(150e9, 90e9) + np.diag([1, 1, 1, 0, 0, 0]) * 20e9
    T90 = rotation_voigt(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]))
    assert symmetry_class(T90 @ Cc @ T90.T)["class"] == "cubic"
    # 1e-4 relative noise: isotropic at tol 1e-3, general at tol 1e-6
    rng = np.random.default_rng(0)
    N = rng.normal(size=(6, 6))
    C0 = isotropic_C3(300e9, 0.2)
    Ci = C0 + 1e-4 * np.abs(C0).max() * (N + N.T) / 2
    assert symmetry_class(Ci, 1e-3)["class"] == "isotropic"
    assert symmetry_class(Ci, 1e-6)["class"] == "general"
    with pytest.raises(InputError, match="symmetry tolerance"):
        symmetry_class(Ci, 2.0)


@pytest.mark.parametrize("vf", [0.0, 1.0])
def test_3d_bounds_single_phase_limits(vf):
    m = ceramic() if vf == 1.0 else polymer()
    for name, est in bounds.all_bounds_3d(ceramic(), polymer(), vf).items():
        assert est.E == pytest.approx(m.E, rel=1e-12), name
        assert est.nu == pytest.approx(m.nu, rel=1e-12), name
    assert np.allclose(bounds.laminate_C3(ceramic(), polymer(), vf), isotropic_C3(m.E, m.nu), rtol=1e-12)


@pytest.mark.parametrize("vf", [0.3, 0.9, 0.95, 0.99])
def test_3d_bounds_are_ordered_and_contain_the_laminate(vf):
    b = bounds.all_bounds_3d(ceramic(), polymer(), vf)
    assert b["reuss"].E < b["hs_lower"].E < b["hs_upper"].E < b["voigt"].E
    K = lambda C: C[:3, :3].sum() / 9
    lam = bounds.laminate_C3(ceramic(), polymer(), vf)
    # the laminate's energy lies between Reuss and Voigt in every direction
    assert np.linalg.eigvalsh(b["voigt"].C - lam).min() > -1e-6 * lam.max()
    assert np.linalg.eigvalsh(lam - b["reuss"].C).min() > -1e-6 * lam.max()
    assert K(b["hs_lower"].C) <= K(lam) * (1 + 1e-12)


def test_laminate_3d_reduces_to_plane_strain():
    # plane strain of a laminate normal to y: the [11, 22, 12] block of the 3D C* (normal y)
    C3 = bounds.laminate_C3(ceramic(), polymer(), 0.9, normal=1)
    C2 = bounds.laminate_C(ceramic(), polymer(), 0.9, normal=1)
    assert np.allclose(C3[np.ix_([0, 1, 5], [0, 1, 5])], C2, rtol=1e-13)


def parse_abaqus_elastic(text: str) -> tuple[str, list[float]]:
    """The *ELASTIC TYPE and its numbers from a card."""
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("*ELASTIC"))
    nums = []
    for line in lines[k + 1:]:
        if line.startswith("*"):
            break
        nums += [float(v) for v in line.split(",") if v.strip()]
    return lines[k].split("TYPE=")[1], nums


def test_abaqus_engineering_card_round_trip():
    C = C_from_engineering(ENG)
    kind, v = parse_abaqus_elastic(cards.abaqus_elastic_card("m", C, rho=2500.0))
    assert kind == "ENGINEERING CONSTANTS" and len(v) == 9
    back = dict(zip(("E1", "E2", "E3", "nu12", "nu13", "nu23", "G12", "G13", "G23"), v))
    assert back == pytest.approx(ENG, rel=1e-7)


def test_abaqus_anisotropic_card_round_trip():
    c, s = np.cos(0.4), np.sin(0.4)
    T = rotation_voigt(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]))
    C = T @ C_from_engineering(ENG) @ T.T
    kind, v = parse_abaqus_elastic(cards.abaqus_elastic_card("m", C))
    assert kind == "ANISOTROPIC" and len(v) == 21
    order = (0, 1, 2, 5, 4, 3)                       # Abaqus [11,22,33,12,13,23] in our Voigt
    D = np.zeros((6, 6))
    it = iter(v)
    for j in range(6):
        for i in range(j + 1):
            D[i, j] = D[j, i] = next(it)
    back = np.zeros((6, 6))
    back[np.ix_(order, order)] = D
    assert np.allclose(back, C, rtol=1e-7, atol=1e-7 * np.abs(C).max())


def test_cards_refuse_bad_C_and_mmc_card_takes_a_C():
    with pytest.raises(InputError, match="6x6"):
        cards.abaqus_elastic_card("m", np.eye(3))
    with pytest.raises(InputError, match="positive definite"):
        cards.abaqus_elastic_card("m", -isotropic_C3(1e9, 0.2))
    props = {"c": 3e8, "phi_deg": 35.0, "sigma_t": 2e8, "rho": 3000.0, "E": 1e11, "nu": 0.2,
             "C": C_from_engineering(ENG)}
    txt = fit.abaqus_card("mmc", props)
    assert "TYPE=ENGINEERING CONSTANTS" in txt and "*MOHR COULOMB" in txt
    card = cards.json_card("mmc", props)
    assert card["elasticity"]["symmetry"]["class"] == "orthotropic"
    json.dumps(cards.json_elastic_card("e", C_from_engineering(ENG)))
    assert fit.abaqus_card is cards.abaqus_card and fit.json_card is cards.json_card
