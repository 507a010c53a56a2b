"""Discrete fracture in the resolved layer model (rvehom.layer with a FractureParams, `rvehom layer
--fracture`): facets open in a tension strip past the peak, the curve is the smeared one up to the
first insertion, the energy ledger (with the contact work) closes, the boundary conditions hold on
the duplicated nodes, refused combinations, the outputs, 1 vs 2 MPI ranks."""

import json

import numpy as np
import pytest
from conftest import MESHES
from mpi4py import MPI

from rvehom import layer as L
from rvehom import mesh as meshmod
from rvehom.cli import main
from rvehom.crack import topology as tp
from rvehom.crack.contact import ContactParams
from rvehom.crack.hook import FractureParams
from rvehom.errors import InputError
from rvehom.materials import MaterialSet

MESH = MESHES / "laminate_90.msh"


@pytest.fixture(scope="module")
def strip():
    rve = meshmod.load(str(MESH), comm=MPI.COMM_SELF)
    return rve, L.resolved_model(L.rve_arrays(rve), MaterialSet(), 2, 1)


@pytest.fixture(scope="module")
def runs(strip):
    """The 2 x 1 tension strip through the peak and the softening, smeared and fractured."""
    _, (m, law, rho) = strip
    load = L.LoadSpec("tension", rate=1.0, t_end=3e-5, ramp=1e-5, n_out=150)
    return m, L.run_model(m, law, rho, load), L.run_model(m, law, rho, load, fracture=FractureParams()), load


def test_tension_strip_opens_facets_past_the_peak(runs):
    m, r0, r1, load = runs
    f = r1.fracture
    assert f["opened_facets"] > 0 and f["events"] > 0
    assert f["contact_pairs"] == 2 * f["opened_facets"]
    assert f["nodes_added"] > 0 and len(f["final"]["coords"]) == m.n_nodes + f["nodes_added"]
    # crack length = the reference lengths of the opened facets, between the shortest and longest edge
    e = np.linalg.norm(m.X[m.cells[:, [1, 2, 0]]] - m.X[m.cells], axis=2)
    assert e.min() * f["opened_facets"] <= f["crack_length_m"] <= e.max() * f["opened_facets"]
    c = r1.curves
    ip = int(np.argmax(c["load"]))
    first = f["event_log"][0]["t"]
    assert first > c["t"][ip] * 0.5                      # insertion comes with the softening, not at the start
    assert np.min(c["load"][ip:]) < 0.5 * c["load"][ip]  # the strip has lost its load past the peak
    assert c["opened_facets"][-1] == f["opened_facets"]


def test_curve_is_the_smeared_one_before_the_first_insertion(runs):
    _, r0, r1, _ = runs
    first = r1.fracture["event_log"][0]["t"]
    sel = r0.curves["t"] <= first
    assert np.count_nonzero(sel) > 20
    for k, x in r0.curves.items():
        assert np.array_equal(x[sel], r1.curves[k][sel]), k       # bit for bit: nothing changed before
    assert r1.first_damage == r0.first_damage


def test_energy_ledger_with_contact_closes(runs):
    """W_int + E_kin + D + W_contact = W_ext within 1 % (the contact work in the ledger), and
    within 3 % with the contact's own accounts (stored + dissipated) instead of its work."""
    _, r0, r1, _ = runs
    f = r1.fracture
    assert r1.info["energy_balance_error"] < 0.01
    assert f["energy_balance_error_independent"] < 0.03
    assert abs(f["contact_energy_gain"]) < 0.03 * r1.curves["W_ext"][-1]
    assert f["contact_max_penetration_m"] < 1e-3 * 1e-3     # << the 1 mm triangles


def test_boundary_conditions_hold_on_the_duplicated_nodes(runs):
    m, _, r1, load = runs
    fin = r1.fracture["final"]
    X, u = fin["coords"], fin["u"]
    tol = 1e-9
    right, left = np.abs(X[:, 0] - m.lengths[0]) < tol, np.abs(X[:, 0]) < tol
    assert np.allclose(u[right, 0], load.displacement(load.t_end), rtol=1e-12, atol=0)
    assert np.all(u[left, 0] == 0.0)
    # copies keep their parents' places; the mass of the strip is unchanged
    assert X.shape[0] > m.n_nodes and np.array_equal(X[: m.n_nodes], m.X)


def test_boundary_dofs_and_pressure_after_a_split(strip):
    """A crack cut through the whole strip at mid-length: its end copies at the top and bottom
    take the supports / load point of the bending test, and a crack reaching the loaded face
    shares the pressure between its copies by their own edges (the total is the face length)."""
    _, (m, law, rho) = strip
    topo = tp.build_topology(m.cells, m.X)
    a = m.cell[0]
    for xc in (a, 0.02 * a):                          # mid-span (bending) and next to the left face
        mid = np.abs(m.X[topo.facets, 0].mean(axis=1) - xc)
        interior = topo.facet_cells[:, 1] >= 0
        cand = np.flatnonzero(interior & (mid < 0.3 * a))
        d = np.tile([1.0, 0.0], (m.n_cells, 1))
        fail = np.unique(topo.facet_cells[cand].ravel())
        f = tp.choose_facets(topo, fail, d[fail])
        s = tp.duplicate_nodes(topo, f[f >= 0])
        assert s.n_new_nodes > 0
        ms = L.LayerMesh(s.coords, s.cells, m.tag, m.tile, m.lengths, m.cell, "resolved")
        for kind in ("bending", "impulse", "tension"):
            ld = L.LoadSpec(kind, pressure=1e6, duration=1e-6, t_end=1e-5, patch=0.5 * a)
            b0, b1 = L.boundary(m, ld), L.boundary(ms, ld)
            # every copy of a prescribed node is prescribed the same way
            par = s.parent
            dof_par = (2 * par[:, None] + np.arange(2)).ravel()
            for name in ("fixed", "moved"):
                d0 = getattr(b0, name)
                d1 = getattr(b1, name)
                assert np.array_equal(np.unique(dof_par[d1]), d0), (kind, name)
                # all copies of the nodes prescribed by place (all but the one-node corner dofs)
                expected = np.flatnonzero(np.isin(dof_par, d0))
                assert set(d1) <= set(expected) and len(expected) - len(d1) <= 2, (kind, name)
            if kind == "impulse":
                assert b1.pressure_w.sum() == pytest.approx(m.lengths[1], rel=1e-12)
                w0 = dict(zip(b0.pressure_dofs, b0.pressure_w))
                acc = {}
                for dof, w in zip(b1.pressure_dofs, b1.pressure_w):
                    acc[2 * par[dof // 2]] = acc.get(2 * par[dof // 2], 0.0) + w
                assert all(acc[k] == pytest.approx(w0[k], rel=1e-12) for k in w0)


def test_refused_combinations(strip):
    rve, _ = strip
    load = L.LoadSpec("tension", rate=1.0, t_end=1e-6)
    with pytest.raises(InputError, match="homogenised"):
        L.run_layer(rve, MaterialSet(), lambda: None, 2, 1, load, model="homogenised", fracture=FractureParams())
    with pytest.raises(InputError, match="search"):
        L.run_layer(rve, MaterialSet(), lambda: None, 2, 1, load, model="resolved",
                    fracture=FractureParams(contact=ContactParams(search=True)))
    m, law, rho = L.homogenised_model(L.HomogenisedParams(np.diag([3e11, 3e11, 1e11]), 3000.0, 1e8, 40.0),
                                      (0.02, 0.02), 2, 1, element="quad")
    with pytest.raises(InputError, match="triangles"):
        L.run_model(m, law, rho, load, fracture=FractureParams())


def _scene(tmp_path, layer_extra="", tables=""):
    p = tmp_path / "scene.toml"
    p.write_text(f'[cell]\nmesh = "{MESH}"\n[layer]\nnx = 2\nny = 1\nload = "tension"\nrate = 1.0\n'
                 f't_end = 2.4e-5\nramp = 1e-5\nn_out = 100\n{layer_extra}\n[card]\nsigma_t = 1.2e8\nG_f = 40.0\n{tables}')
    return p


def test_cli_refusals_name_the_input(tmp_path, capsys):
    sc = _scene(tmp_path)
    assert main(["layer", str(sc), "-o", str(tmp_path / "o"), "--model", "homogenised", "--fracture"]) == 2
    assert "--fracture" in capsys.readouterr().err
    for extra, tables, word in (('fracture = "yes"', "", "fracture"), ("", "[fracture]\nevery = 5\n", "fracture"),
                                ("fracture = true", "[fracture]\ncontact_search = true\n", "search"),
                                ("fracture = true", "[fracture]\nbogus = 1\n", "bogus")):
        sc = _scene(tmp_path, extra, tables)
        assert main(["layer", str(sc), "-o", str(tmp_path / "o")]) == 2
        assert word in capsys.readouterr().err
    assert not (tmp_path / "o" / "layer.json").exists()


def test_cli_scene_fracture_outputs(tmp_path):
    sc = _scene(tmp_path, "fracture = true", "[fracture]\nevery = 10\ncontact_damping = 0.1\n")
    assert main(["layer", str(sc), "-o", str(tmp_path / "o"), "--quiet"]) == 0
    d = json.loads((tmp_path / "o" / "layer.json").read_text())
    fr = d["fracture"]
    assert fr["enabled"] and "crack band" in fr["homogenised"]
    assert fr["opened_facets"] > 0 and fr["crack_length_m"] > 0 and fr["contact_pairs"] == 2 * fr["opened_facets"]
    assert set(fr["energy_ledger_J_per_m"]) >= {"W_ext", "W_int", "E_kin", "D", "W_contact", "contact_stored"}
    assert fr["energy_balance_error"] < 0.01
    assert d["models"]["resolved"]["fracture"]["enabled"] and not d["models"]["homogenised"]["fracture"]["enabled"]
    assert (tmp_path / "o" / "crack_resolved.png").stat().st_size > 10000
    rows = (tmp_path / "o" / "curves_resolved.csv").read_text().splitlines()
    assert "W_contact" in rows[0] and "opened_facets" in rows[0]


def test_mpi_one_vs_two_ranks_same_fractured_curves(tmp_path, mpi):
    """Every rank runs the same split on gathered arrays: the same events, facets, displacements and
    curves on 1 and 2 ranks (1e-10 relative; in fact bit for bit) through the softening."""
    o1, o2 = tmp_path / "r1.json", tmp_path / "r2.json"
    mpi(1, ["tests/mpi_layer.py", str(o1), "fracture"])
    mpi(2, ["tests/mpi_layer.py", str(o2), "fracture"])
    a, b = json.loads(o1.read_text()), json.loads(o2.read_text())
    assert a["ranks"] == 1 and b["ranks"] == 2
    assert a["opened"] > 0 and a["events"] == b["events"] and a["opened"] == b["opened"]
    assert a["steps"] == b["steps"] and a["pairs"] == b["pairs"]
    for k, x in a["curves"].items():
        x, y = np.asarray(x), np.asarray(b["curves"][k])
        assert np.max(np.abs(x - y)) <= 1e-10 * max(np.abs(x).max(), 1e-300), k
    assert np.max(np.abs(np.asarray(a["u"]) - np.asarray(b["u"]))) <= 1e-10 * np.abs(a["u"]).max()


def test_example_scene_turns_fracture_on():
    from conftest import ROOT
    sc = L.load_layer_scene(ROOT / "workflows/scenes/layer_tension_fracture.toml")
    assert isinstance(sc.fracture, FractureParams) and sc.fracture.every == 10
    assert sc.fracture.contact.penalty_factor == 2.0 and sc.fracture.contact.damping == 0.1
    assert L.load_layer_scene(ROOT / "workflows/scenes/layer_tension.toml").fracture is None


def test_bending_with_fracture_keeps_supports_and_platen(strip):
    """Three-point bending of the 2 x 1 strip past its peak with discrete fracture: every copy under
    the platen moves with it, every copy on the supports stays put, the ledger closes."""
    _, (m, law, rho) = strip
    load = L.LoadSpec("bending", rate=2.0, t_end=6.5e-5, ramp=1e-5, n_out=65)
    r = L.run_model(m, law, rho, load, fracture=FractureParams())
    f, c = r.fracture, r.curves
    assert f["opened_facets"] > 0 and f["nodes_added"] > 0
    ip = int(np.argmax(c["load"]))
    assert np.min(c["load"][ip:]) < 0.7 * c["load"][ip]           # past the peak
    fin = f["final"]
    b = L.boundary(L.LayerMesh(fin["coords"], fin["cells"], m.tag, m.tile, m.lengths, m.cell, "resolved"), load)
    u = fin["u"].ravel()
    assert b.moved.size > 0 and np.all(u[b.moved] == -load.displacement(load.t_end))
    assert np.all(u[b.fixed] == 0.0)
    assert r.info["energy_balance_error"] < 0.01 and f["energy_balance_error_independent"] < 0.03
