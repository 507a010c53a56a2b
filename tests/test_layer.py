"""The layer model (rvehom.layer, `rvehom layer`): tiling, the homogeneous check (both models the
same to round-off), the card refusal, 1 vs 2 MPI ranks, the quadrilateral element, the CLI outputs."""

import json

import numpy as np
import pytest
from conftest import MESHES
from mpi4py import MPI

from rvehom import layer as L
from rvehom import mesh as meshmod
from rvehom.cli import main
from rvehom.errors import InputError
from rvehom.materials import MaterialSet, ceramic

MESH = MESHES / "laminate_90.msh"


@pytest.fixture(scope="module")
def rve():
    return meshmod.load(str(MESH), comm=MPI.COMM_SELF)


@pytest.fixture(scope="module")
def arrays(rve):
    return L.rve_arrays(rve)


def _boundary_length(m):
    e = np.sort(np.concatenate([m.cells[:, [0, 1]], m.cells[:, [1, 2]], m.cells[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    b = u[c == 1]
    return float(np.linalg.norm(m.X[b[:, 0]] - m.X[b[:, 1]], axis=1).sum()), int(c.max())


@pytest.mark.parametrize("nx,ny", [(1, 1), (3, 2)])
def test_tiling_cells_vf_and_matching(arrays, rve, nx, ny):
    X, cells, tag, _, (a, b) = arrays
    m = L.tile(X, cells, tag, (a, b), nx, ny)
    assert m.n_cells == nx * ny * cells.shape[0]
    assert m.vf() == pytest.approx(rve.vf, rel=1e-12)
    assert m.areas().sum() == pytest.approx(nx * ny * a * b, rel=1e-12)
    for t in (1, 2):
        assert np.count_nonzero(m.tag == t) == nx * ny * np.count_nonzero(tag == t)
    # node-matched: only the outline is a boundary (no internal seams), no edge used 3 times
    perim, cmax = _boundary_length(m)
    assert perim == pytest.approx(2 * (nx * a + ny * b), rel=1e-9)
    assert cmax == 2
    assert np.all(L._signed_areas(m.X, m.cells) > 0)


def test_rectangle_outline(arrays):
    a, b = arrays[4]
    m = L.rectangle((a, b), 4, 2, 3)
    assert m.n_cells == 2 * (4 * 3) * (2 * 3)
    assert m.areas().sum() == pytest.approx(8 * a * b, rel=1e-12)
    assert np.bincount(m.tile).tolist() == [18] * 8


def _homogeneous():
    c = ceramic()
    return MaterialSet(c, c.replace(name="polymer"))


def test_homogeneous_material_both_models_identical(rve, arrays):
    """Both phases the same, the card = the phase (C* from the cell, sigma_t = f_t, G_f): on the
    same mesh the two models give the same curve to round-off up to the peak (the first damage
    included); after it a uniform strip localises where round-off decides (C* is the phase's C to
    1e-12), so only the peak and the energies are compared there."""
    from rvehom import elastic
    mats = _homogeneous()
    er = elastic.homogenise(rve, mats)
    C_exact = mats.ceramic.C_plane_strain()
    assert np.allclose(er.C, C_exact, rtol=1e-9, atol=1e-9 * C_exact.max())
    card = {"parameters": {"sigma_t": mats.ceramic.f_t, "G_f": mats.ceramic.G_f}}
    params = L.params_from_card(card, er.C, L.mean_density(arrays, mats))
    assert params.rho == pytest.approx(mats.ceramic.rho)
    load = L.LoadSpec("tension", rate=2.0, t_end=4.0e-5, ramp=1.0e-5, n_out=100)
    out = L.run_layer(rve, mats, lambda: params, 2, 1, load, hom_mesh="tiled", band="energy")
    r, h = out["runs"]["resolved"].curves, out["runs"]["homogenised"].curves
    assert out["runs"]["resolved"].first_damage is not None          # the run reaches damage
    scale = np.abs(r["load"]).max()
    ip = int(np.argmax(r["load"]))
    assert r["t"][ip] > out["runs"]["resolved"].first_damage["t"]
    assert np.max(np.abs(r["load"][: ip + 1] - h["load"][: ip + 1])) <= 1e-7 * scale
    assert np.allclose(r["t"][: ip + 1], h["t"][: ip + 1], rtol=1e-9, atol=0)
    assert h["D"][-1] == pytest.approx(r["D"][-1], rel=0.05)
    assert out["errors"]["stiffness"] == pytest.approx(0.0, abs=1e-9)
    assert out["errors"]["peak_load"] == pytest.approx(0.0, abs=1e-7)
    # the ledger closes on both
    for k in ("resolved", "homogenised"):
        assert out["runs"][k].info["energy_balance_error"] < 0.02


def test_homogeneous_static_stiffness_coarse_equals_tiled(rve, arrays):
    """Uniform tension of a homogeneous strip is exact in P1: the coarse and the tiled meshes
    give the same static stiffness (round-off), equal to E' b / L (plane strain, free sides)."""
    mats = _homogeneous()
    C = mats.ceramic.C_plane_strain()
    params = L.HomogenisedParams(C, mats.ceramic.rho, 1e8, 40.0)
    load = L.LoadSpec("tension")
    res_mesh, res_law, res_rho = L.resolved_model(arrays, mats, 3, 2)
    hm, hl, hr = L.homogenised_model(params, arrays[4], 3, 2, per_cell=2)
    Kr = L.static_stiffness(res_mesh, L.Operators(res_mesh, res_rho), res_law.stiffness(), load)
    Kh = L.static_stiffness(hm, L.Operators(hm, hr), hl.stiffness(), load)
    E, nu = mats.ceramic.E, mats.ceramic.nu
    Ex = E / (1 - nu ** 2)
    Lx, Ly = hm.lengths
    assert Kh == pytest.approx(Kr, rel=1e-9)
    assert Kh == pytest.approx(Ex * Ly / Lx, rel=1e-9)


def test_impulse_gauge_sees_the_pulse():
    """A homogeneous plate in uniaxial strain: the gauge one cell inside the free face sees the
    compressive pulse (-P within 10 %) at the wave arrival time, then its tensile reflection."""
    c = ceramic(f_t=None)
    C = c.C_plane_strain()
    params = L.HomogenisedParams(C, c.rho, 1e12, 1e6)
    a = 0.0204
    cp = np.sqrt(C[0, 0] / c.rho)
    P, T = 100e6, 4e-6
    Lx = 8 * a
    load = L.LoadSpec("impulse", pressure=P, duration=T, t_end=2.2 * Lx / cp, n_out=400)
    m, law, rho = L.homogenised_model(params, (a, a), 8, 1, per_cell=8)
    r = L.run_model(m, law, rho, load)
    g, t = r.curves["gauge_sxx"], r.curves["t"]
    i = int(np.argmin(g))
    assert g[i] == pytest.approx(-P, rel=0.1)
    assert t[i] == pytest.approx((Lx - a) / cp + T / 2, rel=0.1)
    assert g.max() > 0.5 * P                       # the reflected tension reaches the gauge
    assert r.info["energy_balance_error"] < 0.02


def test_card_without_needed_parameters_is_refused():
    with pytest.raises(InputError, match="sigma_t"):
        L.params_from_card({"parameters": {"G_f": 40.0, "c": 1e8}}, np.eye(3), 1.0)
    with pytest.raises(InputError, match="G_f"):
        L.params_from_card({"parameters": {"sigma_t": 2e8, "G_f": None}}, np.eye(3), 1.0)
    with pytest.raises(InputError, match="parameters"):
        L.params_from_card({"name": "x"}, np.eye(3), 1.0)


def _scene(tmp_path, card: str, load: str = "tension", extra: str = ""):
    p = tmp_path / "scene.toml"
    p.write_text(f'[cell]\nmesh = "{MESH}"\n[layer]\nnx = 2\nny = 1\nload = "{load}"\nrate = 1.0\n'
                 f't_end = 4e-6\nramp = 2e-6\n{extra}\n{card}\n')
    return p


def test_cli_refuses_card_without_G_f(tmp_path, capsys):
    cj = tmp_path / "card.json"
    cj.write_text(json.dumps({"name": "m", "parameters": {"sigma_t": 2e8, "G_f": None, "c": 1e8}}))
    sc = _scene(tmp_path, f'[card]\nfile = "{cj}"')
    assert main(["layer", str(sc), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "G_f" in err and "missing" in err
    assert not (tmp_path / "o" / "layer.json").exists()


def test_cli_outputs(tmp_path):
    sc = _scene(tmp_path, "[card]\nsigma_t = 1.5e8\nG_f = 40.0", load="bending", extra='element = "quad"')
    assert main(["layer", str(sc), "-o", str(tmp_path / "o"), "--quiet"]) == 0
    d = json.loads((tmp_path / "o" / "layer.json").read_text())
    for f in ("curves.png", "damage_resolved.png", "damage_homogenised.png", "curves_resolved.csv"):
        assert (tmp_path / "o" / f).stat().st_size > 0
    assert set(d["wall_s"]) == {"resolved", "homogenised"} and d["speedup"] > 0
    assert {"stiffness", "peak_load", "first_failure_time"} <= set(d["errors"])
    assert d["inputs"]["scene_sha256"] and d["layer"]["load"]["kind"] == "bending"
    assert d["inputs"]["model_options"]["element"] == "quad" and d["models"]["homogenised"]["element"] == "quad"
    assert d["models"]["homogenised"]["points"] == 4 * d["models"]["homogenised"]["elements"]
    assert np.isfinite(d["errors"]["stiffness"])        # 2 x 1 deep beam, 2 P1 per cell: far off (docs)
    rows = (tmp_path / "o" / "curves_homogenised.csv").read_text().splitlines()
    assert rows[0].startswith("t,disp,load") and len(rows) >= 5


def test_mpi_one_vs_two_ranks_same_curves(tmp_path, mpi):
    """The law updates split over 2 ranks (contiguous blocks of elements), the nodal forces
    assembled from all stresses in one order: both models give the same curves on 1 and 2
    ranks (1e-10 relative; in fact bit for bit) through the peak and the softening, the same
    first damage / failure and the same final damage."""
    o1, o2 = tmp_path / "r1.json", tmp_path / "r2.json"
    mpi(1, ["tests/mpi_layer.py", str(o1)])
    mpi(2, ["tests/mpi_layer.py", str(o2)])
    a, b = json.loads(o1.read_text())[0], json.loads(o2.read_text())[0]
    assert a["ranks"] == 1 and b["ranks"] == 2
    assert a["models"]["homogenised_split_rows"]["curves"] == a["models"]["homogenised"]["curves"]
    for name in ("resolved", "homogenised", "homogenised_split_rows"):
        ma, mb = a["models"][name], b["models"][name]
        assert mb["ranks"] == 2 and ma["ranks"] == 1
        assert ma["peak_reached"] and ma["failed"] > 0            # the run goes through the peak and softens
        assert mb["steps"] == ma["steps"] and mb["dt"] == ma["dt"]
        for k, x in ma["curves"].items():
            x, y = np.asarray(x), np.asarray(mb["curves"][k])
            assert x.shape == y.shape
            assert np.max(np.abs(x - y)) <= 1e-10 * max(np.abs(x).max(), 1e-300), (name, k)
        for ev in ("first_damage", "first_failure"):
            assert mb[ev] == pytest.approx(ma[ev], rel=1e-10)
        assert mb["omega_sum"] == pytest.approx(ma["omega_sum"], rel=1e-10)
        assert mb["failed"] == ma["failed"]


def test_homogenised_law_is_C_star_before_damage_and_keeps_the_ledger():
    """HomogenisedLaw: sigma = C* eps exactly before damage for an anisotropic C*; a coarse strip
    cracks at sigma_t (peak = sigma_t x height within 3 %) and its energy ledger closes."""
    D = np.array([[2.99e11, 4.04e10, 0.0], [4.04e10, 1.57e11, 0.0], [0.0, 0.0, 6.08e10]])   # laminate-like
    p = L.HomogenisedParams(D, 3000.0, 1.0e8, 40.0)
    area = np.full(5, 1e-5)
    law = p.law(area)
    eps = np.random.default_rng(1).normal(scale=1e-5, size=(5, 3))
    sig, _ = law.update(eps, law.initial_state())
    assert np.allclose(sig, eps @ D.T, rtol=1e-12, atol=1e-9)
    lam, mu = L.isotropic_standin(D)
    C0 = np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])
    assert np.allclose(law.A.T @ C0 @ law.A, D, rtol=1e-10, atol=1e-6 * D.max())
    a = 0.0204
    for C in (D, np.array([[2.02e11, 3.63e10, 0], [3.63e10, 2.02e11, 0], [0, 0, 6.14e10]])):
        p = L.HomogenisedParams(C, 3000.0, 1.0e8, 40.0)
        m, hl, rho = L.homogenised_model(p, (a, a), 4, 1, 2)
        K = L.static_stiffness(m, L.Operators(m, rho), hl.stiffness(), L.LoadSpec("tension"))
        tp = 1e8 * a / K / (8 * a)
        r = L.run_model(m, hl, rho, L.LoadSpec("tension", rate=8 * a, t_end=1.7 * tp, ramp=0.2 * tp))
        assert r.info["energy_balance_error"] < 0.02
        assert np.max(r.curves["load"]) == pytest.approx(1e8 * a, rel=0.03)
        assert np.count_nonzero(r.failed) > 0


def test_card_from_rvehom_fit_and_mohr_coulomb_part():
    """A card written by rvehom.cards.json_card (what `rvehom fit` writes) is read; its c, phi
    give the compressive law's f_c = 2 c cos phi / (1 - sin phi); a bad phi is refused."""
    from rvehom.cards import json_card
    props = {"E": 1.5e11, "nu": 0.2, "rho": 3000.0, "c": 60e6, "phi_deg": 35.0, "psi_deg": None,
             "sigma_t": 1.1e8, "sigma_c": None, "k": None, "G_f": 45.0}
    card = json.loads(json.dumps(json_card("m", props)))
    C = np.array([[2.02e11, 3.63e10, 0], [3.63e10, 2.02e11, 0], [0, 0, 6.14e10]])
    p = L.params_from_card(card, C, 2900.0)
    s = np.sin(np.radians(35.0))
    assert p.f_c == pytest.approx(2 * 60e6 * np.cos(np.radians(35.0)) / (1 - s))
    assert p.rho == 3000.0 and p.G_c == pytest.approx(100 * 45.0) and p.sigma_t == 1.1e8
    law = p.law(np.full(3, 1e-5))
    assert law.has_compressive
    off = L.params_from_card(card, C, 2900.0, mohr_coulomb=False)
    assert off.f_c is None and not off.law(np.full(3, 1e-5)).has_compressive
    card["parameters"]["phi_deg"] = 95.0
    with pytest.raises(InputError, match="phi_deg"):
        L.params_from_card(card, C, 2900.0)


def test_scene_errors_name_the_key(tmp_path, capsys):
    sc = _scene(tmp_path, "[card]\nsigma_t = 1.5e8\nG_f = 40.0", load="twist")
    assert main(["layer", str(sc), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "[layer] load = 'twist'" in err and "tension" in err
    sc = _scene(tmp_path, "[card]\nsigma_t = 1.5e8\nG_f = 40.0", extra='element = "hex"')
    assert main(["layer", str(sc), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "[layer] element = 'hex'" in err and "quad" in err
    sc = _scene(tmp_path, "")
    assert main(["layer", str(sc), "-o", str(tmp_path / "o")]) == 2
    assert "[card]" in capsys.readouterr().err


def test_card_dif_scales_sigma_t_once():
    """[card] strain_rate: sigma_t times the card's JH-2 DIF at that rate; refused without a DIF."""
    C = np.diag([2e11, 2e11, 6e10])
    card = {"parameters": {"sigma_t": 1e8, "G_f": 40.0}, "dif": {"jh2": {"C": 0.05, "rate0": 1.0}}}
    p = L.params_from_card(card, C, 3000.0, strain_rate=1e3)
    assert p.sigma_t == pytest.approx(1e8 * (1 + 0.05 * np.log(1e3)))
    assert L.params_from_card(card, C, 3000.0, strain_rate=0.1).sigma_t == 1e8      # DIF >= 1
    with pytest.raises(InputError, match="dif"):
        L.params_from_card({"parameters": card["parameters"], "dif": None}, C, 3000.0, strain_rate=1e3)


def _pure_bending_error(element):
    """Interior nodal error of the FE solution with the exact pure-bending field on the outline
    (nu = 0: u = k x y, v = -k x^2 / 2; sigma_xx = E k y, no shear) on a 4 x 1 cell beam."""
    import scipy.sparse.linalg as sla
    mu = 1e11
    C = np.diag([2 * mu, 2 * mu, mu])                      # plane strain, lambda = 0
    p = L.HomogenisedParams(C, 3000.0, 1e8, 40.0)
    m, law, rho = L.homogenised_model(p, (0.02, 0.02), 4, 1, 2, element=element)
    ops = L.Operators(m, rho)
    K = ops.stiffness(law.stiffness())
    k = 1.0
    x, y = m.X[:, 0], m.X[:, 1] - 0.01
    ue = np.column_stack([k * x * y, -0.5 * k * x * x]).ravel()
    Lx, Ly = m.lengths
    tol = 1e-9
    bnd = np.flatnonzero((x < tol) | (x > Lx - tol) | (m.X[:, 1] < tol) | (m.X[:, 1] > Ly - tol))
    pres = np.sort(np.concatenate([2 * bnd, 2 * bnd + 1]))
    free = np.setdiff1d(np.arange(2 * m.n_nodes), pres)
    u = ue.copy()
    u[free] = sla.spsolve(K[free][:, free].tocsc(), -(K[free][:, pres] @ ue[pres]))
    return float(np.max(np.abs(u[free] - ue[free])) / np.abs(ue).max())


def test_quadrilateral_exact_in_pure_bending_and_no_spurious_modes():
    """The homogenised quadrilateral (2 x 2 Gauss points, the centre shear strain) has exactly the
    3 rigid zero modes and represents pure bending exactly (the P1 triangles do not: shear
    locking); its lumped mass is the element's mass; its tension strip cracks at sigma_t with
    a closed energy ledger."""
    C = np.array([[2.02e11, 3.63e10, 0], [3.63e10, 2.02e11, 0], [0, 0, 6.14e10]])
    p = L.HomogenisedParams(C, 3000.0, 1.0e8, 40.0)
    m, law, rho = L.homogenised_model(p, (0.02, 0.03), 1, 1, 1, element="quad")
    ops = L.Operators(m, rho)
    w = np.linalg.eigvalsh(ops.stiffness(law.stiffness()).toarray())
    assert np.count_nonzero(np.abs(w) < 1e-9 * w.max()) == 3
    assert ops.m_node.sum() == pytest.approx(3000.0 * 0.02 * 0.03, rel=1e-12)
    assert _pure_bending_error("quad") < 1e-9
    assert _pure_bending_error("tri") > 1e-3                  # 0.46 %, with the whole outline prescribed
    a = 0.0204
    m, hl, rho = L.homogenised_model(p, (a, a), 4, 1, 2, element="quad")
    K = L.static_stiffness(m, L.Operators(m, rho), hl.stiffness(), L.LoadSpec("tension"))
    tp = 1e8 * a / K / (8 * a)
    r = L.run_model(m, hl, rho, L.LoadSpec("tension", rate=8 * a, t_end=1.7 * tp, ramp=0.2 * tp))
    assert r.info["energy_balance_error"] < 0.02
    assert np.max(r.curves["load"]) == pytest.approx(1e8 * a, rel=0.03)
    assert 0 < np.count_nonzero(r.failed) <= m.n_cells and r.omega.shape == (m.n_cells,)
    assert r.omega_first_failure.shape == (m.n_cells,)              # the map at the first failure
    assert np.all(r.omega_first_failure <= r.omega + 1e-15) and r.omega_first_failure.max() > 0
