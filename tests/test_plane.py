"""--plane stress|strain: plane-stress elastic homogenisation, explicit law and stable step, records."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import bounds, mesh
from rvehom.elastic import homogenise
from rvehom.errors import InputError
from rvehom.explicit import ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import MaterialSet, ceramic, in_plane, plane_stress_equivalent, polymer
from rvehom.periodic import box_rve

_cache = {}


def rve(name):
    if name not in _cache:
        _cache[name] = mesh.load(MESHES / name)
    return _cache[name]


def C_plane_stress(E, nu):
    """Isotropic plane-stress stiffness, Voigt [11, 22, 12], engineering shear (written out)."""
    f = E / (1 - nu ** 2)
    return np.array([[f, f * nu, 0.0], [f * nu, f, 0.0], [0.0, 0.0, f * (1 - nu) / 2]])


@pytest.mark.parametrize("bc", ["periodic", "traction", "kinematic", "simplified"])
def test_homogeneous_plane_stress_gives_E_and_nu(bc):
    m = polymer(E=70e9, nu=0.3)
    r = homogenise(rve("hexagonal_90.msh"), MaterialSet(m, m), bc=bc, plane="stress")
    assert r.E_star == pytest.approx(m.E, rel=1e-10)
    assert r.nu_star == pytest.approx(m.nu, rel=1e-10)
    ok = np.isfinite(r.C)
    assert np.abs(r.C[ok] - C_plane_stress(m.E, m.nu)[ok]).max() < 1e-10 * m.E
    assert r.plane == "stress" and r.to_dict()["plane"] == "stress"
    assert r.inputs["options"]["plane"] == "stress"
    for est in r.bounds.values():
        assert est["E"] == pytest.approx(m.E, rel=1e-10) and est["nu"] == pytest.approx(m.nu, rel=1e-10)


def test_plane_stress_laminate_is_exact():
    """The laminate's exact C* built from the phases' plane-stress stiffness (not the equivalence)."""
    r = homogenise(rve("laminate_95.msh"), MaterialSet(), plane="stress")
    phases = [(r.vf, C_plane_stress(ceramic().E, ceramic().nu)), (1 - r.vf, C_plane_stress(polymer().E, polymer().nu))]
    exact = [bounds._laminate(phases, [1 - n], [n, 2], 3) for n in (0, 1)]
    err = min(np.abs(r.C - e).max() / np.abs(e).max() for e in exact)
    assert err < 1e-8
    # plane stress is softer than plane strain for the same phases
    assert r.C[0, 0] < homogenise(rve("laminate_95.msh"), MaterialSet()).C[0, 0]


def test_plane_strain_is_the_default_and_untouched():
    ms = MaterialSet()
    assert in_plane(ms, "strain") is ms
    a, b = homogenise(rve("rectangular_95.msh"), ms), homogenise(rve("rectangular_95.msh"), ms, plane="strain")
    assert np.array_equal(a.C, b.C) and a.E_star == b.E_star and a.plane == "strain"


def test_equivalent_phase_has_the_reduced_lame_constant():
    m = ceramic()
    lam, mu = m.lame
    e = plane_stress_equivalent(m)
    assert e.lame[1] == pytest.approx(mu, rel=1e-13)
    assert e.lame[0] == pytest.approx(2 * lam * mu / (lam + 2 * mu), rel=1e-13)
    assert e.G_f == pytest.approx(m.K_IC ** 2 / m.E, rel=1e-13)        # plane-stress eq 25
    assert e.f_t == m.f_t and e.rho == m.rho
    assert e.wave_speed == pytest.approx(np.sqrt(m.E / ((1 - m.nu ** 2) * m.rho)), rel=1e-13)


def test_refusals():
    with pytest.raises(InputError, match="plane"):
        homogenise(rve("3d/laminate_3d_80.msh"), MaterialSet(), plane="stress")
    with pytest.raises(InputError, match="--plane"):
        in_plane(MaterialSet(ceramic(f_c=2.5e9)), "stress")
    with pytest.raises(InputError, match="plane"):
        homogenise(rve("rectangular_95.msh"), MaterialSet(), plane="membrane")


def test_explicit_plane_stress_slope_and_stable_step():
    """A homogeneous cell under eps11 only: sigma11 / eps11 = E / (1 - nu^2) (plane stress) vs
    lambda + 2 mu (plane strain); the element bound of dt_crit grows."""
    m = ceramic(f_t=None)
    cell = box_rve((6, 6))
    out = {}
    for plane in ("strain", "stress"):
        mats = in_plane(MaterialSet(m, m), plane)
        model = ExplicitRVE(cell, mats, StrainPath(0.0, 10.0))
        h = model.run(2e-6, n_output=4)
        r = h.rows[-1]
        out[plane] = (r["sig11"] / r["eps11"], r["sig22"] / r["eps11"], model.dt_crit_element)
    lam, mu = m.lame
    assert out["strain"][0] == pytest.approx(lam + 2 * mu, rel=1e-6)
    assert out["stress"][0] == pytest.approx(m.E / (1 - m.nu ** 2), rel=1e-6)
    assert out["stress"][1] == pytest.approx(m.nu * m.E / (1 - m.nu ** 2), rel=1e-6)
    # K = lam K_lam + mu K_mu: the softer plane-stress operator (lam* < lam, same mu) has a larger
    # stable step, by at most sqrt(lam / lam*) (the largest ratio of the two quadratic forms)
    ratio = out["stress"][2] / out["strain"][2]
    lam_s = 2 * lam * mu / (lam + 2 * mu)
    assert 1.0 + 1e-3 < ratio <= np.sqrt(lam / lam_s) * (1 + 1e-12)


def test_strength_cli_records_plane(tmp_path):
    from rvehom.cli import main
    out = tmp_path / "s"
    args = ["strength", "--mesh", str(MESHES / "rectangular_95.msh"), "--rate", "1000", "--strain-end", "6e-4",
            "--n-output", "4", "--no-refine", "--plane", "stress", "-o", str(out), "--quiet"]
    assert main(args) == 0
    res = json.loads((out / "peak.json").read_text())
    assert res["plane"] == "stress" and res["inputs"]["strength"]["plane"] == "stress"
    assert res["elastic"]["plane"] == "stress"
    el = homogenise(rve("rectangular_95.msh"), MaterialSet(), plane="stress")
    assert res["elastic"]["E_star_Pa"] == pytest.approx(el.E_star, rel=1e-12)


def test_checkpoint_key_and_scene_hash():
    from rvehom.strength import StrengthParams, checkpoint_key
    from rvehom.sweep import case_hash, make_cases, parse_scene
    r = rve("rectangular_95.msh")
    k0 = checkpoint_key(r, MaterialSet(), StrengthParams(), 1)
    k1 = checkpoint_key(r, MaterialSet(), StrengthParams(plane="stress"), 1)
    assert "plane" not in k0 and k1["plane"] == "stress"
    base = {"mesh": {"file": str(MESHES / "rectangular_95.msh")}, "load": {"thetas": [0], "rates": [100]}}
    hashes = {}
    for plane in (None, "strain", "stress"):
        d = json.loads(json.dumps(base))
        if plane:
            d["load"]["plane"] = plane
        sc = parse_scene(d)
        case = make_cases(sc)[0]
        case.mesh_sha256 = "x"
        hashes[plane] = case_hash(case, sc)
    assert hashes[None] == hashes["strain"] != hashes["stress"]
    with pytest.raises(InputError, match="load.plane"):
        parse_scene({**base, "load": {"plane": "x"}})


def test_study_stage_hashes_follow_plane():
    from rvehom.study import parse_study, stages
    base = {"name": "p", "mesh": {"file": str(MESHES / "rectangular_95.msh"), "label": "r"}, "elastic": {},
            "sweep": {"load": {"thetas": [0], "rates": [1000]}}}
    plain = {s.key: s.inputs for s in stages(parse_study(json.loads(json.dumps(base))))}
    d = json.loads(json.dumps(base))
    d["elastic"]["plane"] = "stress"
    d["sweep"]["load"]["plane"] = "stress"
    ps = {s.key: s.inputs for s in stages(parse_study(d))}
    assert "plane" not in plain["elastic-r"] and "plane" not in plain["sweep"]
    assert ps["elastic-r"]["plane"] == "stress" and ps["sweep"]["plane"] == "stress"
    d["elastic"]["plane"] = "flat"
    with pytest.raises(InputError, match="elastic.plane"):
        parse_study(d)
