"""The composed law (rvehom.laws) on strain histories (pure numpy, no mesh).

The tests drive `CellLaw.update(eps, state)` through `Stateful`, a small holder of one law and
its current state, so that a strain history reads as a sequence of steps."""

import warnings

import numpy as np
import pytest

from rvehom.laws import CellLaw, band_width, from_materials, principal
from rvehom.errors import InputError
from rvehom.materials import ceramic, lame, polymer

E, NU, FT, GF = 304e9, 0.21, 250e6, 38.5
LAM, MU = lame(E, NU)
M = LAM + 2 * MU


class Stateful:
    """A law with its current state: stress(eps) advances the history (update=False: frozen)."""

    def __init__(self, law: CellLaw):
        self.law, self.state = law, law.initial_state()

    def stress(self, eps, update=True):
        if not update:
            return self.law.stress(eps, self.state)
        sig, new = self.law.update(eps, self.state)
        self.state = new
        return sig

    def energy_density(self, eps):
        return self.law.energy_density(eps, self.state)

    def dissipation_density(self):
        return self.law.dissipation_density(self.state)

    def failed(self):
        return self.law.failed(self.state)

    def crushed(self):
        return self.law.crushed(self.state)

    def damaged_count(self):
        return self.law.damaged_count(self.state)

    def info(self):
        return self.law.info(self.state)

    def effective(self, eps):
        return self.law.effective(eps)

    @property
    def compressive(self):
        return self.law.has_compressive

    def __getattr__(self, name):          # per-cell parameters: tensile first, then compressive
        for part in (self.__dict__["law"].tensile, self.__dict__["law"].compressive):
            if hasattr(part, name):
                return getattr(part, name)
        raise AttributeError(name)


def law(n=1, h=1e-4, f_c=None, phi_deg=30.0, G_c=None, **kw):
    """A ceramic-like law on n cells of band width h (m) with its state."""
    return Stateful(CellLaw.build(np.full(n, LAM), np.full(n, MU), np.full(n, FT), np.full(n, GF),
                                  np.broadcast_to(h, (n,)), f_c=f_c, phi_deg=phi_deg, G_c=G_c, **kw))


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
    assert m.law.crack_angles(np.array([rot((2 * e0, 0.0), 1.0)]), m.state)[0] == pytest.approx(1.0)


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
    m = Stateful(from_materials({1: ceramic(), 2: polymer()}, tags, area))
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


# ------------------------------------------------------------------ compressive (Mohr-Coulomb) law
FC, GC = 10 * FT, 100 * GF          # the paper's f_c ~ 10 f_t; G_c = 100 G_f (materials default)
EB = (M * M - LAM * LAM) / M        # E / (1 - nu^2)


def claw(n=1, h=1e-4, phi=30.0, fc=FC, gc=GC, **kw):
    """Ceramic-like law with the compressive law on."""
    return law(n=n, h=h, f_c=fc, phi_deg=phi, G_c=gc, **kw)


def mixed_path(m, e11_end, r, nstep=3000):
    """Drive eps11 0 -> e11_end with eps12 = 0 and eps22 solved per cell so that sigma22 = r sigma11.

    r: (n,) stress ratios; Newton with a finite-difference slope on the frozen state before each
    update (vectorised over cells). Returns the stress history (nstep, n, 3).
    """
    n = len(r)
    e22 = np.zeros(n)
    out = []

    def strain(e11, x):
        return np.column_stack([np.full(n, e11), x, np.zeros(n)])

    def solve(e11, x):
        for _ in range(8):
            s0 = m.stress(strain(e11, x), update=False)
            d = 1e-9 + 1e-6 * abs(e11)
            s1 = m.stress(strain(e11, x + d), update=False)
            g0, k = s0[:, 1] - r * s0[:, 0], ((s1[:, 1] - r * s1[:, 0]) - (s0[:, 1] - r * s0[:, 0])) / d
            x = x - np.divide(g0, k, out=np.zeros(n), where=k != 0)
        return x

    for e11 in np.linspace(0.0, e11_end, nstep):
        e22 = solve(e11, e22)
        m.stress(strain(e11, e22))                  # advance the state
        e22 = solve(e11, e22)                       # re-balance on the new state
        out.append(m.stress(strain(e11, e22), update=False).copy())
    return np.array(out)


def test_compressive_off_by_default_identical():
    """No f_c: identical to the law without the option; f_c given but not reached: identical too."""
    rng = np.random.default_rng(1)
    a, b = law(n=20), claw(n=20, fc=np.inf)
    c = claw(n=20, fc=1e13, gc=1e15)                     # on, never reached
    assert not a.compressive and not b.compressive and c.compressive
    eps = np.zeros((20, 3))
    for _ in range(400):
        eps += rng.normal(0, 3e-5, (20, 3)) + 2e-6
        sa = a.stress(eps.copy())
        np.testing.assert_array_equal(sa, b.stress(eps.copy()))
        np.testing.assert_array_equal(sa, c.stress(eps.copy()))
    assert a.state.omega.max() > 0
    np.testing.assert_array_equal(a.energy_density(eps), c.energy_density(eps))
    np.testing.assert_array_equal(a.dissipation_density(), c.dissipation_density())
    assert "compressive" not in a.info() and c.info()["compressive"]["n_crushed"] == 0
    m = Stateful(from_materials({1: ceramic(), 2: polymer()}, np.array([1, 2]), np.full(2, 1e-8)))
    assert not m.compressive
    eps = np.array([[-5e-2, -1e-2, 3e-3]] * 2)
    np.testing.assert_allclose(m.stress(eps.copy()), m.effective(eps))                    # elastic


@pytest.mark.slow
def test_uniaxial_compression_peaks_at_fc():
    """Uniaxial in-plane compression (sigma22 = 0): peak |sigma11| = f_c; then crushed to zero stress."""
    for lawname in ("linear", "exponential"):
        m = claw(h=2e-4, law=lawname)
        sig = mixed_path(m, -4 * FC / EB, np.zeros(1), nstep=1500)
        held = np.abs(sig[:, 0, 1]) < 1e-3 * FC              # rows where the helper's Newton held sigma22 = 0
        assert held[: int(0.26 * held.size)].all()            # through the peak (eps11 = -f_c/Eb at 25 %)
        assert -sig[held, 0, 0].min() == pytest.approx(FC, rel=2e-3)
        if lawname == "linear":
            assert np.abs(sig[:, 0, 1]).max() < 1e-6 * FC       # sigma22 = 0 held
            assert m.crushed()[0] and abs(sig[-1, 0, 0]) < 1e-3 * FC
            assert m.state.omega_c[0] == 1.0


@pytest.mark.slow
def test_confinement_raises_strength_as_mohr_coulomb():
    """Proportional lateral stress sigma22 = r sigma11: peak sigma11 = -f_c / (1 - k min(r, nu (1 + r)))."""
    phi = 20.0
    k = (1 + np.sin(np.radians(phi))) / (1 - np.sin(np.radians(phi)))
    r = np.array([0.0, 0.1, 0.2, 0.3])        # 0.3: the out-of-plane sigma33 = nu (1 + r) sigma11 governs
    m = claw(n=4, h=2e-4, phi=phi)
    pred = FC / (1 - k * np.minimum(r, NU * (1 + r)))
    sig = mixed_path(m, -1.5 * pred.max() / EB * 1.6, r, nstep=1500)
    peak = -sig[:, :, 0].min(axis=0)
    np.testing.assert_allclose(peak, pred, rtol=5e-3)
    assert np.all(np.diff(peak) > 0) and peak[1] / peak[0] > 1.2       # confinement raises the strength
    assert np.all(m.state.omega_c > 0.99)


@pytest.mark.slow
def test_compressive_energy_consistent():
    """work = psi + D on strain paths through crushing, with rotation, unloading and tension."""
    h = 2e-4
    m = claw(n=3, h=h)
    ec0 = FC / EB
    t = np.linspace(0, 1, 10001)
    path = np.zeros((t.size, 3, 3))
    for c, (amp, lat, w, ph) in enumerate([(1.6, -LAM / M, 0.5, 0.2), (2.5, -0.1, 1.0, -0.4), (1.3, -0.6, 2.0, 1.0)]):
        e_main = -ec0 * amp * np.sin(np.pi * t) ** 2                       # compress, then unload
        e_lat = lat * e_main + 4 * FT / M * np.sin(2 * np.pi * t) ** 2 * (t > 0.5)   # then tension
        for kk in range(t.size):
            path[kk, c] = rot((e_lat[kk], e_main[kk]), ph + w * t[kk])
    _, work = run_path(m, path)
    psi, D = m.energy_density(path[-1]), m.dissipation_density()
    assert np.all(m.state.omega_c > 0) and np.all(D > 0) and m.state.omega.max() > 0
    np.testing.assert_allclose(work, psi + D, rtol=2e-3)
    assert psi.min() >= 0


@pytest.mark.slow
def test_compressive_crack_band_objective():
    """Reference path (eps = e [1, -lambda/M, 0], e < 0): D_c h = G_c on three band widths; snap-back keeps G_c."""
    hs = np.array([5e-5, 1.5e-4, 4e-4])
    m = claw(n=3, h=hs)
    h_max = 2 * GC * EB ** 2 / (m.Q[0] * FC ** 2)
    assert hs.max() < h_max / 1.05 and m.n_snapback_c == 0
    e = np.linspace(0, -1.05 * m.ecf.max(), 20001)
    path = np.zeros((e.size, 3, 3))
    path[:, :, 0] = e[:, None]
    path[:, :, 1] = -LAM / M * e[:, None]
    sig, work = run_path(m, path)
    np.testing.assert_allclose(m.dissipation_density() * hs, GC, rtol=2e-3)
    np.testing.assert_allclose(-sig[:, :, 0].min(axis=0) >= 0.999 * FC, True)
    assert np.all(m.crushed()) and np.all(m.state.omega == 0)          # no tensile damage on this path
    np.testing.assert_allclose(work, m.energy_density(path[-1]) + m.dissipation_density(), rtol=2e-3)
    with pytest.warns(UserWarning, match="compression"):
        s = claw(h=3 * h_max)
    assert s.n_snapback_c == 1 and s.f_c[0] < FC and s.ecf[0] > s.ec0[0]
    e = np.linspace(0, -1.01 * s.ecf[0], 5001)
    p1 = np.zeros((e.size, 1, 3))
    p1[:, 0, 0], p1[:, 0, 1] = e, -LAM / M * e
    run_path(s, p1)
    assert s.dissipation_density()[0] * 3 * h_max == pytest.approx(GC, rel=2e-3)


def test_compressive_inputs_and_transfer():
    with pytest.raises(InputError, match="phi_deg"):
        claw(phi=90.0)
    with pytest.raises(InputError, match="G_c"):
        claw(gc=0.0)
    with pytest.raises(InputError, match="f_c"):
        claw(fc=-1.0)
    m = Stateful(from_materials({1: ceramic(f_c=FC, phi_deg=25.0), 2: polymer()}, np.array([1, 2, 1]),
                                np.full(3, 1e-8)))
    assert list(m.comp) == [True, False, True] and m.G_c[0] == pytest.approx(100 * ceramic().G_f)
    m.stress(np.array([[-3 * FC / EB, 0.0, 0.0]] * 3))
    assert m.state.omega_c[0] > 0 and m.state.omega_c[1] == 0 and m.damaged_count() == 2
    st = m.state.take([2, 0])
    assert st.omega_c[0] == m.state.omega_c[2] and list(st.crushed) == [0, 1]
    r = Stateful(m.law.take([2, 0, 1]))
    r.state = m.state.take([2, 0, 1])
    assert list(r.comp) == [True, True, False] and r.damaged_count() == 2
    np.testing.assert_array_equal(r.state.omega_c, m.state.omega_c[[2, 0, 1]])


def _random_history(rng, n, nstep, e0):
    """Strain paths (nstep, n, 3): loading past e0 (some cells in one step), unloading,
    rotation of the principal axes, compression, with per-cell random amplitudes."""
    t = np.linspace(0.0, 1.0, nstep)[:, None]
    amp = rng.uniform(0.2, 6.0, n) * e0                      # some cells never reach e0
    phi0, dphi = rng.uniform(0, np.pi, n), rng.uniform(-2.0, 2.0, n)
    ratio = rng.uniform(-1.0, 1.0, n)                        # e2 / e1: biaxial ... shear-like
    shape = np.sin(2.5 * np.pi * t) + 0.3 * np.sin(7 * np.pi * t)   # load, unload, compress, reload
    e1 = amp * shape
    jump = rng.random(n) < 0.2                               # cells that cross e0 within one step
    e1[:, jump] = np.where(t > 0.3, 3.0 * e0, 0.5 * e0) * np.ones((1, jump.sum()))
    phi = phi0 + dphi * t
    c, s = np.cos(phi), np.sin(phi)
    e2 = ratio * e1
    eps = np.stack([e1 * c * c + e2 * s * s, e1 * s * s + e2 * c * c, 2 * (e1 - e2) * c * s], axis=-1)
    return eps + rng.normal(0.0, 0.02 * e0, eps.shape)


class FullLaw(CellLaw):
    """The reference: exact principal stresses on every cell, per-cell moduli arrays."""

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "uniform", None)

    def _tensile_candidates(self, sig, st):
        return np.arange(self.n)

    def _compressive_candidates(self, sig, st):
        return np.flatnonzero(self.compressive.comp)


@pytest.mark.parametrize("variant", ["linear", "exponential", "compressive", "snapback", "uniform"])
def test_fast_path_equals_full_law(variant):
    """The elastic fast path (exact s1 only on candidate cells) is bit-identical to the full law;
    "uniform" (one phase): the scalar-moduli C eps is bit-identical to the per-cell arrays; the
    in-place update equals the pure one."""
    rng = np.random.default_rng(7)
    n, nstep = 600, 80
    soft = (np.arange(n) % 5 == 0) & (variant != "uniform")  # every 5th cell polymer-like
    lam = np.where(soft, 2.0e9, LAM)
    mu = np.where(soft, 0.8e9, MU)
    ft = np.where(soft, np.inf, FT)
    h = rng.uniform(2e-5, 1.5e-3 if variant == "snapback" else 1.5e-4, n)
    kw = dict(law="exponential" if variant == "exponential" else "linear", warn=False)
    if variant == "compressive":
        kw.update(f_c=np.where(np.arange(n) % 5 == 0, np.inf, 0.9 * FT), phi_deg=30.0, G_c=5 * GF)
    fast = CellLaw.build(lam, mu, ft, np.full(n, GF), h, **kw)
    full = FullLaw(fast.tensile, fast.compressive)
    assert (fast.uniform is not None) == (variant == "uniform") and full.uniform is None
    hist = _random_history(rng, n, nstep, FT / M)
    fast_sig = np.empty((3, n))
    a, b, c = fast.initial_state(), full.initial_state(), fast.initial_state()
    for k in range(nstep):
        e = np.ascontiguousarray(hist[k].T)                 # component-major as in the explicit step
        s_fast, a = fast.update(e.T, a, out=fast_sig.T, inplace=True)
        s_full, b = full.update(hist[k].copy(), b)
        s_pure, c2 = fast.update(hist[k].copy(), c)
        if c2 is not c:                                      # the pure update left c unchanged
            assert c2.omega.sum() >= c.omega.sum() and c2.kappa.sum() >= c.kappa.sum()
        c = c2
        np.testing.assert_array_equal(s_fast, s_full)
        np.testing.assert_array_equal(s_pure, s_full)
    for name in ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc", "damaged", "crushed"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_array_equal(getattr(c, name), getattr(b, name), err_msg=name)
    # the history is not trivial: cells damaged, some broken, some stayed elastic, compression seen
    om = a.omega[ft < np.inf]
    assert np.count_nonzero(om > 0) > 50 and np.count_nonzero(om == 0) > 20
    assert np.count_nonzero(om > 0.99) > 5
    assert np.min(hist[..., 0] + hist[..., 1]) < -FT / M
    if variant == "compressive":
        assert np.count_nonzero(a.omega_c > 0) > 5
    if variant == "snapback":
        assert fast.tensile.n_snapback > 20


def test_pure_update_keeps_the_state():
    """update(eps, state) without inplace never modifies the state passed in."""
    m = law(n=4, h=1e-4, f_c=FC, phi_deg=30.0, G_c=GC)
    st = m.state
    before = {k: v.copy() for k, v in st.per_cell().items()}
    eps = np.array([[3 * FT / M, 0, 0], [0, 2 * FT / M, 0], [-3 * FC / EB, 3 * LAM / M * FC / EB, 0], [0, 0, 0]])
    _, new = m.law.update(eps, st)
    assert new is not st and new.omega[0] > 0 and new.omega_c[2] > 0
    for k, v in st.per_cell().items():
        np.testing.assert_array_equal(v, before[k], err_msg=k)
    _, same = m.law.update(np.zeros((4, 3)), st)
    assert same is st                                          # nothing grew: no copy
