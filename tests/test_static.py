"""Quasi-static strength path (rvehom.static): peak, crack-band dissipation, energy, CLI, sweep, MPI."""

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import MESHES, ROOT
from rvehom import laws
from rvehom import static as S
from rvehom.averaging import CSV_COLUMNS, read_curve
from rvehom.errors import InputError
from rvehom.materials import ceramic, plane_strain_C
from rvehom.periodic import box_rve
from rvehom.static import DEFAULT_STOP_DROP, run_static, secant_stiffness
from rvehom.strength import StrengthParams, run_strength

sys.path.insert(0, str(Path(__file__).parent))
from mpi_static import notched_column  # noqa: E402

L = 0.0204


def test_secant_stiffness_gives_the_law_stress():
    mat = ceramic()
    n = 300
    law = laws.from_materials({1: mat}, np.ones(n, int), np.full(n, 1e-8))
    rng = np.random.default_rng(1)
    eps = rng.normal(size=(n, 3)) * 1e-3
    _, st = law.update(eps, law.initial_state())
    assert 0 < st.damaged.size < n and st.omega.max() == 1.0
    eps2 = eps * rng.uniform(0.2, 1.0, size=(n, 1)) + rng.normal(size=(n, 3)) * 1e-4   # other directions too
    D = secant_stiffness(law, eps2, st.omega)
    s = law.stress(eps2, st)
    assert np.max(np.abs(np.einsum("nij,nj->ni", D, eps2) - s)) < 1e-12 * np.max(np.abs(s))
    assert np.all(np.linalg.eigvalsh(D) > -1e-6 * mat.E)                     # secant: never negative


def test_uniform_cell_peak_is_ft_slope_is_implicit_C_and_energy_balances(tmp_path):
    mat = ceramic(G_f_given=4000.0)
    rve = box_rve((6, 6), lengths=(L, L))
    run = run_static(rve, {1: mat, 2: mat}, StrengthParams(theta_deg=0.0, static=True), tmp_path / "c.csv")
    r = run.result
    assert r["method"] == "static" and r["rate"] == "static" and r["peak_found"]
    assert r["peak"]["sig11"] == pytest.approx(mat.f_t, rel=1e-9)                  # eq 22 at the onset
    C = plane_strain_C(mat.E, mat.nu)
    assert r["peak"]["sig22"] == pytest.approx(mat.f_t * C[0, 1] / C[0, 0], rel=1e-9)
    assert r["initial_slope"]["ratio"] == pytest.approx(1.0, abs=1e-9)            # vs rvehom.elastic
    assert r["energy_balance_error_max"] < 1e-6
    assert r["post_peak_drop"] >= DEFAULT_STOP_DROP and r["damaged_cells"] == 72
    assert tuple((tmp_path / "c.csv").read_text().splitlines()[0].split(",")) == CSV_COLUMNS
    c = read_curve(tmp_path / "c.csv")
    assert np.all(c["kinetic"] == 0) and np.all(np.diff(c["dissipated"]) >= -1e-12)


def test_weak_column_dissipation_is_Gf_times_crack_length(tmp_path):
    """A notched weak column (the paper's ceramic, cells below the snap-back size): the crack
    runs cell by cell through the RVE's snap-back; dissipation = G_f x measured crack length."""
    from mpi4py import MPI
    rve, mats, mat = notched_column(52, MPI.COMM_WORLD)
    r = run_static(rve, mats, StrengthParams(theta_deg=0.0, static=True, refine=False, stop_drop=0.8),
                   tmp_path / "c.csv").result
    # measured: secant only 111 solves in 21 steps; Newton (secant fallback in ~1 step of 5) 588 in
    # 81 steps: that path ends at a later saw-tooth top (a longer crack), so the bound is per step
    assert r["solves"] < 10 * r["steps"] and r["unconverged_steps"] == 0
    assert r["peak"]["sig11"] < 0.9 * mat.f_t * 1.0001                            # the notch starts it
    assert r["crack_length"] > 3 * L / 52                                         # a crack grew
    assert r["dissipated_end"] == pytest.approx(mat.G_f * r["crack_length"], rel=0.05)
    assert r["energy_balance_error_max"] < 0.05
    # a whole-run error above 1 % carries its explanation (the trapezoid over snap-back steps)
    assert ("energy_balance_note" in r) == (r["energy_balance_error_max"] > 0.01)
    assert r["energy_balance_error"] < 1e-6
    c = read_curve(tmp_path / "c.csv")
    lam = np.hypot(c["eps11"], c["eps22"])
    assert np.min(np.diff(lam[c["damaged_cells"] > 0])) < 0                        # snap-back passed


def test_a_cell_failing_everywhere_at_once_runs_to_separation(tmp_path):
    """The notched column on 16 x 16 cells without refinement (cells far above the snap-back
    size): every cell softens, and all run out of strength in the same load step. The secant
    solve after it (the stiffness down to the cracked cells' remainder, the last fluctuation a
    far too large initial guess for CG: its divergence test fired at iteration 0) stopped such a
    run with 'the linear solve failed'. It now runs to separation."""
    from mpi4py import MPI
    rve, mats, mat = notched_column(16, MPI.COMM_WORLD)
    r = run_static(rve, mats, StrengthParams(theta_deg=0.0, static=True, refine=False, stop_drop=0.99),
                   tmp_path / "c.csv").result
    c = read_curve(tmp_path / "c.csv")
    assert r["post_peak_drop"] > 0.99 and c["sig11"][-1] < 0.01 * c["sig11"].max()
    assert r["dissipated_end"] == pytest.approx(mat.G_f * r["crack_length"], rel=0.05)
    assert r["energy_balance_error"] < 1e-6


def test_a_step_that_cannot_be_solved_after_the_peak_ends_the_run_with_its_rows(tmp_path, monkeypatch):
    """A SimulationError in a load step after the peak ends the path with the rows so far and a
    note (the result and the curve are kept); before the peak the error stands."""
    from mpi4py import MPI
    from rvehom.errors import SimulationError
    rve, mats, mat = notched_column(24, MPI.COMM_WORLD)
    params = StrengthParams(theta_deg=0.0, static=True, refine=False, stop_drop=0.8)
    ref = run_static(rve, mats, params, tmp_path / "ref.csv").result
    step = S.StaticModel.step

    def failing(at):
        def f(self, *a, **k):
            if self.nstep >= at:
                raise SimulationError("static: the linear solve failed (a test)")
            return step(self, *a, **k)
        return f

    at = ref["peak_index"] + 2
    assert at < ref["rows"] - 1                                 # a row after the peak, before the end
    monkeypatch.setattr(S.StaticModel, "step", failing(at))
    r = run_static(rve, mats, params, tmp_path / "c.csv").result
    assert r["peak"]["sig11"] == ref["peak"]["sig11"] and r["rows"] < ref["rows"]
    assert any("could not be solved" in n and "a test" in n for n in r["notes"])
    assert len(read_curve(tmp_path / "c.csv")["sig11"]) == r["rows"]
    monkeypatch.setattr(S.StaticModel, "step", failing(1))
    with pytest.raises(SimulationError, match="a test"):
        run_static(rve, mats, params, tmp_path / "c2.csv")


def test_the_macro_strain_never_reverses_after_the_peak(tmp_path):
    """theta 135 (tension along y, compression along x) on a 20 x 20 cell with a 95 % ceramic
    square, to separation: once the crack along x is open, the consistent-tangent Newton found
    a step with lambda < 0 (the control met by a cell that cracks under the opposite macro strain):
    the path jumped to the reversed strain (row 82: eps11 +2.5e-4, eps22 -2.5e-4), the loading
    stress to -0.69 x the peak and the whole-run energy error to 20 %. Such a step is rejected
    (newton_reversals) and the secant iterations, whose lambda is positive, take it."""
    from mpi4py import MPI
    from rvehom.materials import MaterialSet
    rve = box_rve((20, 20), lengths=(L, L), comm=MPI.COMM_SELF,
                  ceramic=lambda m: (np.abs(m[0] - L / 2) < 0.475 * L) & (np.abs(m[1] - L / 2) < 0.475 * L))
    r = run_static(rve, MaterialSet().by_tag(), StrengthParams(theta_deg=135.0, static=True, refine=False,
                                                               stop_drop=0.99), tmp_path / "c.csv").result
    c = read_curve(tmp_path / "c.csv")
    d = np.asarray(r["direction"])
    along = c["eps11"] * d[0] + c["eps22"] * d[1] + 2 * c["eps12"] * d[2]
    assert r["rows"] > 100 and np.all(along >= 0) and r["newton_reversals"] > 0
    assert r["post_peak_drop"] <= 1.0 and r["energy_balance_error_max"] < 0.1


def test_newton_on_the_assembled_tangent_once_the_low_rank_set_is_full(tmp_path, monkeypatch):
    """With the low-rank set capped at 10 cells, the weak column's path fills it early. From
    there on the whole-mesh Newton solves its tangent by one MUMPS LU an iteration (the
    Woodbury iterations before that are unchanged). The same peak, D = G_f x crack length, and
    Newton, not the secant iterations by CG, takes most of the steps."""
    from mpi4py import MPI
    rve, mats, mat = notched_column(52, MPI.COMM_WORLD)
    params = StrengthParams(theta_deg=0.0, static=True, refine=False, stop_drop=0.8)
    ref = run_static(rve, mats, params, tmp_path / "ref.csv").result
    monkeypatch.setattr(S.ElasticWoodbury, "MAX_DENSE", 30)
    r = run_static(rve, mats, params, tmp_path / "c.csv").result
    assert ref["sparse_newton_iterations"] == 0 and r["sparse_newton_iterations"] > 0
    assert r["peak"]["sig11"] == pytest.approx(ref["peak"]["sig11"], rel=1e-6)
    assert r["dissipated_end"] == pytest.approx(mat.G_f * r["crack_length"], rel=0.05)
    assert r["newton_steps"] > r["newton_fallbacks"] and r["unconverged_steps"] == 0
    monkeypatch.setattr(S, "SPARSE_NEWTON", False)           # the former path: the secant by CG
    old = run_static(rve, mats, params, tmp_path / "old.csv").result
    assert old["sparse_newton_iterations"] == 0 and old["cg_fallback_solves"] > r["cg_fallback_solves"]


def test_rate_with_static_refused_and_no_checkpoint(tmp_path):
    from rvehom.cli import main
    base = ["strength", "--mesh", str(MESHES / "rectangular_95.msh"), "--theta", "0", "--json",
            str(tmp_path / "p.json"), "--csv", str(tmp_path / "c.csv"), "--quiet"]
    assert main(base + ["--static", "--rate", "10"]) == 2
    assert not (tmp_path / "p.json").exists()
    rve = box_rve((4, 4), lengths=(L, L))
    from rvehom.strength import Checkpoint
    mat = ceramic(G_f_given=4000.0)
    with pytest.raises(InputError, match="--checkpoint"):
        run_strength(rve, {1: mat, 2: mat}, StrengthParams(static=True), tmp_path / "c.csv",
                     checkpoint=Checkpoint(str(tmp_path / "k.npz"), 10))


def _static_cli(tmp_path, mesh: str, theta: str, *extra: str) -> int:
    """`rvehom strength --static` on a committed mesh (warnings silenced), -> exit code; writes
    tmp_path/p.json and c.csv."""
    from rvehom.cli import main
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return main(["strength", "--mesh", str(MESHES / mesh), "--theta", theta, "--static", "--no-refine",
                     *extra, "--json", str(tmp_path / "p.json"), "--csv", str(tmp_path / "c.csv"), "--quiet"])


def test_strength_command_static_json(tmp_path):
    assert _static_cli(tmp_path, "laminate_90.msh", "90", "--ceramic-G_f", "400") == 0
    a = json.loads((tmp_path / "p.json").read_text())
    for k in ("peak", "method", "rate", "crack_length", "dissipated_end", "energy_balance_error",
              "energy_balance_error_max", "solves", "inputs", "refinement", "newton_full_checks",
              "reduced_fallbacks", "reduced_secant_steps"):
        assert k in a, k
    assert a["method"] == "static" and a["inputs"]["strength"]["static"] is True
    # (every cell of this coarse laminate cracks at once: no low-rank set, the reduced Newton
    # hands every step to the whole-mesh solvers, and says so)
    assert a["reduced_newton"] is True and a["reduced_fallbacks"] > 0
    assert a["peak"]["sig22"] > 0


def test_compression_path_is_elastic_and_censored_not_an_error(tmp_path):
    """A path that stretches no brittle cell (equal biaxial compression of a laminate): the
    static run loads elastically to strain_end and reports no peak (a censored point), exit 0."""
    assert _static_cli(tmp_path, "laminate_90.msh", "225", "--strain-end", "1e-3") == 0
    a = json.loads((tmp_path / "p.json").read_text())
    assert a["peak_found"] is False and a["dissipated_end"] == 0.0
    assert any("no live brittle cell is stretched" in n for n in a["notes"])
    cv = read_curve(tmp_path / "c.csv")
    assert cv["eps11"][-1] == pytest.approx(-1e-3 / np.sqrt(2), rel=1e-9)     # loaded to the strain magnitude
    assert np.all(cv["sig11"][1:] < 0) and a["energy_balance_error_max"] < 1e-8


def test_crushing_stops_the_static_path_with_one_line(tmp_path):
    """The static path has the tensile law only: once a cell's compressive damage starts, it stops
    with a SimulationError that names the explicit path (exit 3)."""
    assert _static_cli(tmp_path, "rectangular_95.msh", "180", "--ceramic-f_c", "2.6e8", "--ceramic-phi_deg", "5",
                       "--strain-end", "4e-3") == 3


def test_sweep_scene_with_static_and_a_rate(tmp_path):
    from rvehom import static
    from rvehom.cli import main
    static._SHARED.clear()                                    # (an earlier test's cell must not count)
    from rvehom.sweep import load_scene, make_cases
    scene = tmp_path / "s.toml"
    scene.write_text(f'name = "st"\n[mesh]\nfile = "{MESHES / "laminate_90.msh"}"\n[load]\nthetas = [90, 85]\n'
                     f'rates = ["static", 300]\nstrain_end = 1.2e-3\nrefine = false\n[output]\nn_output = 30\n'
                     f'[materials.ceramic]\nG_f = 400.0\n')
    cases = make_cases(load_scene(scene))
    assert {c.id for c in cases} == {f"laminate_90_r{r}_t{a}" for r in ("static", "300") for a in (90, 85)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["sweep", str(scene), "-o", str(tmp_path / "out"), "--quiet"]) == 0
    st = json.loads((tmp_path / "out" / "cases" / "laminate_90_rstatic_t90.json").read_text())
    ex = json.loads((tmp_path / "out" / "cases" / "laminate_90_r300_t90.json").read_text())
    assert st["status"] == "ok" and st["rate"] == "static" and st["method"] == "static"
    assert ex["status"] == "ok" and ex["method"] == "explicit"
    # the sweep reloads the mesh per case: the second static case shares the first's set-up (by content)
    st85 = json.loads((tmp_path / "out" / "cases" / "laminate_90_rstatic_t85.json").read_text())
    assert st85["status"] == "ok" and [st["setup_reused"], st85["setup_reused"]] == [False, True]
    with pytest.raises(InputError, match="rates entry"):
        from rvehom.sweep import parse_scene
        parse_scene({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "load": {"rates": ["quasi"]}})


@pytest.mark.slow
def test_one_vs_two_ranks_identical_curve(mpi, tmp_path):
    out = {}
    for n in (1, 2):
        mpi(n, ["tests/mpi_static.py", str(tmp_path / f"r{n}.json"), str(tmp_path / f"c{n}.csv")])
        out[n] = json.loads((tmp_path / f"r{n}.json").read_text())
    assert out[2]["ranks"] == 2 and out[1]["steps"] > 5
    for n in (1, 2):                                          # the second run on the shared set-up
        assert out[n]["setup_reused"] == [False, True] and out[n]["again_same_curve"]
    a, b = (tmp_path / "c1.csv").read_text(), (tmp_path / "c2.csv").read_text()
    assert a == b                                             # every row, bit for bit
    assert ROOT.exists()


def _box_model_12():
    """A uniform 12 x 12 ceramic cell's StaticModel (G_f 4000 N/m, direction (1, 0.2, 0.3)), one
    rank: (model, problem, direction)."""
    from mpi4py import MPI
    from rvehom.static import StaticModel, _canonical, _gather_cells
    mat = ceramic(G_f_given=4000.0)
    rve = box_rve((12, 12), lengths=(L, L), comm=MPI.COMM_SELF)
    mats = {1: mat, 2: mat}
    ex = StrengthParams().explicit
    gathered, (n_red, lengths, _) = _gather_cells(rve, mats, "periodic")
    prob = _canonical(*gathered, n_red, lengths, "periodic")
    d = np.array([1.0, 0.2, 0.3])
    return StaticModel(prob, mats, d, ex.law, ex.snap_margin), prob, d


def test_low_rank_solve_equals_a_direct_solve_of_the_assembled_secant_stiffness():
    """The Woodbury solves on one elastic factorisation (rvehom.static.ElasticWoodbury) give the
    unit-strain fluctuation of the assembled K = G^T A D_sec G (scipy spsolve) on a damaged cell."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from rvehom.static import RESIDUAL_STIFFNESS
    model, prob, d = _box_model_12()
    rng = np.random.default_rng(3)
    omega = np.zeros(model.n)
    # the damaged set grows between the solves: low-rank while 3 x damaged <= MAX_RANK_SHARE x dofs,
    # then (0.4 of the cells) the CG fallback; both equal a direct solve
    for k, share in enumerate((0.03, 0.04, 0.4)):
        cells = rng.choice(model.n, int(share * model.n), replace=False)
        omega[cells] = rng.uniform(0.2, 0.95, cells.size)
        eps = rng.normal(size=(model.n, 3)) * 1e-4 + 3e-4 * d
        D = secant_stiffness(model.law, eps, omega)
        e1, u1 = model.unit_strain(D)
        W = (D + RESIDUAL_STIFFNESS * model.C) * prob.area[:, None, None]
        Wb = sp.block_diag(list(W), format="csr")
        Gf = prob.G[:, prob.free]
        K = (Gf.T @ Wb @ Gf).tocsc()
        rhs = -(Gf.T @ (np.einsum("nij,j->ni", D, d) * prob.area[:, None]).ravel())
        ref = spla.spsolve(K, rhs)
        assert np.max(np.abs(u1[prob.free] - ref)) < 1e-8 * np.max(np.abs(ref))
        if k < 2:
            assert model.linear_counts()["woodbury_cells"] == int(np.count_nonzero(omega))
            assert model.cg_fallbacks == 0
    assert model.cg_fallbacks >= 1


def test_newton_tangent_solve_and_step_agree_with_direct_solves_and_the_secant_step():
    """The Newton pieces on a damaged 12 x 12 cell: law_tangent is the law's own derivative
    (central differences to 1e-5), ElasticWoodbury.solve_many with the non-symmetric tangent blocks
    equals scipy spsolve of the assembled tangent, and a Newton step reaches the same point as the
    secant fixed point from the same committed state (the same control and equilibrium)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from mpi4py import MPI
    from rvehom.static import RESIDUAL_STIFFNESS, StaticModel, _canonical, _gather_cells
    model, prob, d = _box_model_12()
    mat, ex = ceramic(G_f_given=4000.0), StrengthParams().explicit
    rng = np.random.default_rng(5)
    e0 = float(model.law.tensile.e0[0])
    eps = np.tile(0.8 * e0 * d / np.linalg.norm(d), (model.n, 1)) + rng.normal(size=(model.n, 3)) * 0.02 * e0
    hot = rng.choice(model.n, 12, replace=False)
    eps[hot] *= 1.6                                                   # these cells soften
    sig, st = model.law.update(eps, model.state)
    sub = st.damaged
    assert 0 < sub.size <= 20
    Dt = model.law_tangent(eps, sub, model.state)
    h = 1e-4 * np.max(np.abs(eps[sub]), axis=1)
    for k in range(3):
        ep, em = eps.copy(), eps.copy()
        ep[sub, k] += h
        em[sub, k] -= h
        cd = (model.law.update(ep, model.state)[0][sub] - model.law.update(em, model.state)[0][sub]) / (2 * h[:, None])
        assert np.max(np.abs(Dt[:, :, k] - cd)) < 1e-5 * np.max(np.abs(model.C))
    assert np.max(np.abs(Dt - np.swapaxes(Dt, 1, 2))) > 1e-6 * mat.E           # not symmetric
    # the tangent solve (two right-hand sides) against a direct sparse solve
    model.unit_strain(model.C)                                        # builds the elastic factorisation
    w = model.wood
    assert w.add(sub)
    Wc = np.zeros((w.cells.size, 3, 3))
    Wc[w.slots(sub)] = (model.C[sub] - Dt) * prob.area[sub, None, None]
    f = prob.free
    B = rng.normal(size=(f.size, 2))
    X = w.solve_many(Wc, np.column_stack([w.kel_solve(B[:, 0]), w.kel_solve(B[:, 1])]), B, None)
    Dall = model.C.copy()
    Dall[sub] = Dt
    W = (Dall + RESIDUAL_STIFFNESS * model.C) * prob.area[:, None, None]
    Gf = prob.G[:, f]
    K = (Gf.T @ sp.block_diag(list(W), format="csr") @ Gf).tocsc()
    ref = np.column_stack([spla.spsolve(K, B[:, j]) for j in range(2)])
    assert np.max(np.abs(X - ref)) < 1e-8 * np.max(np.abs(ref))
    # one post-onset step, Newton against the secant fixed point, from the same committed state
    crve, cmats, _ = notched_column(52, MPI.COMM_SELF)                 # cells below the snap-back size
    gathered, (n_red, lengths, _) = _gather_cells(crve, cmats, "periodic")
    cprob = _canonical(*gathered, n_red, lengths, "periodic")
    out = {}
    for newton in (False, True):
        m = StaticModel(cprob, cmats, np.array([1.0, 0.0, 0.0]), ex.law, ex.snap_margin)
        m.commit(*m.step(0.0)[1])                                     # to the first onset (secant)
        ok, res = m.step(1.0 / 25, newton=newton)                       # the first share after the onset
        assert ok
        out[newton] = res
    assert out[True][0] == pytest.approx(out[False][0], rel=1e-3)                     # lambda
    s_n, s_s = (m.mean_stress_of(out[k][3]) for k in (True, False))
    assert np.max(np.abs(s_n - s_s)) < 1e-3 * np.max(np.abs(s_s))
    assert m.newton_steps == 1


@pytest.mark.parametrize("kind", ["newton", "secant"])
def test_reduced_step_reaches_the_point_of_the_whole_mesh_step(kind, monkeypatch):
    """The Newton on the damaged cells only (_newton_reduced) and its secant fallback
    (_secant_reduced) against the whole-mesh Newton / secant step from the same committed
    states: three post-onset steps of the notched column (the later ones from run_path's
    extrapolating predictor), the same lambda and mean stress (to the step tolerance), each
    step accepted by the whole-mesh check (REDUCED_MAX_ITER 0 sends every step to the reduced
    secant)."""
    from mpi4py import MPI
    from rvehom import static
    from rvehom.static import StaticModel, _canonical, _gather_cells
    ex = StrengthParams().explicit
    crve, cmats, _ = notched_column(52, MPI.COMM_SELF)
    gathered, (n_red, lengths, _) = _gather_cells(crve, cmats, "periodic")
    cprob = _canonical(*gathered, n_red, lengths, "periodic")
    if kind == "secant":
        monkeypatch.setattr(static, "REDUCED_MAX_ITER", 0)
    runs = {}
    for reduced in (False, True):
        monkeypatch.setattr(static, "REDUCED_NEWTON", reduced)
        m = StaticModel(cprob, cmats, np.array([1.0, 0.0, 0.0]), ex.law, ex.snap_margin)
        m.commit(*m.step(0.0)[1])
        pts = []
        old, last = None, None
        for share in (1.0 / 25, 0.1, 0.2):
            pred = None                                   # the third step from run_path's predictor
            if old is not None and kind == "newton":
                f = share / last
                pred = (m.u + (m.u - old[0]) * f, m.lam + (m.lam - old[1]) * f, f)
            ok, res = m.step(share, pred, newton=kind == "newton" or reduced)
            assert ok
            pts.append((res[0], m.mean_stress_of(res[3]), res[4].damaged.size))
            old, last = (m.u, m.lam), share
            m.commit(*res)
        runs[reduced] = (pts, m)
    m = runs[True][1]
    for (la, sa, na), (lb, sb, nb) in zip(runs[False][0], runs[True][0]):
        assert lb == pytest.approx(la, rel=2e-3)
        assert np.max(np.abs(sb - sa)) < 2e-3 * np.max(np.abs(sa))
        assert na == nb
    assert m.newton_full_checks >= 3 and m.reduced_fallbacks == 0
    if kind == "secant":
        assert m.reduced_secant_steps == 3
    else:
        assert m.newton_steps == 3 and m.reduced_secant_steps == 0


def test_batched_woodbury_columns_do_not_depend_on_their_batch():
    """ElasticFactor.cells_columns: a cell's three columns K_el^-1 G_c^T (one padded
    BATCH_COLUMNS-column solve per cell) have the same bits asked alone, in a set update of 9
    cells, and from the cache, and they solve K_el x = G_c^T (so a run does not depend on
    the runs before it on a shared factor)."""
    from rvehom import static
    model, prob, d = _box_model_12()
    model.unit_strain(model.C)                                        # builds the elastic factorisation
    fac = model.wood.factor
    Gf = model.shared.Gfree
    cells = np.array([7, 3, 40, 41, 90, 11, 128, 64, 5])
    rows = (3 * cells[:, None] + np.arange(3)).ravel()
    alone = {}
    for c in cells[::-1]:
        fac._cols.clear()
        Xi, fresh = fac.cells_columns(np.array([c]), Gf[3 * c:3 * c + 3])
        assert fresh == 1
        alone[int(c)] = Xi
    fac._cols.clear()
    X9, fresh9 = fac.cells_columns(cells, Gf[rows])
    assert fresh9 == cells.size
    for i, c in enumerate(cells):
        assert np.array_equal(X9[:, 3 * i:3 * i + 3], alone[int(c)])
    Xc, fresh = fac.cells_columns(cells[::-1], Gf[(3 * cells[::-1, None] + np.arange(3)).ravel()])
    assert fresh == 0 and np.array_equal(Xc[:, :3], alone[int(cells[-1])])
    R = fac.K @ X9 - Gf[rows].toarray().T
    assert np.linalg.norm(R) <= 1e-10 * np.linalg.norm(Gf[rows].toarray())
    assert static.BATCH_COLUMNS % 4 == 0
    # a cache smaller than the batch (its oldest cells are evicted while the new ones are
    # stored): the same columns, none lost (a KeyError of the first version, on rectangular_99)
    small = type(fac).MAX_CACHED_DOUBLES
    try:
        type(fac).MAX_CACHED_DOUBLES = 3 * fac.n * 2                 # two cells
        fac._cols.clear()
        fac.cells_columns(cells[:2], Gf[rows[:6]])
        Xs, fresh = fac.cells_columns(cells, Gf[rows])
        assert fresh == cells.size - 2 and np.array_equal(Xs, X9) and len(fac._cols) <= 2
    finally:
        type(fac).MAX_CACHED_DOUBLES = small


def test_strain_end_caps_a_compression_dominated_path(tmp_path):
    """theta 280 (mostly compression, a little tension along 1) with the tensile law only: the
    first cell cracks only far beyond the explicit path's strain end; the static path stops at
    strain_end like the explicit one (elastic up to it, no peak), not at a 'peak' of GPa reached
    at several per cent strain."""
    assert _static_cli(tmp_path, "rectangular_95.msh", "280", "--no-refine", "--strain-end", "2e-3") == 0
    a = json.loads((tmp_path / "p.json").read_text())
    cv = read_curve(tmp_path / "c.csv")
    mag = np.hypot(cv["eps11"], cv["eps22"])
    assert mag.max() <= 2e-3 * (1 + 1e-9)
    assert a["peak_found"] is False and a["dissipated_end"] == 0.0
    assert any("beyond strain_end" in n for n in a["notes"])
    assert np.all(cv["sig22"][1:] < 0) and a["energy_balance_error_max"] < 1e-8


def test_refine_h_reaches_the_refinement_and_is_refused_with_no_refine(tmp_path):
    """--refine-h with --no-refine is refused naming it (exit 2, no result file)."""
    assert _static_cli(tmp_path, "laminate_90.msh", "90", "--refine-h", "1e-4") == 2
    assert _static_cli(tmp_path, "laminate_90.msh", "90", "--refine-h", "auto") == 2
    assert not (tmp_path / "p.json").exists()
    from rvehom.commands.options import length_or_auto
    from rvehom.strength import StrengthParams
    assert StrengthParams(static=True, refine_h=length_or_auto("Auto")).refine_h == "auto"
    assert StrengthParams(static=True, refine_h=length_or_auto("1.4e-4")).refine_h == 1.4e-4
    with pytest.raises(InputError, match=r"^--refine-h = 'fine' is not allowed: expected a length in m in \(0, 1\], or \"auto\""):
        StrengthParams(static=True, refine_h="fine")
    assert _static_cli(tmp_path, "laminate_90.msh", "90", "--refine-mode", "uniform") == 2    # with --no-refine
    with pytest.raises(SystemExit) as ex:                      # argparse's choices
        _static_cli(tmp_path, "laminate_90.msh", "90", "--refine-mode", "even")
    assert ex.value.code == 2
    assert not (tmp_path / "p.json").exists()
    with pytest.raises(InputError, match=r"^--refine-mode = 'even' is not allowed: expected auto or local or uniform"):
        StrengthParams(static=True, refine_mode="even")
    with pytest.raises(InputError, match=r"^--refine-mode = 'local' is not allowed: expected auto \(the default\) with --no-refine"):
        StrengthParams(static=True, refine_mode="local", refine=False)


def test_own_C_star_equals_the_implicit_one_and_shared_setup_gives_the_same_run(tmp_path):
    """The static result's C* comes from its own elastic factorisation (StaticModel.elastic_C, no
    DOLFINx solve): equal to rvehom.elastic's implicit C* of the same two-phase mesh to 1e-9, for
    both boundary kinds. The set-up shared across runs on one cell (rvehom.static.StaticShared)
    gives byte-identical curves and the same result as a fresh set-up, in either order of angles."""
    from dataclasses import replace

    from mpi4py import MPI
    from rvehom import static as S
    from rvehom.elastic import homogenise
    from rvehom.materials import MaterialSet
    mats = MaterialSet(ceramic=ceramic(G_f_given=400.0))
    rve = box_rve((8, 8), lengths=(L, L), comm=MPI.COMM_SELF,
                  ceramic=lambda m: (np.abs(m[0] - L / 2) < 0.35 * L) & (np.abs(m[1] - L / 2) < 0.35 * L))

    def run(theta, name, bc="periodic", **kw):
        p = StrengthParams(theta_deg=theta, static=True, refine=False, **kw)
        p = replace(p, explicit=replace(p.explicit, bc=bc))
        r = run_static(rve, mats, p, tmp_path / name).result
        return r, (tmp_path / name).read_bytes()

    for bc in ("periodic", "simplified"):
        S._SHARED.clear()
        r, _ = run(0.0, f"c_{bc}.csv", bc, strain_end=1e-5)        # elastic to the strain end: C* only
        ref = np.asarray(homogenise(rve, mats, bc=bc).C, float)
        own = np.asarray(r["elastic"]["C_Pa"], float)
        assert np.array_equal(np.isnan(own), np.isnan(ref))                     # simplified: no shear entries
        assert np.nanmax(np.abs(own - ref)) < 1e-9 * np.nanmax(np.abs(ref))
        if bc == "periodic":                        # (simplified: NaN shear entries, as before)
            assert r["initial_slope"]["ratio"] == pytest.approx(1.0, abs=1e-8)   # K_el carries 1 + 1e-9
    S._SHARED.clear()
    fresh = {th: run(th, f"f{th:g}.csv") for th in (0.0, 45.0)}
    S._SHARED.clear()
    shared = {th: run(th, f"s{th:g}.csv") for th in (45.0, 0.0)}         # the other order: 0 reuses 45's set-up
    assert not shared[45.0][0]["setup_reused"] and shared[0.0][0]["setup_reused"]
    assert shared[0.0][0]["factorisations"] == fresh[0.0][0]["factorisations"] - 1     # no K_el factorisation
    assert shared[0.0][0]["woodbury_cells_reused"] > 0
    for th in (0.0, 45.0):
        assert shared[th][1] == fresh[th][1]                                   # the curve, byte for byte
        for k in ("peak", "dissipated_end", "crack_length", "steps", "solves", "elastic"):
            assert shared[th][0][k] == fresh[th][0][k]
    S._SHARED.clear()


@pytest.mark.parametrize("theta", [45.0, 135.0])
def test_compiled_law_gives_the_numpy_law_curve_byte_for_byte(tmp_path, theta):
    """The static path's law calls through the compiled law (rvehom.fused.law_update, the
    default where numba runs) and through the numpy CellLaw.update give the same curve byte for
    byte and the same counts, past the peak (two phases, linear softening, the reduced Newton,
    its whole-mesh checks and any fallback on both sides); the result names the kernel."""
    from dataclasses import replace

    from mpi4py import MPI
    from rvehom import fused
    from rvehom import static as S
    from rvehom.materials import MaterialSet
    if not fused.available():
        pytest.skip("numba unavailable: no compiled law here")
    rve = box_rve((14, 14), lengths=(L, L), comm=MPI.COMM_SELF,
                  ceramic=lambda m: (np.abs(m[0] - L / 2) < 0.4 * L) & (np.abs(m[1] - L / 2) < 0.4 * L))
    out = {}
    for kernel in ("numpy", "compiled"):
        S._SHARED.clear()                        # no columns shared between the two
        p = StrengthParams(theta_deg=theta, static=True, refine=False, stop_drop=0.95)
        p = replace(p, explicit=replace(p.explicit, kernel=kernel))
        r = run_static(rve, MaterialSet(), p, tmp_path / f"{kernel}.csv").result
        out[kernel] = (r, (tmp_path / f"{kernel}.csv").read_bytes())
    (rn, cn), (rc, cc) = out["numpy"], out["compiled"]
    assert rn["model"]["law_kernel"] == "numpy" and rc["model"]["law_kernel"] == "compiled"
    assert rn["peak_found"] and rn["post_peak_drop"] >= 0.9 and rn["damaged_cells"] > 5
    assert cc == cn
    for k in ("peak", "dissipated_end", "crack_length", "steps", "solves", "newton_iterations",
              "secant_iterations", "reduced_fallbacks"):
        assert rc[k] == rn[k], k


def test_static_peak_is_the_top_before_the_first_snap_back_dip():
    """static_peak: the largest row up to the first row below POPIN_FALL x the maximum so far (a
    crack that pops in and reloads to a higher top keeps the first top as the peak; the higher
    one is reported as peak_later_top); without such a dip it is find_peak's row; post_peak_drop
    is the largest fall after the peak."""
    from rvehom.averaging import find_peak
    from rvehom.static import POPIN_FALL, first_top, static_peak
    d = (1.0, 0.0, 0.0)

    def rows(vals):
        return [{"sig11": v, "sig22": 0.0, "sig12": 0.0, "eps11": 1e-6 * i, "eps22": 0.0, "eps12": 0.0, "t": float(i)}
                for i, v in enumerate(vals)]

    r = rows([0.0, 100.0, 131.0, 125.0, 42.0, 136.0, 175.0, 60.0])
    assert POPIN_FALL == 0.5
    peak, later = static_peak(r, d)
    assert peak["index"] == 2 and peak["sig11"] == 131.0
    assert later == {"measure": 175.0, "index": 6}
    assert peak["post_peak_drop"] == pytest.approx(1.0 - 42.0 / 131.0) and not peak["at_end"]   # the dip
    r = rows([0.0, 100.0, 131.0, 70.0, 136.0, 50.0])               # 70 > 0.5 x 131: no dip, 136 is the peak
    peak, later = static_peak(r, d)
    assert peak["index"] == 4 and later is None
    assert peak.pop("source") == "static path" and peak == find_peak(r, d)
    peak, later = static_peak(rows([0.0, 50.0, 100.0]), d)         # rising to the end
    assert peak["at_end"] and later is None
    # the first local maximum: the lower bound where the path reloaded past a pop-in
    assert first_top(rows([0.0, 100.0, 165.0, 137.0, 182.0, 80.0]), d) == {"measure": 165.0, "index": 2}
    assert first_top(rows([0.0, 50.0, 100.0, 40.0]), d) == {"measure": 100.0, "index": 2}
    assert first_top(rows([0.0, 50.0, 100.0]), d) is None


def _failure_s1(curve: dict) -> float:
    """The largest major principal macro stress (Pa) up to the first row where it falls below half
    of its maximum so far (the tension failure; at 315 deg the explicit loading stress has no peak,
    its compressive part carries on)."""
    s11, s22, s12 = (np.asarray(curve[k]) for k in ("sig11", "sig22", "sig12"))
    s1 = 0.5 * (s11 + s22) + np.sqrt((0.5 * (s11 - s22)) ** 2 + s12 ** 2)
    top = np.maximum.accumulate(s1)
    fell = np.flatnonzero((top > 0) & (s1 < 0.5 * top))
    return float(top[fell[0]] if fell.size else top[-1])


@pytest.mark.parametrize("mesh, theta, tol", [
    ("rectangular_95", 0.0, 0.02), ("rectangular_95", 45.0, 0.02), ("rectangular_95", 135.0, 0.02),
    ("rectangular_95", 315.0, 0.02),
    # a crack pops in at a tile corner (131.1 MPa) and the static path dips below half of it; at
    # 10 1/s the explicit pass survives that pop-in and fails at 135.3 MPa, at 1 1/s at 130.2 MPa
    # (the crack runs during the pop-in, and at 10 1/s the macro strain grows ~10 % meanwhile)
    ("diamond_95", 90.0, 0.04)])
def test_static_peak_equals_the_explicit_peak_at_10_per_s(tmp_path, mesh, theta, tol):
    """Inertia is negligible at 10 1/s on these 20 mm cells (explicit slope = implicit C11 to
    1e-4, test_explicit), so the static strength is the explicit one: the major principal macro
    stress at the tension failure (explicit: the first fall below half its maximum along the
    curve; static: at the result's peak, which the pop-in continuation may have set), within 2 %
    on the refined committed 95 % rectangular cell at the issue's four angles, within 4 % where a
    crack pops in first (diamond_95 at 90 deg, where 10 1/s is not quasi-static for the crack:
    docs/static.md "Pop-in"). Where the explicit loading stress peaks (all but 315 deg) the static
    peak is that peak too."""
    from mpi4py import MPI
    from rvehom.materials import MaterialSet
    from rvehom.source import MeshSource
    rve = MeshSource(file=str(MESHES / f"{mesh}.msh")).load(MPI.COMM_SELF)
    out = {}
    for kind in ("static", "explicit"):
        p = StrengthParams(theta_deg=theta, static=True, stop_drop=0.5) if kind == "static" else \
            StrengthParams(theta_deg=theta, rate=10.0, stop_drop=0.5)
        r = run_strength(rve, MaterialSet(), p, tmp_path / f"{kind}.csv", force=True).result
        curve = read_curve(tmp_path / f"{kind}.csv") if kind == "explicit" else \
            {k: [r["peak"][k]] for k in ("sig11", "sig22", "sig12")}
        out[kind] = (r, _failure_s1(curve))
    (rs, s1s), (re_, s1e) = out["static"], out["explicit"]
    assert rs["peak_found"] and s1s > 0
    assert s1s == pytest.approx(s1e, rel=tol)
    if theta != 315.0:
        assert re_["peak_found"]
        ps = (rs["peak"]["sig11"], rs["peak"]["sig22"])
        pe = (re_["peak"]["sig11"], re_["peak"]["sig22"])
        assert np.allclose(ps, pe, rtol=tol, atol=tol * max(map(abs, pe)))
    else:                                   # compression carries on in the explicit pass: no peak there
        assert not re_["peak_found"]


def test_progress_line_on_stderr(tmp_path, monkeypatch, capsys):
    """`rvehom strength --static` with RVEHOM_PROGRESS=1 redraws one progress line (load step,
    strain, loading stress against its maximum and the stop level, damaged cells, dissipation),
    ending on the last row; without it (or --quiet) none. The static path took `progress` and
    printed nothing before."""
    from rvehom.cli import main
    args = ["strength", "--mesh", str(MESHES / "laminate_90.msh"), "--theta", "90", "--static", "--no-refine",
            "--ceramic-G_f", "400", "--json", str(tmp_path / "p.json"), "--csv", str(tmp_path / "c.csv")]
    monkeypatch.setattr(S.StaticProgress, "MIN_INTERVAL", 0.0)          # every row redraws
    monkeypatch.setenv("RVEHOM_PROGRESS", "1")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.split("\r") if x.startswith("[static] step")]
    a = json.loads((tmp_path / "p.json").read_text())
    assert len(lines) >= 2 and "stop below 0.50" in lines[0]
    last = lines[-1].split("\n")[0]
    assert f"damaged {a['damaged_cells']} " in last and last.endswith(" s")
    monkeypatch.delenv("RVEHOM_PROGRESS")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args + ["--quiet"]) == 0
    assert "[static]" not in capsys.readouterr().err


def test_dropping_undamaged_cells_from_the_low_rank_set_keeps_the_solves_exact():
    """ElasticWoodbury.keep_only drops cells from the low-rank set (a Newton iterate damaged them,
    the committed state did not): the solves after it equal the solves before it and a direct
    solve, the remaining cells keep their order, and a dropped cell comes back when it damages."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from rvehom.static import RESIDUAL_STIFFNESS
    model, prob, d = _box_model_12()
    rng = np.random.default_rng(5)
    omega = np.zeros(model.n)
    cells = np.sort(rng.choice(model.n, int(0.04 * model.n), replace=False))
    omega[cells] = rng.uniform(0.2, 0.95, cells.size)
    eps = rng.normal(size=(model.n, 3)) * 1e-4 + 3e-4 * d
    D = secant_stiffness(model.law, eps, omega)
    _, u1 = model.unit_strain(D)
    w = model.wood
    assert np.array_equal(np.sort(w.cells), cells)
    healed = omega.copy()
    healed[cells[::2]] = 0.0
    D2 = secant_stiffness(model.law, eps, healed)
    _, ua = model.unit_strain(D2)                         # the set still holds every cell (W = 0 on half)
    keep = np.flatnonzero(healed)
    order = w.cells[np.isin(w.cells, keep)]
    assert w.keep_only(keep) == cells[::2].size and w.evicted == cells[::2].size
    assert np.array_equal(w.cells, order) and np.array_equal(w.slots(order), np.arange(order.size))
    assert w.Z.shape[1] == 3 * order.size and w.S.shape == (3 * order.size,) * 2 and w.Gd.shape[0] == 3 * order.size
    assert w.keep_only(keep) == 0
    _, ub = model.unit_strain(D2)
    assert np.max(np.abs(ub - ua)) <= 1e-12 * np.max(np.abs(ua))
    W = (D2 + RESIDUAL_STIFFNESS * model.C) * prob.area[:, None, None]
    Gf = prob.G[:, prob.free]
    K = (Gf.T @ sp.block_diag(list(W), format="csr") @ Gf).tocsc()
    ref = spla.spsolve(K, -(Gf.T @ (np.einsum("nij,j->ni", D2, d) * prob.area[:, None]).ravel()))
    assert np.max(np.abs(ub[prob.free] - ref)) < 1e-8 * np.max(np.abs(ref))
    _, uc = model.unit_strain(D)                          # the dropped cells damage again: back in the set
    assert w.cells.size == cells.size and model.cg_fallbacks == 0
    assert np.max(np.abs(uc - u1)) <= 1e-10 * np.max(np.abs(u1))
    assert 0 < w.capacity() and w.fits(w.capacity()) and not w.fits(w.capacity() + 1)
