"""Fracture topology: facets, periodic pairs, facet choice, node duplication (pure numpy)."""

import numpy as np
import pytest

from rvehom.crack.topology import build_topology, cell_areas, choose_facets, duplicate_nodes, lumped_mass

from helpers import facets_on_line, grid


@pytest.mark.parametrize("periodic", [False, True])
def test_straight_crack_duplicates_expected_nodes(periodic):
    n = 8
    cells, coords = grid(n)
    topo = build_topology(cells, coords, (0, 0), (1, 1) if periodic else None)
    assert len(topo.facets) == 3 * n * n + 2 * n
    assert (topo.partner >= 0).sum() == (4 * n if periodic else 0)
    crack = facets_on_line(topo, 1, 0.5)
    assert len(crack) == n
    s = duplicate_nodes(topo, crack)
    # non-periodic: every node of the line splits (n + 1); periodic: n - 1 interior nodes
    # plus the left and right end nodes (one periodic point split into two copies, 2 nodes each)
    assert s.n_new_nodes == n + 1
    assert s.cells.shape == cells.shape
    assert np.allclose(cell_areas(s.cells, s.coords), cell_areas(cells, coords), rtol=0, atol=1e-15)
    rho = np.where(np.arange(len(cells)) % 3 == 0, 3163.0, 1783.0)
    m_old = lumped_mass(cells, coords, rho)
    m_new = lumped_mass(s.cells, s.coords, rho)
    assert abs(m_new.sum() - m_old.sum()) <= 1e-14 * m_old.sum()
    assert np.allclose(np.bincount(s.parent, m_new), m_old, rtol=1e-15, atol=0)
    # every node is used, copies sit exactly where their parent was
    assert np.array_equal(np.unique(s.cells), np.arange(len(s.coords)))
    assert np.array_equal(s.coords, coords[s.parent])
    # cells above keep the original nodes, cells below use the copies (or vice versa)
    assert len(s.pairs) == n
    assert np.all(s.pairs.a1 != s.pairs.a2) and np.all(s.pairs.b1 != s.pairs.b2)
    assert np.allclose(np.abs(s.pairs.normal[:, 1]), 1.0)
    # the split mesh has 2 n more boundary facets
    t2 = build_topology(s.cells, s.coords, (0, 0), (1, 1) if periodic else None, node_class=s.node_class)
    assert (t2.facet_cells[:, 1] < 0).sum() == (topo.facet_cells[:, 1] < 0).sum() + 2 * n
    if periodic:
        # 6 n + ... : the line's n periodic points become 2 n points
        assert len(np.unique(s.node_class)) == len(np.unique(topo.node_class)) + n
        # the two copies at x = 0 and x = 1 of each side stay periodic images of each other
        ends = np.flatnonzero(np.isclose(s.coords[:, 1], 0.5) & (np.isclose(s.coords[:, 0], 0) | np.isclose(s.coords[:, 0], 1)))
        assert len(ends) == 4 and len(np.unique(s.node_class[ends])) == 2
        assert t2.partner.tolist().count(-1) == len(t2.partner) - 4 * n


def test_state_transfer_exact():
    cells, coords = grid(6)
    topo = build_topology(cells, coords, (0, 0), (1, 1))
    s = duplicate_nodes(topo, facets_on_line(topo, 1, 0.5))
    rng = np.random.default_rng(1)
    u = rng.normal(size=(len(coords), 2))
    damage = rng.random(len(cells))
    u_new = s.transfer(u)
    assert np.array_equal(u_new[: len(coords)], u)
    assert np.array_equal(u_new[s.parent], u[s.parent[s.parent]])
    # a P1 field transferred by parent has identical values in every cell
    assert np.array_equal(u_new[s.cells], u[cells])
    assert s.cells.shape[0] == damage.shape[0]   # cell state keeps its order: no transfer needed


def test_crack_tips_stay_closed():
    cells, coords = grid(8)
    topo = build_topology(cells, coords)
    one = facets_on_line(topo, 1, 0.5, 0.4, 0.5)
    assert duplicate_nodes(topo, one).n_new_nodes == 0          # both ends are tips
    two = facets_on_line(topo, 1, 0.5, 0.35, 0.6)
    assert len(two) == 2 and duplicate_nodes(topo, two).n_new_nodes == 1
    edge = facets_on_line(topo, 1, 0.5, 0.0, 0.3)               # reaches the free boundary
    assert len(edge) == 2 and duplicate_nodes(topo, edge).n_new_nodes == 2


def test_crack_along_periodic_boundary_only_unpairs():
    cells, coords = grid(6)
    topo = build_topology(cells, coords, (0, 0), (1, 1))
    bottom = facets_on_line(topo, 1, 0.0)
    s = duplicate_nodes(topo, bottom)
    assert s.n_new_nodes == 0                  # the faces are already distinct nodes
    assert len(s.opened) == 6                  # the image at y = 1 opens with it (one per pair)
    bot = np.flatnonzero(np.isclose(coords[:, 1], 0.0))
    top = np.flatnonzero(np.isclose(coords[:, 1], 1.0))
    assert np.intersect1d(s.node_class[bot], s.node_class[top]).size == 0
    assert np.allclose(s.pairs.shift, [0.0, 1.0]) or np.allclose(s.pairs.shift, [0.0, -1.0])


def test_crack_continues_across_periodic_boundary():
    n = 6
    cells, coords = grid(n)
    topo = build_topology(cells, coords, (0, 0), (1, 1))
    right_half = facets_on_line(topo, 1, 0.5, 0.5, 1.0)
    c = 2 * (3 * n + 0) + 1          # upper triangle of the left-column square above y = 0.5
    d = [[0.0, 1.0]]
    alone = choose_facets(topo, [c], d)
    cont = choose_facets(topo, [c], d, opened=right_half)
    X = topo.coords[topo.facets]
    assert np.allclose(X[alone[0], :, 1], 2 / 3)               # best aligned: its top edge
    # with the crack ending at x = 1, y = 0.5 (= x = 0 periodically) the aligned crack
    # already touches this cell at (0, 0.5): it is shadowed, no parallel crack starts
    assert cont[0] == -1
    # the lower triangle of the same square continues it straight along y = 0.5
    low = choose_facets(topo, [2 * (3 * n)], d, opened=right_half)
    assert np.allclose(X[low[0], :, 1], 0.5)
    s = duplicate_nodes(topo, np.r_[right_half, low])
    # the crack now wraps: the point (0|1, 0.5) splits into two periodic points
    ends = np.flatnonzero(np.isclose(s.coords[:, 1], 0.5) & (np.isclose(s.coords[:, 0], 0) | np.isclose(s.coords[:, 0], 1)))
    assert len(ends) == 4 and len(np.unique(s.node_class[ends])) == 2


@pytest.mark.parametrize("periodic", [False, True])
def test_failed_band_gives_one_straight_crack(periodic):
    n = 8
    cells, coords = grid(n)
    topo = build_topology(cells, coords, (0, 0), (1, 1) if periodic else None)
    mid = coords[cells].mean(axis=1)
    band = np.flatnonzero((mid[:, 1] > 0.5) & (mid[:, 1] < 0.5 + 1 / n))   # one row of squares
    rng = np.random.default_rng(0)
    order = rng.permutation(len(band))                                       # any order
    f = choose_facets(topo, band[order], np.tile([[0.0, 1.0]], (len(band), 1)))
    opened = f[f >= 0]
    X = topo.coords[topo.facets[opened]]
    # n facets on a single horizontal line, which cuts the cell in two
    assert len(opened) == n
    assert np.ptp(X[:, :, 1]) == 0.0
    s = duplicate_nodes(topo, opened)
    assert s.n_new_nodes == n + 1
    f2 = choose_facets(topo, band, np.tile([[0.0, 1.0]], (len(band), 1)))
    assert np.array_equal(np.sort(f2[f2 >= 0]), np.sort(opened))            # order independent


def test_choose_facets_skips_open_and_free_boundary_edges():
    cells, coords = grid(4)
    topo = build_topology(cells, coords)          # not periodic: bottom edges cannot open
    f = choose_facets(topo, [0], [[0.0, 1.0]])    # cell 0 = bottom-left lower triangle
    X = topo.coords[topo.facets[f[0]]]
    assert not np.allclose(X[:, 1], 0.0)
    again = choose_facets(topo, [0, 0], [[0.0, 1.0], [0.0, 1.0]])
    assert again[0] != again[1]                    # the second sees the first opened


def test_random_mesh_invariants():
    from scipy.spatial import Delaunay
    rng = np.random.default_rng(3)
    pts = np.r_[rng.random((150, 2)), [[0, 0], [1, 0], [0, 1], [1, 1]]]
    tri = Delaunay(pts).simplices
    topo = build_topology(tri, pts)
    interior = np.flatnonzero(topo.facet_cells[:, 1] >= 0)
    opened = rng.choice(interior, 60, replace=False)
    s = duplicate_nodes(topo, opened)
    assert np.array_equal(np.unique(s.cells), np.arange(len(s.coords)))
    assert np.isclose(cell_areas(s.cells, s.coords).sum(), cell_areas(tri, pts).sum(), rtol=1e-14)
    t2 = build_topology(s.cells, s.coords)
    # every opened facet whose two faces got different nodes is now two boundary facets
    sep = (s.pairs.a1 != s.pairs.a2) | (s.pairs.b1 != s.pairs.b2)
    assert (t2.facet_cells[:, 1] < 0).sum() == (topo.facet_cells[:, 1] < 0).sum() + 2 * sep.sum()
    # idempotent: splitting the same set again from the original gives the same mesh
    s2 = duplicate_nodes(topo, opened[::-1])
    assert np.array_equal(s2.cells, s.cells) and np.array_equal(s2.parent, s.parent)


def _synthetic(mpi, n, tmp_path):
    import json
    out = tmp_path / f"syn{n}.json"
    mpi(n, ["tests/mpi_fracture.py", "synthetic", str(out)])
    return json.loads(out.read_text())


@pytest.mark.slow
def test_same_facets_and_maps_on_1_and_2_ranks(mpi, tmp_path):
    """Gather -> choose -> split -> create_mesh -> Remesh maps: rank independent and exact."""
    r1, r2 = _synthetic(mpi, 1, tmp_path), _synthetic(mpi, 2, tmp_path)
    assert r1["opened"] > 5 and r1["segments"] == r2["segments"]
    for r in (r1, r2):
        assert r["node_parent_max_dist"] < 1e-15      # every new node copies a node at its place
        assert r["cells"] == 128 and r["cell_parent_ok"]
        assert abs(r["area"] - 0.0204 ** 2) < 1e-15
        # the crack ends inside (tip) and at x = 0 (its fan closes through x = 1): no boundary
        # copies, so every new node is a new periodic point
        assert r["n_reduced"] == 64 + r["new_nodes"]
    assert r1["new_nodes"] == r2["new_nodes"] and r1["n_reduced"] == r2["n_reduced"]


# --------------------------------------------------------------------------- with explicit.py

def _scene():
    """The weak-row explicit scene of tests/mpi_fracture.py (imported here: it loads DOLFINx)."""
    import mpi_fracture
    return mpi_fracture


def _gather_nodal(hook, model, values):
    """A local nodal array of the model as a global array in the crack numbering."""
    from rvehom.crack.distributed import gather_nodal
    return gather_nodal(model.comm, values, hook.local_node_ids(model),
                        model.V.dofmap.index_map.size_local, len(hook.coords_cur))


def test_state_transfer_exact_through_explicit_rebuild():
    mod = _scene()
    from rvehom.crack.hook import CrackModel, FractureHook
    from rvehom.explicit import ForceContributor
    L, n = mod.L, 12
    model, rve, mats = mod.weak_row_model(n)
    hook = FractureHook(rve, mats, "periodic")
    assert isinstance(model, CrackModel) and isinstance(hook.contact, ForceContributor)
    model.add_force(hook.contact)
    r = None
    for _ in range(400):
        model.step(5)
        u_old = hook.global_displacement(model)
        v_old = _gather_nodal(hook, model, model.full_velocity())
        om_old = hook.global_cell_values(model, model.damage_field())
        ka_old = hook.global_cell_values(model, model.state.kappa)
        m_old = _gather_nodal(hook, model, model.nodal_mass())
        r = hook(model)
        if r is not None:
            break
    assert r is not None, "no insertion happened"
    model.rebuild(r)
    s = hook.split
    assert s.n_new_nodes == n + 1                       # a straight crack across the periodic cell
    u_new = hook.global_displacement(model)
    v_new = _gather_nodal(hook, model, model.full_velocity())
    # the model keeps the fluctuation: total = affine + fluctuation is rebuilt, so round-off
    assert np.abs(u_new - u_old[s.parent]).max() <= 1e-14 * np.abs(u_old).max()
    assert np.abs(v_new - v_old[s.parent]).max() <= 1e-14 * np.abs(v_old).max()
    assert np.array_equal(hook.global_cell_values(model, model.damage_field()), om_old)
    assert np.array_equal(hook.global_cell_values(model, model.state.kappa), ka_old)
    m_new = _gather_nodal(hook, model, model.nodal_mass())
    assert np.allclose(np.bincount(s.parent, m_new), m_old, rtol=1e-13, atol=0)
    assert np.isclose(model.volume, L * L, rtol=1e-13)


def test_fractured_run_energy_contact_and_softening(tmp_path):
    from rvehom.crack.contact import penalty_energy_gain
    from rvehom.crack.hook import finish_fracture
    mod = _scene()
    import meshio
    png = tmp_path / "crack.png"
    model, hook, hist = mod.explicit_run(picture=str(png))
    L, n = mod.L, 12
    rows = hist.rows
    # the weak row cracks straight across the periodic cell first, then a second crack
    assert hook.events[0]["new_facets"] == n and hook.events[0]["new_nodes"] == n + 1
    assert hook.n_opened >= n
    # energy balance through fracture, with the contact energies accounted independently
    # (stored penalty energy + friction/damping dissipation), not by the work of the forces
    e = model.energy()
    c = hook.contact.energy(model)
    tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + c["contact_stored"] + c["contact_dissipated"]
    assert abs(tot - e["external"]) < 0.03 * e["external"]
    assert max(r["energy_error"] for r in rows) < 0.03
    pc = hook.contact.pc
    # penalty energy gain = the model's contact work (the one ledger) - stored - dissipated:
    # 2.1 % of the external work at the end (4 pairs closed; at most 1.85 % on rows with every
    # pair open: while pairs are closed the ledger already holds the last step's contact work)
    gain = penalty_energy_gain(e["contact"], c)
    assert abs(gain) < 0.03 * e["external"]
    assert finish_fracture(hook, model, None)["contact"]["contact_energy_gain"] == pytest.approx(gain, rel=1e-12)
    assert hook.contact.search is None            # the buffer-zone search is off by default
    # the faces closed during the post-fracture oscillation, penetration below 1e-3 h
    assert c["contact_max_penetration"] > 0
    assert c["contact_max_penetration"] < 1e-3 * L / n
    # open faces carry no traction
    open_ = pc.gn_last > 0
    assert open_.any() and np.all(np.linalg.norm(pc.F[open_], axis=1) == 0.0)
    # the curve drops after the peak and oscillates without blow-up
    s22 = np.array([r["sig22"] for r in rows])
    k = int(np.argmax(s22))
    peak = s22[k]
    post = s22[k + 1:]
    assert np.all(np.isfinite(s22)) and len(post) > 10
    assert post.min() < 0.5 * peak
    assert np.abs(post).max() < 1.5 * peak
    sgn = np.sign(post - post.mean())
    assert np.count_nonzero(sgn[1:] != sgn[:-1]) >= 2
    # the curve's strain is the imposed macro strain (eq 27), also once cracks have opened;
    # the volume average of the cell strains then falls short of it by the crack opening
    E = np.array([[r["eps11"], r["eps22"]] for r in rows])
    t = np.array([r["t"] for r in rows])
    Edot = model.Edot[:2]
    assert np.allclose(E, np.outer(t, Edot), rtol=1e-12, atol=1e-18)
    last = rows[-1]
    assert last["eps22_volume"] < 0.99 * last["eps22"]
    # outputs: picture and crack line mesh
    assert png.exists() and png.stat().st_size > 10_000
    hook.out_dir = str(tmp_path)
    vtu = hook.write_cracks(model)
    m = meshio.read(vtu)
    assert m.cells_dict["line"].shape == (hook.n_opened, 2)
    assert (tmp_path / "cracks.pvd").exists()


@pytest.mark.slow
def test_same_facets_in_a_fractured_run_on_1_and_2_ranks(mpi, tmp_path):
    import json
    res = []
    for n in (1, 2):
        out = tmp_path / f"ex{n}.json"
        mpi(n, ["tests/mpi_fracture.py", "explicit", str(out)])
        res.append(json.loads(out.read_text()))
    a, b = res
    assert a["opened"] >= 12 and a["segments"] == b["segments"] and a["events"] == b["events"]
    # the peak precedes fracture; it agrees to the rank dependence of the explicit dt estimate
    assert abs(a["peak"]["sig22"] - b["peak"]["sig22"]) < 1e-3 * a["peak"]["sig22"]


def _check_pair_differences(d):
    assert d["pair_path"] == [True, True] and d["opened"][0] >= 12 and d["opened"][0] == d["opened"][1]
    assert d["closed"][0] > 0 and d["closed"] == [d["closed"][0]] * 2 and d["steps"][0] == d["steps"][1]
    bad = {k: v for k, v in d.items() if not isinstance(v, list) and not v <= 1e-12}
    assert not bad, bad


@pytest.mark.parametrize("assembly", ["scatter", "deterministic"])
def test_compiled_pair_contact_equals_numpy_contributor_path(assembly):
    """The fractured scene with the contact on the compiled pair kernel (inside the compiled
    step loop; deterministic: in the kernel's own node numbering) against the numpy contributor
    path (force_at per step), both on the compiled cell kernel: displacement, stress rows,
    contact work and accounts equal to 1e-12."""
    from rvehom import fused
    if not fused.available():
        pytest.skip("compiled kernel unavailable here")
    from mpi4py import MPI
    from mpi_fracture import pair_differences, pair_kernel_runs
    _check_pair_differences(pair_differences(pair_kernel_runs(comm=MPI.COMM_SELF, assembly=assembly)))


def test_compiled_pair_contact_equals_numpy_on_2_ranks(mpi, tmp_path):
    """The same on 2 ranks (the contact worker on rank 0, ghost scatter of its forces)."""
    import json
    from rvehom import fused
    if not fused.available():
        pytest.skip("compiled kernel unavailable here")
    out = tmp_path / "pairs.json"
    mpi(2, ["tests/mpi_fracture.py", "pairs", str(out)])
    _check_pair_differences(json.loads(out.read_text()))


def test_two_insertion_events_independent_energy_balance():
    """Several insertion events (dt factor 0.5: the crack grows in 4 events; which factor gives
    several is chaotic in dt): the balance with the
    contact energy counted independently (stored + dissipated, carried across every re-split)
    closes within 3 % at every output row, and the model's contact work (the one ledger of the
    contact work) exceeds stored + dissipated by less than 1 % of the external work."""
    mod = _scene()

    def setup(model, hook):
        def contact_sd(m):
            c = hook.contact.energy(m)
            return c["contact_stored"] + c["contact_dissipated"]
        model.add_row_field("contact_sd", contact_sd)
        model.add_row_field("contact_diss", lambda m: hook.contact.energy(m)["contact_dissipated"])

    model, hook, hist = mod.explicit_run(dt_factor=0.5, setup=setup)
    assert len(hook.events) >= 2
    ext = np.array([r["external"] for r in hist.rows])
    tot = np.array([r["kinetic"] + r["elastic"] + r["dissipated"] + r["damping"] + r["contact_sd"]
                    for r in hist.rows])
    assert np.all(np.abs(tot - ext) < 0.03 * ext)
    # penalty energy gain at every row: the model's contact work - stored - dissipated
    wc = np.array([r["contact"] for r in hist.rows])
    sd = np.array([r["contact_sd"] for r in hist.rows])
    assert np.all(np.abs(wc - sd) < 0.01 * ext)
    # the dissipated contact energy never drops across an event (counters carried over)
    diss = np.array([r["contact_diss"] for r in hist.rows])
    assert diss[-1] > 0 and np.all(np.diff(diss) >= -1e-12 * diss[-1])


def test_row_right_after_rebuild_equals_row_before():
    """A row taken right after an insertion event (before the next step) shows the same stress,
    strain and energies as just before it: the cell strain/stress travel with the cells."""
    mod = _scene()
    seen = []

    def setup(model, hook):
        fn, ev = model._callbacks[0]

        def wrapped(m):
            before = m.row()
            res = fn(m)
            if res is not None:
                m.rebuild(res)
                seen.append((before, m.row()))
            return None
        model._callbacks[0] = (wrapped, ev)

    mod.explicit_run(t_end=1.25e-4, setup=setup)
    assert seen
    for before, after in seen:
        for k in ("sig11", "sig22", "sig12", "eps22", "elastic", "kinetic", "dissipated", "external"):
            assert after[k] == pytest.approx(before[k], rel=1e-9, abs=1e-12 * abs(before["external"])), k
        assert after["sig22"] != 0.0


def test_model_recomputes_dt_when_a_contributor_asks():
    """The hook never asks for a dt update: the model asks its contributors (needs_dt_update) and
    recomputes dt with their new bound (here a contact 3x stiffer than the mesh: dt halves)."""
    mod = _scene()

    class Stiffening:
        """A contributor without forces whose stiffness bound jumps at step 20."""

        def __init__(self):
            self.w2, self.asked = 0.0, 0

        def nodes(self, model):
            return np.zeros(0, np.int64)

        def force_at(self, model, u, v):
            return np.zeros((0, 2))

        def omega2_bound(self, model):
            return self.w2

        def needs_dt_update(self, model):
            self.asked += 1
            if model.nstep >= 20 and self.w2 == 0.0:
                self.w2 = 3.0 * (2.0 / model.dt_crit) ** 2
                return True
            return False

    model = mod.weak_row_model()[0]
    dt0 = model.dt
    c = Stiffening()
    model.add_force(c)
    model.run(60 * dt0, n_output=6)
    assert c.asked > 1 and c.w2 > 0
    assert model.dt == pytest.approx(0.5 * dt0, rel=1e-6)


def test_search_contact_through_the_hook():
    """The buffer-zone search runs inside the explicit model from the CrackState it is handed."""
    mod = _scene()
    from rvehom.crack.hook import finish_fracture
    model, hook, hist = mod.explicit_run(search=True)
    c = finish_fracture(hook, model, None)["contact"]
    assert hook.contact.search is not None and c["contact_searches"] > 0
    assert c["opened_facets"] == hook.n_opened >= 12
    assert max(r["energy_error"] for r in hist.rows) < 0.03
    assert abs(c["contact_energy_gain"]) < 0.03 * model.energy()["external"]


def test_cli_options_and_scene_table_give_the_same_params():
    """`rvehom strength` option defaults are the library defaults; a sweep scene's [fracture] table
    takes the option names with or without their prefix; an unknown key names itself."""
    import argparse

    from rvehom.commands.options import add_fracture_arguments, fracture_params_from_args
    from rvehom.sweep import fracture_params_from_table as table_params
    from rvehom.crack.contact import ContactParams
    from rvehom.crack.hook import FractureParams
    from rvehom.errors import InputError
    p = argparse.ArgumentParser()
    add_fracture_arguments(p)
    assert fracture_params_from_args(p.parse_args([])) is None and table_params({}) is None
    assert fracture_params_from_args(p.parse_args(["--fracture"])) == FractureParams() == table_params({"enabled": True})
    args = p.parse_args(["--fracture", "--fracture-every", "5", "--contact-penalty", "4", "--contact-search",
                         "--contact-search-every", "7", "--crack-output-every", "3"])
    want = FractureParams(every=5, output_every=3, contact=ContactParams(penalty_factor=4.0, search=True,
                                                                          search_every=7))
    assert fracture_params_from_args(args) == want
    table = {"enabled": True, "every": 5, "contact_penalty": 4.0, "search": True, "search-every": 7,
             "crack_output_every": 3}
    assert table_params(table) == want
    with pytest.raises(InputError, match="scene fracture key"):
        table_params({"enabled": True, "picture": "x.png"})
    with pytest.raises(InputError, match="fracture every"):
        table_params({"enabled": True, "every": 0})
    with pytest.raises(InputError, match="fracture.enabled"):
        table_params({"every": 5})                         # keys without enabled = true


def test_sweep_case_with_a_fracture_table(tmp_path):
    """A sweep scene's [fracture] table reaches the hook (short keys and prefixed keys) and the
    case result carries the fracture block with the model-ledger penalty gain."""
    import json

    from conftest import MESHES
    from rvehom.cli import main
    scene = tmp_path / "s.toml"
    scene.write_text(f'''name = "f"
[mesh]
file = "{MESHES / 'rectangular_95.msh'}"
[load]
thetas = [0]
rates = [3000]
strain_end = 1.2e-3
[fracture]
enabled = true
every = 7
contact_friction = 0.2
[output]
n_output = 40
''')
    assert main(["sweep", str(scene), "-o", str(tmp_path / "out"), "--quiet"]) == 0
    (case,) = (tmp_path / "out" / "cases").glob("*.json")
    d = json.loads(case.read_text())
    assert d["status"] == "ok"
    fr = d["fracture"]
    assert fr["params"]["every"] == 7 and fr["params"]["contact"]["friction"] == 0.2
    assert fr["opened_facets"] > 0 and fr["contact"]["opened_facets"] == fr["opened_facets"]
    assert "contact_energy_gain" in fr["contact"]


def _duplicate_nodes_by_loops(topo, opened):
    """The node duplication as first written (a union-find over each affected class's cells, then
    Python loops over its nodes): the oracle of the vectorised topology.duplicate_nodes."""
    import scipy.sparse as sp

    from rvehom.crack.topology import canonical_opened, face_pairs, node_cells_csr
    opened = canonical_opened(topo, opened)
    nn = len(topo.coords)
    is_open = np.zeros(topo.n_facets, dtype=bool)
    is_open[opened] = True
    has_p = topo.partner >= 0
    is_open[topo.partner[is_open & has_p]] = True
    cls = topo.node_class
    corder = np.argsort(cls, kind="stable")
    ucls, cstart = np.unique(cls[corder], return_index=True)
    cstart = np.append(cstart, nn)
    cls_pos = {int(c): i for i, c in enumerate(ucls)}
    n2c = node_cells_csr(topo.cells, nn)
    nf = topo.n_facets
    n2f = sp.csr_matrix((np.ones(2 * nf, np.int8), (topo.facets.reshape(-1), np.repeat(np.arange(nf), 2))),
                        shape=(nn, nf))
    n2f.sort_indices()

    def groups_of(members):
        inc = np.unique(np.concatenate([n2c.indices[n2c.indptr[m]:n2c.indptr[m + 1]] for m in members]))
        pos = {int(c): i for i, c in enumerate(inc)}
        uf = list(range(len(inc)))

        def find(i):
            while uf[i] != i:
                uf[i] = uf[uf[i]]
                i = uf[i]
            return i
        facs = np.unique(np.concatenate([n2f.indices[n2f.indptr[m]:n2f.indptr[m + 1]] for m in members]))
        for f in facs:
            if is_open[f]:
                continue
            c1, c2 = topo.facet_cells[f]
            if c2 < 0:
                if topo.partner[f] < 0:
                    continue
                c2 = topo.facet_cells[topo.partner[f], 0]
            r1, r2 = find(pos[int(c1)]), find(pos[int(c2)])
            if r1 != r2:
                uf[max(r1, r2)] = min(r1, r2)
        roots = np.array([find(i) for i in range(len(inc))])
        return [inc[roots == r] for r in np.unique(roots)]

    new_cells = topo.cells.copy()
    new_coords, parent, keys, next_node = [topo.coords], [np.arange(nn)], {}, nn
    affected = np.unique(cls[topo.facets[opened].reshape(-1)]) if len(opened) else np.zeros(0, int)
    for k in affected:
        members = corder[cstart[cls_pos[int(k)]]:cstart[cls_pos[int(k)] + 1]]
        groups = groups_of(members)
        if len(groups) < 2:
            continue
        for m in np.sort(members):
            touching = [gi for gi, g in enumerate(groups) if (topo.cells[g] == m).any()]
            for gi in touching:
                if gi == touching[0]:
                    node = int(m)
                else:
                    node, next_node = next_node, next_node + 1
                    new_coords.append(topo.coords[m][None, :])
                    parent.append(np.array([m]))
                    rows = new_cells[groups[gi]]
                    rows[topo.cells[groups[gi]] == m] = node
                    new_cells[groups[gi]] = rows
                keys[node] = (int(k), gi)
    coords = np.concatenate(new_coords, axis=0)
    node_class = np.concatenate([cls, np.zeros(next_node - nn, dtype=np.int64)])
    by_key = {}
    for node in sorted(keys):
        by_key.setdefault(keys[node], []).append(node)
    for nodes in by_key.values():
        node_class[nodes] = min(nodes)
    return (new_cells, coords, np.concatenate(parent), node_class, next_node - nn,
            face_pairs(topo, opened, new_cells, coords))


@pytest.mark.parametrize("mesh", ["grid", "grid-periodic", "delaunay"])
def test_vectorised_node_duplication_equals_the_loops(mesh):
    """duplicate_nodes (vectorised over all classes) gives the former per-class loops' split exactly:
    cells, coordinates, parents, classes, new-node count and face pairs, on random crack sets
    (scattered facets, straight cracks across the periodic boundary, a crack wrapping around)."""
    from scipy.spatial import Delaunay
    rng = np.random.default_rng(11)
    if mesh == "delaunay":
        pts = np.r_[rng.random((200, 2)), [[0, 0], [1, 0], [0, 1], [1, 1]]]
        topo = build_topology(Delaunay(pts).simplices, pts)
    else:
        cells, coords = grid(12)
        topo = build_topology(cells, coords, (0, 0), (1, 1) if mesh == "grid-periodic" else None)
    candidates = np.flatnonzero((topo.facet_cells[:, 1] >= 0) | (topo.partner >= 0))
    sets = [candidates[:0], rng.choice(candidates, 1), rng.choice(candidates, 40, replace=False),
            rng.choice(candidates, len(candidates) // 2, replace=False)]
    if mesh != "delaunay":
        sets += [facets_on_line(topo, 1, 0.5), facets_on_line(topo, 0, 0.0), facets_on_line(topo, 1, 0.0, hi=0.5),
                 np.r_[facets_on_line(topo, 1, 0.5), facets_on_line(topo, 0, 0.5, lo=0.5)]]
    split_some = False
    for opened in sets:
        opened = np.intersect1d(opened, candidates)          # a free boundary edge never opens
        s = duplicate_nodes(topo, opened)
        c, x, par, ncls, n_new, pairs = _duplicate_nodes_by_loops(topo, opened)
        assert np.array_equal(s.cells, c) and np.array_equal(s.coords, x) and np.array_equal(s.parent, par)
        assert np.array_equal(s.node_class, ncls) and s.n_new_nodes == n_new
        for f in ("a1", "b1", "a2", "b2", "c1", "c2", "shift", "length", "normal", "facet"):
            assert np.array_equal(getattr(s.pairs, f), getattr(pairs, f)), f
        split_some |= n_new > 0
    assert split_some
