"""Reference values: rule of mixtures, Voigt/Reuss, 2D Hashin-Shtrikman, exact laminate."""

import numpy as np
import pytest

from rvehom import bounds
from rvehom.errors import InputError
from rvehom.materials import ceramic, polymer

C, P = ceramic(), polymer()


def test_rule_of_mixtures_values():
    e = bounds.rule_of_mixtures(C, P, 0.95)
    assert e.E == pytest.approx(0.95 * 304e9 + 0.05 * 25e9, rel=1e-15)
    assert e.nu == pytest.approx(0.95 * 0.21 + 0.05 * 0.16, rel=1e-15)


@pytest.mark.parametrize("vf", [0.0, 1.0])
def test_single_phase_limits(vf):
    m = C if vf == 1.0 else P
    for name, est in bounds.all_bounds(C, P, vf).items():
        assert est.E == pytest.approx(m.E, rel=1e-12), name
        assert est.nu == pytest.approx(m.nu, rel=1e-12), name
    lam = bounds.laminate(C, P, vf)
    assert np.allclose(lam.C, m.C_plane_strain(), rtol=1e-12)


@pytest.mark.parametrize("vf", [0.3, 0.9, 0.95, 0.99])
def test_bounds_are_ordered(vf):
    b = bounds.all_bounds(C, P, vf)
    for est in ("voigt", "reuss", "hs_lower", "hs_upper"):
        assert b[est].C is not None
    kmu = {k: ((b[k].C[0, 0] + b[k].C[0, 1]) / 2, b[k].C[2, 2]) for k in ("reuss", "hs_lower", "hs_upper", "voigt")}
    for i in range(2):  # bulk and shear
        vals = [kmu[k][i] for k in ("reuss", "hs_lower", "hs_upper", "voigt")]
        assert all(np.diff(vals) > 0), (i, vals)
    assert b["reuss"].E < b["hs_lower"].E < b["hs_upper"].E < b["voigt"].E


def test_laminate_closed_form():
    vf = 0.9
    lam = bounds.laminate_C(C, P, vf, normal=1)
    w = np.array([vf, 1 - vf])
    c11 = np.array([m.C_plane_strain()[0, 0] for m in (C, P)])
    c12 = np.array([m.C_plane_strain()[0, 1] for m in (C, P)])
    c66 = np.array([m.C_plane_strain()[2, 2] for m in (C, P)])
    C22 = 1 / (w @ (1 / c11))
    C12 = (w @ (c12 / c11)) * C22
    C11 = w @ (c11 - c12 ** 2 / c11) + (w @ (c12 / c11)) ** 2 * C22
    C66 = 1 / (w @ (1 / c66))
    exp = np.array([[C11, C12, 0], [C12, C22, 0], [0, 0, C66]])
    assert np.allclose(lam, exp, rtol=1e-13, atol=1e-6)
    # layers normal to x: the same matrix with 1 and 2 swapped
    lx = bounds.laminate_C(C, P, vf, normal=0)
    perm = [1, 0, 2]
    assert np.allclose(lx, lam[np.ix_(perm, perm)], rtol=1e-13)
    # between Reuss and Voigt in every direction (positive semidefinite differences)
    v, r = bounds.voigt(C, P, vf).C, bounds.reuss(C, P, vf).C
    assert np.linalg.eigvalsh(v - lam).min() > -1e-3 * np.abs(v).max() * 1e-9
    assert np.linalg.eigvalsh(lam - r).min() > -1e-3 * np.abs(v).max() * 1e-9


def test_bad_inputs():
    with pytest.raises(InputError, match="volume fraction"):
        bounds.voigt(C, P, 1.2)
    with pytest.raises(InputError, match="normal"):
        bounds.laminate_C(C, P, 0.9, normal=2)
