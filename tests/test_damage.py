"""Rankine / rotating-crack law on strain histories (pure numpy, no mesh)."""

import warnings

import numpy as np
import pytest

from rvehom.damage import RotatingCrack, band_width, from_materials, principal
from rvehom.errors import InputError
from rvehom.materials import ceramic, lame, polymer

E, NU, FT, GF = 304e9, 0.21, 250e6, 38.5
LAM, MU = lame(E, NU)
M = LAM + 2 * MU


def law(n=1, h=1e-4, **kw):
    """A ceramic-like law on n cells of band width h (m)."""
    return RotatingCrack(np.full(n, LAM), np.full(n, MU), np.full(n, FT), np.full(n, GF),
                         np.full(n, h), **kw)


def rot(eps_principal, phi):
    """Voigt strain (gamma12) with principal values (e1, e2), major direction at angle phi."""
    e1, e2 = eps_principal
    c, s = np.cos(phi), np.sin(phi)
    return np.array([e1 * c * c + e2 * s * s, e1 * s * s + e2 * c * c, 2 * (e1 - e2) * c * s])


def run_path(m, path):
    """Stress history and work int sigma.d eps (trapezoid) along a strain path (k, n, 3)."""
    sig = np.array([m.stress(e.copy()).copy() for e in path])
    work = np.sum(0.5 * (sig[1:] + sig[:-1]) * np.diff(path, axis=0), axis=(0, 2))
    return sig, work


def test_uniaxial_strain_peak_and_fracture_energy():
    h = 1e-4
    m = law(h=h)
    ef = 2 * GF / (h * FT)
    e = np.linspace(0, 1.2 * ef, 10001)
    path = np.zeros((e.size, 1, 3))
    path[:, 0, 0] = e
    sig, work = run_path(m, path)
    assert sig[:, 0, 0].max() == pytest.approx(FT, rel=1e-3)          # eq 22
    assert sig[-1, 0, 0] == 0.0                                        # fully softened
    assert work[0] == pytest.approx(GF / h, rel=1e-4)                  # crack band: G_f / h
    assert m.dissipation_density()[0] == pytest.approx(GF / h, rel=1e-12)
    assert m.energy_density(path[-1])[0] == pytest.approx(0.0, abs=1e-6 * GF / h)
    assert m.failed()[0] and m.state.omega[0] == 1.0
    # broken cell: no tension in any direction, tangential compression stiffness (M^2 - lam^2)/M
    s = m.stress(np.array([[1.2 * ef, 1e-4, 0.0]]), update=False)
    assert np.abs(s).max() < 1e-6 * FT
    s = m.stress(np.array([[1.2 * ef, -1e-4, 0.0]]), update=False)
    assert s[0, 0] == pytest.approx(0.0, abs=1e-6 * FT)
    assert s[0, 1] / -1e-4 == pytest.approx((M * M - LAM * LAM) / M, rel=1e-9)


@pytest.mark.parametrize("lawname", ["linear", "exponential"])
def test_energy_consistent_on_arbitrary_path(lawname):
    """sigma = d psi / d eps: work = psi + D along a rotating, loading-unloading path."""
    h = 2e-4
    m = law(n=3, h=h, law=lawname)
    t = np.linspace(0, 1, 10001)
    e0 = FT / M
    path = np.zeros((t.size, 3, 3))
    for c, (amp, w, ph) in enumerate([(3, 2.0, 0.3), (5, 1.0, -0.7), (2.5, 3.0, 1.2)]):
        e1 = e0 * amp * np.sin(np.pi * t) ** 2
        e2 = -0.3 * e0 * np.sin(2 * np.pi * t)
        for k in range(t.size):
            path[k, c] = rot((e1[k], e2[k]), ph + w * t[k])
    _, work = run_path(m, path)
    psi = m.energy_density(path[-1])
    D = m.dissipation_density()
    assert np.all(D > 0) and np.all(m.state.omega > 0)
    np.testing.assert_allclose(work, psi + D, rtol=2e-3)


def test_rotating_crack_follows_principal_axes():
    m = law(h=1e-4)
    e0 = FT / M
    m.stress(np.array([rot((2 * e0, 0.0), 0.0)]))                    # crack normal along x
    om, kap = m.state.omega[0], m.state.kappa[0]
    assert 0 < om < 1 and m.state.angle0[0] == pytest.approx(0.0)
    for phi in (0.3, 0.6, 1.0):                                          # rotate principal axes
        eps = np.array([rot((2 * e0, 0.0), phi)])
        sig = m.stress(eps)[0]
        s1, c2, s2 = principal(sig[None, :])
        assert 0.5 * np.arctan2(s2, c2)[0] == pytest.approx(phi, abs=1e-9)  # coaxial: crack rotated
        n = np.array([np.cos(phi), np.sin(phi)])
        S = np.array([[sig[0], sig[2]], [sig[2], sig[1]]])
        assert n @ S @ n == pytest.approx((1 - om) * 2 * e0 * M, rel=1e-9)   # eq 23 on the new axis
        assert m.state.kappa[0] == kap and m.state.omega[0] == om             # no new damage
    m.update_angles(np.array([rot((2 * e0, 0.0), 1.0)]))
    assert m.state.angle[0] == pytest.approx(1.0)


def test_compression_elastic_and_crack_closure():
    m = law(h=1e-4)
    e0 = FT / M
    eps = np.array([[-20 * e0, -30 * e0, 5 * e0]])
    s = m.stress(eps.copy())
    np.testing.assert_allclose(s, m.effective(eps), rtol=1e-14)
    assert m.state.omega[0] == 0
    m.stress(np.array([[1.5 * e0, 0, 0]]))
    assert m.state.omega[0] > 0
    s = m.stress(eps.copy())                                            # closed crack: full stiffness
    np.testing.assert_allclose(s, m.effective(eps), rtol=1e-14)


def test_equal_principal_strains_biaxial_symmetric():
    """Equibiaxial tension: initiation at s1 = f_t, both stresses soften alike, no NaN."""
    m = law(n=2, h=1e-4)
    e0 = FT / M
    eb = np.linspace(0, 2 * GF / (1e-4 * FT) * M / (M + LAM) * 1.1, 4001)
    path = np.zeros((eb.size, 2, 3))
    path[:, 0, 0] = path[:, 0, 1] = eb
    sig, work = run_path(m, path)
    assert np.all(np.isfinite(sig)) and m.state.omega[0] == 1.0 and m.state.omega[1] == 0
    assert sig[:, 0, 0].max() == pytest.approx(FT, rel=2e-3)
    np.testing.assert_allclose(sig[:, 0, 0], sig[:, 0, 1], rtol=1e-12, atol=1e-6)
    assert np.abs(sig[-1, 0]).max() < 1e-6 * FT                       # broken in every direction
    assert work[0] == pytest.approx(m.dissipation_density()[0], rel=2e-3)
    assert m.dissipation_density()[0] > GF / 1e-4                        # two crack families
    assert m.stress(np.array([[-e0, -e0, 0.0], [0, 0, 0]]), update=False)[0, 0] < -FT  # closes


def test_snapback_reduces_strength_keeps_energy():
    h_max = 2 * M * GF / FT ** 2
    h = 3 * h_max
    with pytest.warns(UserWarning, match="reduced"):
        m = law(h=h)
    assert m.n_snapback == 1 and m.f_t[0] < FT
    assert m.f_t[0] == pytest.approx(np.sqrt(2 * M * GF / (h * 1.05)))
    assert m.ef[0] > m.e0[0]
    e = np.linspace(0, 1.01 * m.ef[0], 20001)
    path = np.zeros((e.size, 1, 3))
    path[:, 0, 0] = e
    sig, work = run_path(m, path)
    assert sig[:, 0, 0].max() == pytest.approx(m.f_t[0], rel=1e-3)
    assert work[0] == pytest.approx(GF / h, rel=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert law(h=0.5 * h_max).n_snapback == 0


def test_exponential_dissipates_Gf_over_h():
    h = 1e-4
    m = law(h=h, law="exponential")
    m.stress(np.array([[1.0, 0, 0]]))                                  # far along the tail
    assert m.dissipation_density()[0] == pytest.approx(GF / h, rel=1e-9)
    assert m.failed()[0]


def test_from_materials_polymer_elastic_and_inputs():
    tags = np.array([1, 2, 1, 2])
    area = np.full(4, 1e-8)
    m = from_materials({1: ceramic(), 2: polymer()}, tags, area)
    assert list(m.brittle) == [True, False, True, False]
    np.testing.assert_allclose(m.h, band_width(area))
    m.stress(np.full((4, 3), [1e-2, 0, 0]))
    assert list(m.state.omega > 0) == [True, False, True, False]
    with pytest.raises(InputError, match="cell tags"):
        from_materials({1: ceramic()}, tags, area)
    with pytest.raises(InputError, match="softening law"):
        law(law="bilinear")
    st = m.state.take([2, 0])
    assert st.kappa.shape == (2,) and st.omega[0] == m.state.omega[2]
