"""Explicit lumped-mass RVE: peak, crack-band objectivity, slope vs implicit C*, stability, MPI."""

import json
import warnings

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401
import dolfinx

from rvehom.averaging import find_peak, max_energy_error
from rvehom.errors import InputError, SimulationError
from rvehom.explicit import ExplicitOptions, ExplicitRVE, Remesh
from rvehom.loading import StrainPath
from rvehom.materials import MaterialSet, ceramic, plane_strain_C, polymer
from rvehom.periodic import box_rve

from conftest import MESHES

L = 0.0204
GF_DUCTILE = 4000.0      # N/m: a cell whose released elastic energy the band can absorb


def single(n, G_f=GF_DUCTILE, **kw):
    """Single-material (ceramic) n x n box RVE and its material map."""
    mat = ceramic(G_f_given=G_f, **kw)
    return box_rve((n, n), lengths=(L, L)), {1: mat, 2: mat}, mat


def weak_column(model, factor=0.95):
    """Lower f_t in one column of cells right of x = L/2 (a single clean crack band)."""
    mid = dolfinx.mesh.compute_midpoints(model.mesh, 2, model.cells)
    n = round(L / np.sqrt(2 * model.cell_area[0]))
    col = (mid[:, 0] > L / 2) & (mid[:, 0] < L / 2 + L / n)
    ft = model.law.tensile.f_t_nominal.copy()
    ft[col] *= factor
    model.set_cell_strength(ft)
    return col


def identity_remesh(rve):
    """A fracture-style callback that remeshes onto the same mesh (nothing may change)."""
    def identity(model):
        imap = model.V.dofmap.index_map
        nl = imap.size_local + imap.num_ghosts
        cm = model.mesh.topology.index_map(2)
        return Remesh(rve, imap.local_to_global(np.arange(nl, dtype=np.int32)),
                      cm.local_to_global(np.arange(cm.size_local, dtype=np.int32)))
    return identity


def test_uniaxial_peak_equals_ft_and_slope_and_energy():
    rve, mats, mat = single(6)
    m = ExplicitRVE(rve, mats, StrainPath(0, 100.0))
    C = plane_strain_C(mat.E, mat.nu)
    t_peak = mat.f_t / C[0, 0] / 100.0
    h = m.run(1.5 * t_peak, n_output=300)
    pk = h.peak
    assert pk["sig11"] == pytest.approx(mat.f_t, rel=0.01)              # eq 22, within 1 %
    pre = [r for r in h.rows if 0 < r["t"] < 0.9 * t_peak]
    e = np.array([r["eps11"] for r in pre])
    s = np.array([[r["sig11"], r["sig22"]] for r in pre])
    slope = np.polyfit(e, s, 1)[0]
    np.testing.assert_allclose(slope, C[:2, 0], rtol=0.01)                # C11, C21
    assert max_energy_error(h.rows, until_t=pk["t"]) < 0.02
    assert max_energy_error(h.rows) < 0.02
    assert h.rows[pk["index"]]["energy_error_work"] < 0.02            # without KE(0) in the scale
    assert h.rows[-1]["damaged_cells"] == m.nc


def test_crack_band_objectivity_three_meshes():
    """Dissipated energy = G_f x crack length (2 %), spread over 3 meshes < 5 %."""
    ratios = []
    for n in (6, 12, 18):
        rve, mats, _ = single(n)
        m = ExplicitRVE(rve, mats, StrainPath(0, 20.0))
        col = weak_column(m)
        h = m.run(4e-3 / 20.0, n_output=40)
        last = h.rows[-1]
        assert m.failed_cells()[col].all()
        assert last["damaged_cells"] == int(col.sum())                       # one band only
        assert last["sig11"] < 0.05 * h.peak["sig11"]                         # fully broken
        ratios.append(last["dissipated"] / (GF_DUCTILE * L))
        assert max_energy_error(h.rows) < 0.02
        assert last["energy_error_work"] < 0.02
    ratios = np.array(ratios)
    np.testing.assert_allclose(ratios, 1.0, rtol=0.02)
    assert ratios.max() / ratios.min() - 1 < 0.05


def test_slope_matches_implicit_C_two_phase():
    from rvehom.elastic import homogenise
    rve = box_rve((12, 12), lengths=(L, L),
                  ceramic=lambda x: ~((x[1] > 0.4 * L) & (x[1] < 0.5 * L)) & ~((x[0] > 0.3 * L) & (x[0] < 0.4 * L)))
    ms = MaterialSet(ceramic(f_t=None), polymer())
    C = homogenise(rve, ms).C
    for th, j in ((0, 0), (90, 1)):
        m = ExplicitRVE(rve, ms, StrainPath(th, 100.0), ExplicitOptions(damping=1e6))
        h = m.run(1e-5, n_output=200)
        half = h.rows[len(h.rows) // 2:]
        e = np.array([r["eps11" if j == 0 else "eps22"] for r in half])
        s = np.array([[r["sig11"], r["sig22"]] for r in half])
        slope = np.polyfit(e, s, 1)[0]
        np.testing.assert_allclose(slope, C[:2, j], rtol=0.01)
        assert max_energy_error(h.rows) < 0.02
        assert h.rows[-1]["damping"] > 0


def test_dt_limits_refused_and_blowup_detected():
    rve, mats, _ = single(4)
    m = ExplicitRVE(rve, mats, StrainPath(0, 100.0))
    assert m.dt == pytest.approx(0.9 * m.dt_crit)
    assert m.dt_crit_element <= m.dt_crit * (1 + 1e-9)                    # element bound is safe
    with pytest.raises(InputError) as ei:
        ExplicitRVE(rve, mats, StrainPath(0, 100.0), ExplicitOptions(dt=1.05 * m.dt_crit))
    msg = str(ei.value)
    assert f"{1.05 * m.dt_crit!r}"[:6] in msg and f"{m.dt_crit:.6g}" in msg
    two = box_rve((4, 4), lengths=(L, L), ceramic=lambda x: x[0] < 0.6 * L)  # excites fluctuations
    ms = MaterialSet(ceramic(f_t=None), polymer())
    ok = ExplicitRVE(two, ms, StrainPath(0, 100.0))                          # 0.9 dt_crit: stable
    assert max_energy_error(ok.run(2000 * ok.dt, n_output=50).rows) < 0.02
    bad = ExplicitRVE(two, ms, StrainPath(0, 100.0))
    bad.dt = 1.3 * bad.dt_crit                          # forced above the stable step
    rows = []

    class Keep:
        def write(self, row):
            rows.append(row)

    with pytest.raises(SimulationError, match="blow-up|energy growth"):
        bad.run(2000 * bad.dt, writer=Keep(), n_output=400)
    assert len(rows) > 1 and rows[0]["t"] == 0.0                             # history kept


def test_simplified_bc_reactions_homogeneous():
    rve, mats, mat = single(5, f_t=None)
    C = plane_strain_C(mat.E, mat.nu)
    for th in (0, 45):
        m = ExplicitRVE(rve, mats, StrainPath(th, 100.0), ExplicitOptions(bc="simplified"))
        h = m.run(2e-6, n_output=5)
        r = h.rows[-1]
        E = np.array([r["eps11"], r["eps22"], 0.0])
        np.testing.assert_allclose([r["sig11"], r["sig22"]], (C @ E)[:2], rtol=1e-8)
        np.testing.assert_allclose([r["sig11_volume"], r["sig22_volume"]], (C @ E)[:2], rtol=1e-8)
    with pytest.raises(InputError, match="shear"):
        ExplicitRVE(rve, mats, StrainPath(0, 100.0, shear=1.0), ExplicitOptions(bc="simplified"))


def test_identity_remesh_and_extra_force_hooks():
    """A Remesh onto the same mesh changes nothing; an extra spring keeps the energy balance."""
    rve, mats, _ = single(6)

    def make():
        m = ExplicitRVE(rve, mats, StrainPath(30, 100.0))
        weak_column(m)
        return m

    a, b = make(), make()
    a.run(8e-6, n_output=20)

    # power_rtol 0: dt_crit re-estimated after the remesh exactly as at the start (cold, 100 iterations)
    b.options.power_rtol = 0.0
    b.add_callback(identity_remesh(rve), every=25)
    b.run(8e-6, n_output=20)
    assert b.timings()["rebuilds"] > 0 and b.law.damaged_count(b.state) > 0
    np.testing.assert_allclose(b.sig, a.sig, rtol=1e-9, atol=1e-9 * np.abs(a.sig).max())
    np.testing.assert_array_equal(b.state.omega, a.state.omega)
    # the default: warm-started from the carried eigenvector, stopped on a relative change; its
    # estimate only grows from the start's (a Rayleigh quotient of the same mesh) and stays close
    w = make()
    w.add_callback(identity_remesh(rve), every=25)
    w.run(8e-6, n_output=20)
    assert w.timings()["rebuilds"] > 0 and w._stable_cache[1].iterations < w.options.power_iterations
    assert a.dt_crit * (1 - 1e-3) <= w.dt_crit <= a.dt_crit * (1 + 1e-9)
    np.testing.assert_allclose(w.sig, a.sig, rtol=1e-3, atol=1e-3 * np.abs(a.sig).max())

    class Spring:
        """A stiff spring between two interior nodes (a stand-in for a contact pair), through the
        force-contributor contract: nodes / force_at / omega2_bound / needs_dt_update."""

        def __init__(self, model, k):
            X = model.ops.X
            self.i = int(np.argmin(np.linalg.norm(X - [0.3 * L, 0.3 * L], axis=1)))
            self.j = int(np.argmin(np.linalg.norm(X - [0.7 * L, 0.6 * L], axis=1)))
            self.k = k

        def nodes(self, model):
            glob = model.V.dofmap.index_map.local_to_global(np.array([self.i, self.j], dtype=np.int32))
            return glob.astype(np.int64)

        def force_at(self, model, u, v):
            d = u[0] - u[1]
            return np.array([-self.k * d, self.k * d])

        def omega2_bound(self, model):
            mass = model.nodal_mass()
            return self.k * (1 / mass[self.i] + 1 / mass[self.j])

        def needs_dt_update(self, model):
            return False

    c = ExplicitRVE(rve, mats, StrainPath(30, 100.0), ExplicitOptions(dt_factor_damaged=None))   # one dt
    dt0 = c.dt
    sp_ = Spring(c, 50 * ceramic().E)
    c.add_force(sp_)
    assert c.dt < dt0                                                     # stiffer: dt lowered
    h = c.run(8e-6, n_output=40)
    u1 = c.full_displacement()                              # u_{n+1}
    u0 = u1 - c.dt * c.full_velocity()                      # u_n, the time of the row
    # leapfrog identity for a linear spring: sum_n f_n (u_{n+1} - u_{n-1})/2 = k d_n . d_{n+1} / 2
    stored = 0.5 * sp_.k * np.dot(u0[sp_.i] - u0[sp_.j], u1[sp_.i] - u1[sp_.j])
    assert h.rows[-1]["contact"] > 0
    assert max_energy_error(h.rows) < 0.02
    assert h.rows[-1]["contact"] == pytest.approx(stored, rel=1e-6)


@pytest.mark.slow
def test_one_vs_two_ranks_same_peak(mpi, tmp_path):
    out1, out2 = tmp_path / "r1.json", tmp_path / "r2.json"
    mpi(1, ["tests/mpi_explicit.py", str(out1)])
    mpi(2, ["tests/mpi_explicit.py", str(out2)])
    a, b = json.loads(out1.read_text()), json.loads(out2.read_text())
    assert b["ranks"] == 2 and a["ranks"] == 1
    assert b["dt"] == pytest.approx(a["dt"], rel=1e-10)
    for th in a["peaks"]:
        for k in ("sig11", "sig22", "t"):
            assert b["peaks"][th][k] == pytest.approx(a["peaks"][th][k], rel=1e-6, abs=1e-6 * abs(a["peaks"][th]["sig11"]))
        assert b["dissipated"][th] == pytest.approx(a["dissipated"][th], rel=1e-6)


def test_find_peak_picks_largest_along_direction():
    rows = [dict(t=i, eps11=i, eps22=0, eps12=0, sig11=s, sig22=-s, sig12=0) for i, s in enumerate([0, 3, 5, 2])]
    assert find_peak(rows, (1, 0, 0))["sig11"] == 5
    assert find_peak(rows, (0, -1, 0))["sig11"] == 5
    assert find_peak(rows, (0, 1, 0))["sig11"] == 0


def test_strength_command_csv_json_png_and_resume(tmp_path):
    from rvehom.averaging import CSV_COLUMNS, read_curve
    from rvehom.cli import main
    msh = "meshes/rectangular_95.msh"
    base = ["strength", "--mesh", msh, "--theta", "45", "--rate", "1000", "--n-output", "20", "--quiet", "--no-refine"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                    # snap-back warning on this coarse mesh
        assert main(base + ["--t-end", "6e-7", "--json", str(tmp_path / "a.json"), "--csv", str(tmp_path / "a.csv"),
                            "--png", str(tmp_path / "a.png")]) == 0
        # interrupted run (checkpoint at step 20), then resumed to the same end
        ck = str(tmp_path / "ck.npz")
        assert main(base + ["--t-end", "4e-7", "--json", str(tmp_path / "b0.json"), "--csv", str(tmp_path / "b.csv"),
                            "--checkpoint", ck, "--checkpoint-every", "20"]) == 0
        assert main(base + ["--t-end", "6e-7", "--json", str(tmp_path / "b.json"), "--csv", str(tmp_path / "b.csv"),
                            "--checkpoint", ck, "--resume"]) == 0
        assert main(base + ["--t-end", "1e-7", "--dt", "1e-6", "--json", str(tmp_path / "c.json"),
                            "--csv", str(tmp_path / "c.csv")]) == 2             # dt above dt_crit refused
    head = (tmp_path / "a.csv").read_text().splitlines()[0].split(",")
    assert tuple(head) == CSV_COLUMNS
    a = json.loads((tmp_path / "a.json").read_text())
    for k in ("peak", "theta_deg", "rate", "dt", "dt_crit", "steps", "energy_balance_error", "timings", "inputs"):
        assert k in a
    assert set(a["peak"]) == {"sig11", "sig22", "sig12", "eps11", "eps22", "eps12", "t"}
    assert a["inputs"]["mesh_sha256"] and a["inputs"]["ranks"] == 1 and a["energy_balance_error"] < 0.02
    assert (tmp_path / "a.png").stat().st_size > 1000
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["resumed"] and b["steps"] == a["steps"]
    ca, cb = read_curve(tmp_path / "a.csv"), read_curve(tmp_path / "b.csv")
    np.testing.assert_allclose(cb["sig11"][-1], ca["sig11"][-1], rtol=1e-12)
    np.testing.assert_allclose(cb["dissipated"][-1], ca["dissipated"][-1], rtol=1e-12)


def test_compressive_history_survives_remesh_and_checkpoint():
    """With the compressive law on, crushing history travels through a Remesh and a checkpoint."""
    mat = ceramic(G_f_given=GF_DUCTILE, f_c=3.0e8, phi_deg=30.0, G_c_given=2.0e5)
    rve = box_rve((6, 6), lengths=(L, L))
    mats = {1: mat, 2: mat}
    path = StrainPath(180.0, 1000.0)          # uniaxial compressive strain along x
    t_end = 8e-6

    a = ExplicitRVE(rve, mats, path)
    a.run(t_end, n_output=20)
    assert np.any(a.state.kappa_c > 0), "the path must reach the compressive law"
    b = ExplicitRVE(rve, mats, path)
    b.add_callback(identity_remesh(rve), every=25)
    b.run(t_end, n_output=20)
    assert b.timings()["rebuilds"] > 0
    np.testing.assert_array_equal(b.state.kappa_c, a.state.kappa_c)
    np.testing.assert_array_equal(b.state.omega_c, a.state.omega_c)
    np.testing.assert_allclose(b.sig, a.sig, rtol=1e-9, atol=1e-9 * np.abs(a.sig).max())
    # checkpoint round trip keeps the compressive fields
    c = ExplicitRVE(rve, mats, path)
    c.load_state(a.state_dict())
    np.testing.assert_array_equal(c.state.kappa_c, a.state.kappa_c)
    np.testing.assert_array_equal(c.state.dc, a.state.dc)
    info = a.info()
    assert "compressive" in json.dumps(info, default=str)


@pytest.mark.slow
def test_whole_run_energy_balance_with_the_damaged_dt_factor(tmp_path):
    """Post-peak crack closures gain energy near dt_crit: the default dt_factor_damaged keeps the
    whole-run balance error small (< 1e-3 here) and far below the one-factor run's."""
    from rvehom.materials import MaterialSet
    from rvehom.source import MeshSource
    from rvehom.strength import StrengthParams, run_strength
    rve = MeshSource(file=str(MESHES / "rectangular_95.msh")).load()
    err = {}
    for name, f in (("default", 0.35), ("one factor", None)):
        p = StrengthParams(theta_deg=0.0, rate=100.0, explicit=ExplicitOptions(dt_factor_damaged=f), refine=False)
        r = run_strength(rve, MaterialSet(), p, tmp_path / f"{f}.csv").result
        assert r["peak_index"] < r["rows"] - 20                         # well past the peak
        err[name] = r["energy_balance_error_max"]
    assert err["default"] < 1e-3
    assert err["one factor"] > 5 * err["default"]


def test_rve_validity_in_time_and_peak_found(tmp_path):
    """A 10 1/s run of a 20 mm cell is an RVE in time, a 1000 1/s run is not (numbers in the JSON);
    a run ended before any failure says it found no peak."""
    from rvehom.strength import StrengthParams, run_strength
    rve, mats, _ = single(16, G_f=ceramic().G_f)
    slow = run_strength(rve, mats, StrengthParams(rate=10.0, strain_end=2e-3, refine=False), tmp_path / "a.csv").result
    fast = run_strength(rve, mats, StrengthParams(rate=1000.0, strain_end=2e-3, refine=False), tmp_path / "b.csv").result
    v_slow, v_fast = slow["rve_validity"], fast["rve_validity"]
    assert v_slow["verdict"] == "valid" and v_slow["ratio"] > 8
    assert v_fast["verdict"] == "not valid" and v_fast["ratio"] < 8
    t_tr = L / np.sqrt(slow["elastic"]["C_Pa"][0][0] / ceramic().rho)
    assert v_slow["transit_time_s"] == pytest.approx(t_tr, rel=1e-12)
    assert slow["peak_found"] and fast["peak_found"]
    assert abs(slow["initial_slope"]["ratio"] - 1) < 1e-3 and slow["initial_slope"]["flag"] is None
    short = run_strength(rve, mats, StrengthParams(rate=10.0, strain_end=1e-4, refine=False), tmp_path / "c.csv").result
    assert not short["peak_found"] and "no cell damaged" in short["peak_note"]
