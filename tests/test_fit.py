"""rvehom.fit: synthetic Modified Mohr-Coulomb + cut-off recovery, eq 21 checks, DIF laws, G_f, cards."""

import json
import math
import warnings

import numpy as np
import pytest
from scipy.optimize import brentq

from rvehom import fit
from rvehom.errors import InputError

C_TRUE, PHI_TRUE, ST_TRUE = 60e6, 30.0, 30e6        # k = 3, sigma_c = 207.8 MPa, sigma_c/k = 69.3 MPa
ANGLES = (0, 20, 45, 70, 90, 110, 135, 150, 160, 170, 190, 225, 235, 250, 280, 315, 320, 330, 340)


def synthetic_points(c, phi, st, angles=ANGLES, out_of_plane="ignore"):
    """Points on max(f_MC, f_R) = 0 along stress rays, found by root bracketing (not ray_limits)."""
    pts = []
    for a in angles:
        d = np.array([[math.cos(math.radians(a)), math.sin(math.radians(a))]])

        def f(lam):
            s1, s3 = fit.major_minor(lam * d, out_of_plane)
            return float(fit.mmc_function(s1, s3, c, phi, st)[0])

        if f(1e10) < 0:        # the ray never leaves the surface (open in-plane MC in compression)
            continue
        lam = brentq(f, 0.0, 1e10, xtol=1e-6, rtol=1e-14)
        pts.append(lam * d[0])
    return np.array(pts)


def test_k_sigma_c_round_trip():
    k, sc = fit.mc_k_sigma_c(50.83e6, 35.64)
    assert k == pytest.approx((1 + math.sin(math.radians(35.64))) / (1 - math.sin(math.radians(35.64))))
    assert sc == pytest.approx(2 * 50.83e6 * math.cos(math.radians(35.64)) / (1 - math.sin(math.radians(35.64))))
    c, phi = fit.mc_c_phi(k, sc)
    assert c == pytest.approx(50.83e6, rel=1e-12) and phi == pytest.approx(35.64, rel=1e-12)


@pytest.mark.parametrize("mode", ["ignore", "zero", 0.2])
def test_recovers_mc_and_cutoff_exactly(mode):
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, out_of_plane=mode)
    assert len(pts) >= 10
    with warnings.catch_warnings():
        warnings.simplefilter("error", fit.FitWarning)      # consistent law: no warning
        r = fit.fit_modified_mc(pts, out_of_plane=mode)
    assert r.c == pytest.approx(C_TRUE, rel=1e-6)
    assert r.phi_deg == pytest.approx(PHI_TRUE, rel=1e-6)
    assert r.sigma_t == pytest.approx(ST_TRUE, rel=1e-9)
    assert r.rms_mc < 1.0 and r.rms_cutoff < 1.0
    assert r.checks["eq21_ok"] and r.checks["apex_ok"] and r.checks["cutoff_active"]


def test_quadrant_assignment_is_wrong_where_cutoff_governs_mixed_points():
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE)
    q = fit.fit_modified_mc(pts, assign="quadrant", warn=False)
    a = fit.fit_modified_mc(pts, assign="active")
    # theta 110: sigma_1 = 0.94, sigma_3 = -0.34 of the ray: the cut-off is met first
    assert abs(q.c - C_TRUE) / C_TRUE > 0.05
    assert abs(a.c - C_TRUE) / C_TRUE < 1e-6
    assert len(a.cutoff_points) > len(q.cutoff_points)


def test_noisy_points_recovered_to_a_few_percent():
    rng = np.random.default_rng(3)
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=np.arange(0, 360, 7.5), out_of_plane="zero")
    noisy = pts * (1 + 0.01 * rng.standard_normal(pts.shape))
    r = fit.fit_modified_mc(noisy, out_of_plane="zero")
    assert r.c == pytest.approx(C_TRUE, rel=0.05)
    assert r.phi_deg == pytest.approx(PHI_TRUE, abs=1.5)
    assert r.sigma_t == pytest.approx(ST_TRUE, rel=0.02)


def test_envelope_passes_through_the_points():
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, out_of_plane="zero")
    env = fit.envelope_2d(C_TRUE, PHI_TRUE, ST_TRUE, out_of_plane="zero", n=20001)
    ang_env = np.arctan2(env[:, 1], env[:, 0])
    for p in pts:
        i = np.argmin(np.abs(np.angle(np.exp(1j * (ang_env - math.atan2(p[1], p[0]))))))
        assert np.linalg.norm(env[i]) == pytest.approx(np.linalg.norm(p), rel=2e-3)


def test_surface_points_axis_assignment():
    p = fit.surface_points([100.0, -5.0], [-30.0, 80.0], [0.0, 0.0])
    assert np.allclose(p, [[100.0, -30.0], [-5.0, 80.0]])
    a, b, ang = fit.principal_in_plane([0.0], [0.0], [10.0])      # pure shear
    assert a[0] == pytest.approx(10.0) and b[0] == pytest.approx(-10.0) and ang[0] == pytest.approx(math.pi / 4)


def test_eq21_violation_warns_with_numbers():
    # the paper's Table 3: c 50.83 MPa, phi 35.64 deg, sigma_t 210 MPa violates eq 21 (bound 26.1 MPa)
    chk = fit.check_consistency(50.83e6, 35.64, 210e6)
    assert not chk["eq21_ok"] and not chk["apex_ok"] and not chk["cutoff_active"]
    assert chk["eq21_bound_Pa"] == pytest.approx(26.1e6, rel=2e-3)
    with pytest.warns(fit.FitWarning, match="eq 21 violated"):
        fit.consistency_warnings(chk, 210e6)
    pts = synthetic_points(C_TRUE, PHI_TRUE, 50e6)                  # eq 21 bound is 34.6 MPa
    with pytest.warns(fit.FitWarning, match="eq 21"):
        r = fit.fit_modified_mc(pts)
    assert r.sigma_t == pytest.approx(50e6, rel=1e-9)
    assert any("eq 21" in n for n in r.notes)


def test_input_validation_names_input_value_range():
    with pytest.raises(InputError, match=r"phi_deg = 95.*\(0.0, 90.0\)"):
        fit.check_mc(1e6, 95.0)
    with pytest.raises(InputError, match="c = -1"):
        fit.mc_k_sigma_c(-1.0, 30.0)
    with pytest.raises(InputError, match="sig22"):
        fit.principal_in_plane([1.0], [float("nan")], [0.0])
    with pytest.raises(InputError, match="array lengths"):
        fit.principal_in_plane([1.0, 2.0], [1.0], [0.0])
    with pytest.raises(InputError, match="out_of_plane"):
        fit.major_minor(np.ones((2, 2)), out_of_plane="nope")
    with pytest.raises(InputError, match="rates"):
        fit.dif_values([0.0, 10.0], [1.0, 2.0])
    with pytest.raises(InputError, match="cell_size"):
        fit.fracture_energy_from_curve([0, 1, 2], [0, 1, 0], 0.0)
    with pytest.raises(InputError, match="card c"):
        fit.abaqus_card("x", {"c": None, "phi_deg": 30, "sigma_t": 1e6})


def test_not_determinable_reported():
    r = fit.fit_modified_mc(np.array([[100e6, 0.0], [0.0, 100e6], [80e6, 80e6]]))
    assert r.c is None and r.phi_deg is None
    assert r.sigma_t == pytest.approx(280e6 / 3)        # mean major stress
    assert any("not determinable" in n for n in r.notes)


def test_dif_jh2_recovery():
    rates = np.array([1.0, 10.0, 100.0, 1000.0])
    dif = 1 + 0.05 * np.log(rates)
    strength = 200e6 * dif
    t = fit.dif_table(rates, strength, reference_strength=200e6)
    assert t["jh2"]["C"] == pytest.approx(0.05, rel=1e-12)
    assert [r["dif"] for r in t["rows"]] == pytest.approx(dif.tolist(), rel=1e-12)
    md = fit.dif_markdown(t)
    assert "| 1000 |" in md and "JH-2" in md
    assert fit.dif_csv(t).splitlines()[0].startswith("rate,dif,strength,")


def test_dif_bilinear_recovery():
    rates = np.array([0.1, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0])
    dif = fit.bilinear_loglog(rates, 0.1, 0.02, 0.33, 30.0)
    b = fit.fit_bilinear_loglog(rates, dif, n_grid=2001)
    assert b["law"] == "bilinear"
    assert b["rate_t"] == pytest.approx(30.0, rel=0.01)
    assert b["slope_lo"] == pytest.approx(0.02, abs=2e-3) and b["slope_hi"] == pytest.approx(0.33, abs=5e-3)
    assert b["rms_log"] < 2e-3
    # reference at the lowest rate
    d, r0, s0 = fit.dif_values(rates, 5.0 * dif)
    assert r0 == 0.1 and d[0] == pytest.approx(1.0)


def test_paper_table4_dif_fits():
    rates = [1, 10, 100, 1000]
    st = np.array([252.40, 262.93, 283.96, 357.58]) * 1e6
    t = fit.dif_table(rates, st, reference_strength=210.33e6)
    assert [r["dif"] for r in t["rows"]] == pytest.approx([1.20, 1.25, 1.35, 1.70], abs=0.006)
    assert t["bilinear"]["law"] == "bilinear" and t["bilinear"]["slope_hi"] > t["bilinear"]["slope_lo"]


def test_fracture_energy_triangle():
    L = 0.0204
    e = np.linspace(0, 3e-3, 301)
    ep, sp, ef = 1e-3, 200e6, 3e-3
    s = np.where(e <= ep, sp * e / ep, sp * (ef - e) / (ef - ep))
    g = fit.fracture_energy_from_curve(e, s, L)
    assert g["G_f"] == pytest.approx(L * 0.5 * sp * ef, rel=1e-9) and g["complete"]
    # stopped half-way down: unloading-line area, flagged as a lower bound
    k = e <= 2e-3
    g2 = fit.fracture_energy_from_curve(e[k], s[k], L)
    expect = L * (0.5 * sp * ep + 0.5 * (sp + 100e6) * 1e-3 - 0.5 * (100e6) ** 2 / (sp / ep))
    assert g2["G_f"] == pytest.approx(expect, rel=1e-9) and not g2["complete"]


def test_dilation_from_synthetic_curve():
    C2 = np.array([[300e9, 60e9], [60e9, 300e9]])
    n = 200
    t = np.linspace(0, 1, n)
    # elastic strain from stress + an inelastic flow with sin(psi) = 0.2 after the peak (row 100)
    sig = np.column_stack([-100e6 * np.minimum(t, 0.5) * 2, 20e6 * np.minimum(t, 0.5) * 2])
    lam = np.maximum(t - 0.5, 0.0) * 1e-3
    s = 0.2
    dep = np.column_stack([lam * (s - 1) / 2, lam * (s + 1) / 2])   # d eps_a + d eps_b = s * (d eps_a - d eps_b)
    eps = sig @ np.linalg.inv(C2).T + dep
    curve = {"eps11": eps[:, 0], "eps22": eps[:, 1], "sig11": sig[:, 0], "sig22": sig[:, 1]}
    d = fit.dilation_angle(curve, C2, peak_index=int(np.searchsorted(t, 0.5)), window=10.0)
    assert d["psi_deg"] == pytest.approx(math.degrees(math.asin(0.2)), rel=1e-6)
    assert fit.dilation_angle(curve, C2, peak_index=n - 1)["psi_deg"] is None


def test_elastic_from_curves():
    C2 = np.array([[300e9, 60e9], [60e9, 280e9]])
    curves, dirs = [], []
    for th in (0.0, 90.0, 45.0):
        d = np.array([math.cos(math.radians(th)), math.sin(math.radians(th)), 0.0])
        e = np.outer(np.linspace(0, 1e-3, 50), d[:2])
        sg = e @ C2.T
        curves.append({"eps11": e[:, 0], "eps22": e[:, 1], "sig11": sg[:, 0], "sig22": sg[:, 1]})
        dirs.append(d)
    C = fit.elastic_from_curves(curves, [49, 49, 49], dirs)
    assert np.allclose(C, C2, rtol=1e-10)
    E, nu = fit.E_nu_from_C2(C)
    assert nu == pytest.approx(60 / 360)


def test_cards():
    props = {"E": 271e9, "nu": 0.197, "rho": 3090.0, "c": 50.83e6, "phi_deg": 35.64, "psi_deg": None,
             "sigma_t": 210e6, "G_f": 121.0}
    txt = fit.abaqus_card("ceramic_composite", props, {"rows": [{"rate": 1.0, "dif": 1.2, "strength": 252.4e6}],
                                                     "jh2": {"C": 0.05, "rate0": 1.0}})
    lines = txt.splitlines()
    i = lines.index("*MOHR COULOMB")
    assert lines[i + 1].split(",")[0].strip() == "35.64"
    assert lines[lines.index("*MOHR COULOMB HARDENING") + 1].startswith(" 5.083e+07")
    assert lines[lines.index("*TENSION CUTOFF") + 1].startswith(" 2.1e+08")
    assert "dilation angle not determinable" in txt
    card = fit.json_card("ceramic_composite", props)
    json.dumps(card)
    assert card["parameters"]["phi_deg"] == 35.64


def test_strength_point_tension_compression_and_censored():
    n = 100
    t = np.linspace(0, 1, n)
    # mixed path: sig22 tensile peaks at row 40 then softens, sig11 compressive keeps growing
    s22 = np.where(t <= 0.4, 100e6 * t / 0.4, 100e6 * np.maximum(0.0, 1 - (t - 0.4) / 0.3))
    s11 = -300e6 * t
    cv = {"eps11": -1e-3 * t, "eps22": 1e-3 * t, "sig11": s11, "sig22": s22}
    d = (-math.sqrt(0.5), math.sqrt(0.5), 0.0)
    sp = fit.strength_point(cv, d)
    assert sp["kind"] == "tension_peak" and sp["index"] == int(np.argmax(s22)) and sp["reached"]
    # biaxial compression without failure: path peak at the end, not reached
    cv2 = {"eps11": -1e-3 * t, "eps22": -1e-3 * t, "sig11": -300e6 * t, "sig22": -300e6 * t}
    sp2 = fit.strength_point(cv2, (-math.sqrt(0.5), -math.sqrt(0.5), 0.0))
    assert sp2["kind"] == "path_peak" and sp2["index"] == n - 1 and not sp2["reached"]


def test_mirror_points_do_not_determine_mc():
    # theta 135 and 315 give the same (sigma_1, sigma_3): one direction, no MC line
    pts = np.array([[100e6, 20e6], [20e6, 100e6], [95e6, 95e6], [-100e6, 100e6], [100e6, -100e6]])
    r = fit.fit_modified_mc(pts)
    assert r.c is None and r.sigma_t is not None
    assert any("spanning" in n for n in r.notes)
