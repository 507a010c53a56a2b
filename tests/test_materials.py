import math

import numpy as np
import pytest

from rvehom.errors import InputError
from rvehom.materials import E_nu_from_C, ceramic, load_materials, plane_strain_C, polymer


def test_fracture_energy_eq25():
    c = ceramic()
    assert c.G_f == pytest.approx((1 - 0.21 ** 2) * 3.5e6 ** 2 / 304e9, rel=1e-14)
    assert 38 < c.G_f < 39  # (1 - nu^2) K_IC^2 / E: about 38.5 N/m
    assert polymer().f_t is None


def test_E_nu_roundtrip_from_plane_strain_C():
    for E, nu in ((304e9, 0.21), (25e9, 0.16), (1.0, 0.45)):
        E2, nu2 = E_nu_from_C(plane_strain_C(E, nu))
        assert E2 == pytest.approx(E, rel=1e-13) and nu2 == pytest.approx(nu, rel=1e-13)


def test_bad_inputs_named(tmp_path):
    with pytest.raises(InputError, match=r"ceramic.nu = 0.6"):
        ceramic(nu=0.6)
    with pytest.raises(InputError, match="polymer.E"):
        polymer(E=-1)
    f = tmp_path / "m.toml"
    f.write_text("[ceramic]\nE = 4e11\n[polymer]\nf_t = 5e7\n")
    ms = load_materials(f, {"ceramic": {"nu": 0.25}})
    assert ms.ceramic.E == 4e11 and ms.ceramic.nu == 0.25 and ms.polymer.f_t == 5e7
    f.write_text("[ceramic]\nYoung = 4e11\n")
    with pytest.raises(InputError, match="Young"):
        load_materials(f)


def test_snapback_size_matches_numerics_note():
    c = ceramic()
    assert c.snapback_size() == pytest.approx(2 * c.E * c.G_f / 250e6 ** 2)
    assert 3.5e-4 < c.snapback_size() < 3.9e-4
    assert math.isclose(c.wave_speed, math.sqrt((c.lame[0] + 2 * c.lame[1]) / c.rho))
    assert np.allclose(c.C_plane_strain(), c.C_plane_strain().T)


def test_compressive_fields_validated_and_cli(tmp_path):
    import argparse

    from rvehom.commands.options import add_material_arguments, materials_from_args
    from rvehom.materials import GC_RATIO_DEFAULT
    c = ceramic()
    assert c.f_c is None and not c.compressive and c.to_dict()["G_c"] is None
    c = ceramic(f_c=2.5e9)
    assert c.compressive and c.phi_deg == 30.0 and c.G_c == pytest.approx(GC_RATIO_DEFAULT * c.G_f)
    assert c.mc_k == pytest.approx(3.0)
    p = math.radians(30.0)
    assert 2 * c.mc_cohesion() * math.cos(p) / (1 - math.sin(p)) == pytest.approx(2.5e9)
    with pytest.raises(InputError, match=r"ceramic.f_c"):
        ceramic(f_c=-1.0)
    with pytest.raises(InputError, match=r"ceramic.f_c"):
        ceramic(f_c=1e8)                                    # below f_t = 250 MPa
    with pytest.raises(InputError, match=r"ceramic.phi_deg"):
        ceramic(f_c=2.5e9, phi_deg=95.0)
    with pytest.raises(InputError, match=r"ceramic.G_c"):
        ceramic(f_c=2.5e9, G_c_given=0.0)
    with pytest.raises(InputError, match=r"G_c"):
        polymer(f_c=1e9, K_IC=None)                         # no G_f to scale from
    f = tmp_path / "m.toml"
    f.write_text("[ceramic]\nf_c = 2.5e9\nphi_deg = 35.0\nG_c = 5000.0\n")
    ms = load_materials(f)
    assert (ms.ceramic.f_c, ms.ceramic.phi_deg, ms.ceramic.G_c) == (2.5e9, 35.0, 5000.0)
    ap = argparse.ArgumentParser()
    add_material_arguments(ap)
    args = ap.parse_args(["--ceramic-f_c", "2e9", "--ceramic-phi_deg", "25", "--ceramic-G_c", "3000"])
    ms = materials_from_args(args)
    assert (ms.ceramic.f_c, ms.ceramic.phi_deg, ms.ceramic.G_c) == (2e9, 25.0, 3000.0)
    assert materials_from_args(ap.parse_args([])).ceramic.f_c is None


def test_materials_input_names_the_option(tmp_path):
    """A bad value names the option or file key it came from; a boolean or a string is refused."""
    import argparse

    from rvehom.commands.options import add_material_arguments, materials_from_args
    ap = argparse.ArgumentParser()
    add_material_arguments(ap)
    with pytest.raises(InputError, match=r"^--polymer-nu = 0\.5 "):
        materials_from_args(ap.parse_args(["--polymer-nu", "0.5"]))
    f = tmp_path / "m.toml"
    f.write_text("[ceramic]\nE = true\n")
    with pytest.raises(InputError, match=r"\[ceramic\] E = True"):
        load_materials(f)
    f.write_text("[ceramic]\nE = '3e11'\n")
    with pytest.raises(InputError, match=r"\[ceramic\] E"):
        load_materials(f)
    f.write_text("[ceramic\nE = 3e11\n")
    with pytest.raises(InputError, match=r"valid TOML"):
        load_materials(f)
