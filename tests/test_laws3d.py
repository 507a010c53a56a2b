"""The 3D rotating-crack law (rvehom.laws.crack3d) on strain histories (pure numpy, no mesh)."""

import numpy as np
import pytest

from rvehom.laws.crack3d import CellLaw3D, band_width_3d
from rvehom.materials import lame

E, NU, FT, GF = 304e9, 0.21, 250e6, 38.5
LAM, MU = lame(E, NU)          # plane-strain Lame constants are the 3D ones
M = LAM + 2 * MU


def law(n=1, h=1e-4, **kw):
    return CellLaw3D.build(np.full(n, LAM), np.full(n, MU), np.full(n, FT), np.full(n, GF), np.full(n, h), **kw)


def rotated(e_principal, R):
    """Voigt strain (engineering shears) of principal strains e (3,) in the frame R (3x3 rows)."""
    T = R.T @ np.diag(e_principal) @ R
    return np.array([T[0, 0], T[1, 1], T[2, 2], 2 * T[1, 2], 2 * T[0, 2], 2 * T[0, 1]])


def run(m, path):
    st = m.initial_state()
    sig = []
    for e in path:
        s, st = m.update(e.copy(), st)
        sig.append(s.copy())
    sig = np.array(sig)
    work = np.sum(0.5 * (sig[1:] + sig[:-1]) * np.diff(path, axis=0), axis=(0, 2))
    return sig, work, st


@pytest.mark.parametrize("lawname", ["linear", "exponential"])
def test_uniaxial_strain_peak_and_band_energy(lawname):
    h = 1e-4
    m = law(h=h, law=lawname)
    ef = 2 * GF / (h * FT)
    e = np.linspace(0, 8 * ef, 20001)
    path = np.zeros((e.size, 1, 6))
    path[:, 0, 2] = e                                         # along z: any axis
    sig, work, st = run(m, path)
    assert sig[:, 0, 2].max() == pytest.approx(FT, rel=1e-3)
    assert m.dissipation_density(st)[0] == pytest.approx(GF / h, rel=1e-3 if lawname == "exponential" else 1e-12)
    assert work[0] == pytest.approx(GF / h + m.energy_density(path[-1], st)[0], rel=2e-3)
    assert m.failed(st)[0] and abs(sig[-1, 0, 2]) < 1e-3 * FT


def test_energy_consistent_on_rotating_paths():
    """sigma = d psi / d eps: work = psi + D along loading-unloading paths with rotating axes."""
    rng = np.random.default_rng(3)
    n, h = 4, 2e-4
    m = law(n=n, h=h)
    e0 = FT / M
    t = np.linspace(0, 1, 8001)
    path = np.zeros((t.size, n, 6))
    axes = [rng.normal(size=3) for _ in range(n)]
    for c in range(n):
        amp = e0 * rng.uniform(2, 5)
        for k, tk in enumerate(t):
            ang = 0.8 * tk * (c + 1)
            a = axes[c] / np.linalg.norm(axes[c])
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
            e1 = amp * np.sin(np.pi * tk) ** 2
            path[k, c] = rotated([e1, -0.2 * e1, 0.1 * e0 * np.sin(3 * tk)], R)
    sig, work, st = run(m, path)
    psi, D = m.energy_density(path[-1], st), m.dissipation_density(st)
    assert np.all(D > 0) and np.all(st.omega > 0)
    np.testing.assert_allclose(work, psi + D, rtol=3e-3)


def test_pure_update_band_width_and_strength():
    m = law(n=2)
    st = m.initial_state()
    eps = np.zeros((2, 6))
    eps[0, 0] = 3 * FT / M
    _, new = m.update(eps, st)
    assert new is not st and new.omega[0] > 0 and st.omega[0] == 0 and new.omega[1] == 0
    assert band_width_3d(np.array([1e-9 / 6]))[0] == pytest.approx(1e-3)
    w = m.with_strength(np.array([FT, np.inf]))
    assert np.isinf(w.tensile.f_t[1]) and w.tensile.f_t[0] == FT
    np.testing.assert_allclose(m.stiffness()[0] @ eps[0], m.effective(eps)[0], rtol=1e-14)
