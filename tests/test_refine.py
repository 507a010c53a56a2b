"""Crack-band-safe refinement (rvehom.refine): no snap-back cell, tags, periodicity, C*, MPI, peak."""

import json

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx_solver  # noqa: F401
import dolfinx

from rvehom import elastic, mesh, refine
from rvehom.errors import InputError
from rvehom.laws import band_width
from rvehom.materials import MaterialSet, ceramic, polymer
from rvehom.periodic import PeriodicMap

from conftest import MESHES
from mpi_refine import half_ceramic_box, law_snapbacks
from test_mesh import foreign_mesh

COARSE = MESHES / "rectangular_95.msh"
MATS = MaterialSet()


@pytest.fixture(scope="module")
def coarse():
    """The committed coarse 95 % rectangular cell (ceramic cells up to ~2 mm), one rank."""
    return mesh.load(COARSE, MPI.COMM_SELF)


@pytest.fixture(scope="module")
def refined(coarse):
    """The coarse cell refined for the default materials."""
    return refine.refine_for_crack_band(coarse, MATS)


def side_coordinates(rve):
    """Geometry nodes on each side line, found from coordinates (not tags): {side: (n, 2)} m."""
    x = rve.mesh.geometry.x[:, :2]
    x0, L = np.asarray(rve.x0), np.asarray(rve.lengths)
    tol = 1e-12 * L.max()
    on = {11: np.abs(x[:, 0] - x0[0]) < tol, 12: np.abs(x[:, 0] - x0[0] - L[0]) < tol,
          13: np.abs(x[:, 1] - x0[1]) < tol, 14: np.abs(x[:, 1] - x0[1] - L[1]) < tol}
    return {t: x[m] for t, m in on.items()}


def assert_exactly_periodic(rve):
    """Right/left and top/bottom node sets are equal under translation, to the last bit."""
    s = side_coordinates(rve)
    for slave, master, other in ((12, 11, 1), (14, 13, 0)):
        assert np.array_equal(np.sort(s[slave][:, other]), np.sort(s[master][:, other]))


def assert_side_tags(rve):
    """Every boundary facet carries the tag of the side it lies on; no other facet is tagged."""
    msh, ft = rve.mesh, rve.facet_tags
    msh.topology.create_connectivity(1, 2)
    ext = np.sort(dolfinx.mesh.exterior_facet_indices(msh.topology))
    assert np.array_equal(np.sort(ft.indices), ext)
    mid = dolfinx.mesh.compute_midpoints(msh, 1, ft.indices.astype(np.int32))
    x0, L = np.asarray(rve.x0), np.asarray(rve.lengths)
    want = {11: (0, x0[0]), 12: (0, x0[0] + L[0]), 13: (1, x0[1]), 14: (1, x0[1] + L[1])}
    for t, (ax, v) in want.items():
        sel = ft.values == t
        assert sel.any() and np.abs(mid[sel, ax] - v).max() < 1e-12 * L.max()


def tag_areas(rve) -> dict:
    """Area per phase tag (m^2) from the geometry."""
    d = mesh.distributed_summary(rve.mesh, rve.cell_tags, None, rve.mesh.comm)
    return d["area_per_tag"]


# ----------------------------------------------------------------------------------------
# the committed coarse mesh
# ----------------------------------------------------------------------------------------

def test_coarse_mesh_needs_refinement(coarse):
    """The committed coarse cell has snap-back ceramic cells (the issue this module solves)."""
    assert law_snapbacks(coarse, MATS) > 100


def test_refined_has_no_snapback_cell(refined):
    """After refinement the cell law (its own areas) lowers no cell's strength."""
    rve, rep = refined
    assert rep.rounds >= 2 and rep.refined
    assert law_snapbacks(rve, MATS) == 0 and rep.n_snapback_after == 0
    assert rep.band_width_max_after["ceramic"] < rep.h_limit["ceramic"] < rep.band_width_max_before["ceramic"]
    assert rep.h_limit["ceramic"] == pytest.approx(rep.h_max["ceramic"] / 1.05, rel=1e-14)
    assert rep.h_max["ceramic"] == pytest.approx(4.218e-4, rel=1e-3)       # 2 M G_f / f_t^2


def test_refined_keeps_phases_and_vf(coarse, refined):
    """Tags 1/2 on every cell, the area of each phase and the vf unchanged to 1e-12."""
    rve, rep = refined
    n = rve.mesh.topology.index_map(2).size_local
    assert np.array_equal(np.sort(rve.cell_tags.indices), np.arange(n))
    assert set(np.unique(rve.cell_tags.values)) == {1, 2}
    a0, a1 = tag_areas(coarse), tag_areas(rve)
    for t in (1, 2):
        assert a1[t] == pytest.approx(a0[t], rel=1e-12)
    assert abs(rve.report["vf"] - coarse.report["vf"]) < 1e-12
    assert abs(rep.vf_after - rep.vf_before) < 1e-12
    assert rep.cells_after["total"] == rve.mesh.topology.index_map(2).size_global > 4 * rep.cells_before["total"]
    assert rep.cells_after["ceramic"] + rep.cells_after["polymer"] == rep.cells_after["total"]


def test_refined_is_periodic_and_tagged(refined):
    """Side tags 11-14 intact, node sets exactly periodic, PeriodicMap pairs every image node."""
    rve, rep = refined
    assert_side_tags(rve)
    assert_exactly_periodic(rve)
    assert rep.mismatch_after == 0.0 and rve.report["periodic_mismatch"] == 0.0
    V = dolfinx.fem.functionspace(rve.mesh, ("Lagrange", 1, (2,)))
    pm = PeriodicMap(V, rve)
    s = side_coordinates(rve)
    assert pm.n_slaves_global == len(s[12]) + len(s[14]) - 1      # the top-right corner counted once
    assert pm.max_mismatch < 1e-15 * max(rve.lengths)


def test_refined_quality_and_report(coarse, refined):
    """Plaza keeps the angles bounded; the report is complete and JSON-ready."""
    rve, rep = refined
    assert rep.min_angle_after_deg >= 0.5 * rep.min_angle_before_deg
    assert rep.min_angle_before_deg == pytest.approx(coarse.report["min_angle_deg"], rel=1e-12)
    assert rve.report["min_angle_deg"] == pytest.approx(rep.min_angle_after_deg, rel=1e-12)
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["refined"] and d["rounds"] == len(d["marked_per_round"]) == rep.rounds
    assert d["cells_before"]["total"] == coarse.report["cells"]
    assert rve.report["refine"]["digest"] == rep.digest
    assert rve.path == coarse.path and rve.sha256 == coarse.sha256   # the source file


def test_refining_again_changes_nothing(refined):
    """A crack-band-safe mesh comes back as it is."""
    rve, _ = refined
    again, rep = refine.refine_for_crack_band(rve, MATS)
    assert again is rve and rep.rounds == 0 and not rep.refined
    assert rep.cells_after == rep.cells_before and rep.digest == refine.mesh_digest(rve.mesh, rve.cell_tags)


def test_elastic_C_moves_toward_the_fine_mesh(coarse, refined, tmp_path):
    """Refining changes C* by less than the coarse mesh's discretisation error, toward the fine value."""
    fine = mesh.from_config("rectangular", 0.95, MPI.COMM_SELF, cache=tmp_path, h_ceramic=2.8e-4)
    C = {k: elastic.homogenise(r, MATS).C for k, r in (("coarse", coarse), ("refined", refined[0]),
                                                         ("fine", fine))}
    for i, j in ((0, 0), (0, 1), (1, 1), (2, 2)):
        err_coarse = abs(C["coarse"][i, j] - C["fine"][i, j])
        assert abs(C["refined"][i, j] - C["fine"][i, j]) < err_coarse
        assert abs(C["refined"][i, j] - C["coarse"][i, j]) <= err_coarse
    assert abs(C["refined"][0, 0] - C["coarse"][0, 0]) < 1e-4 * C["coarse"][0, 0]


# ----------------------------------------------------------------------------------------
# periodic closure, other phases, other meshes
# ----------------------------------------------------------------------------------------

def test_closure_refines_the_image_side():
    """Refinement that reaches one side only is mirrored on the opposite side (images marked)."""
    box = half_ceramic_box(MPI.COMM_SELF)
    rve, rep = refine.refine_for_crack_band(box, MATS)
    assert all(n > 0 for n in rep.image_edges_per_round)       # the polymer side needed marks
    assert all(c >= 2 for c in rep.refines_per_round)
    assert rep.cells_after["polymer"] > rep.cells_before["polymer"]
    assert_exactly_periodic(rve)
    assert_side_tags(rve)
    s = side_coordinates(rve)
    assert len(s[11]) == len(s[12]) > 10 and rep.mismatch_after == 0.0
    assert law_snapbacks(rve, MATS) == 0


def test_offset_cell_mismatch_no_worse_than_source():
    """A cell away from the origin (x0 + a rounds): the mismatch stays the source's, no worse."""
    from rvehom.periodic import box_rve
    a, x0 = 0.0204, (0.013, -0.0071)
    box = box_rve(n=(12, 9), lengths=(a, 0.8 * a), x0=x0, comm=MPI.COMM_SELF,
                  ceramic=lambda m: m[0] > x0[0] + 0.5 * a)
    before = refine.verify(box)["mismatch"]
    rve, rep = refine.refine_for_crack_band(box, MATS)
    assert 0.0 < before < 1e-16 and rep.mismatch_after <= before
    assert sum(rep.image_edges_per_round) > 0 and law_snapbacks(rve, MATS) == 0
    assert_side_tags(rve)


def test_foreign_mesh_any_brittle_phase(tmp_path):
    """An independent gmsh mesh with the brittle phase on tag 2 (touching every side)."""
    a, b = 0.0204, 0.0163
    path = tmp_path / "foreign.msh"
    foreign_mesh(path, a=a, b=b, inner=(0.3 * a, 0.2 * b, 0.4 * a, 0.3 * b), h=0.0025)
    src = mesh.load(path, MPI.COMM_SELF)
    mats = {1: polymer(), 2: ceramic()}
    rve, rep = refine.refine_for_crack_band(src, mats)
    assert rep.rounds >= 2 and law_snapbacks(rve, mats) == 0
    assert set(rep.h_max) == {"polymer"}            # keys name the tags: tag 2 is brittle here
    assert rep.cells_after["polymer"] > 4 * rep.cells_before["polymer"]
    for t in (1, 2):
        assert tag_areas(rve)[t] == pytest.approx(tag_areas(src)[t], rel=1e-12)
    assert_exactly_periodic(rve)
    assert_side_tags(rve)


def test_brittle_polymer_is_refined_too(coarse):
    """A polymer given an f_t with a small snap-back size is refined as well."""
    mats = MaterialSet(polymer=polymer(f_t=3.5e8))
    rve, rep = refine.refine_for_crack_band(coarse, mats)
    assert set(rep.h_max) == {"ceramic", "polymer"}
    assert rep.band_width_max_before["polymer"] > rep.h_limit["polymer"] > rep.band_width_max_after["polymer"]
    assert rep.cells_after["polymer"] > rep.cells_before["polymer"]
    assert law_snapbacks(rve, mats) == 0


def test_compressive_snapback_size_governs(coarse):
    """With a Mohr-Coulomb f_c whose crushing band limit is the smaller one, that limit is used."""
    mats = MaterialSet(ceramic=ceramic(f_c=2.5e9, G_c_given=2500.0))
    rve, rep = refine.refine_for_crack_band(coarse, mats)
    tension = MaterialSet().ceramic
    lam, mu = tension.lame
    h_t = 2 * (lam + 2 * mu) * tension.G_f / tension.f_t ** 2
    assert rep.h_max["ceramic"] < h_t
    assert law_snapbacks(rve, mats) == 0


# ----------------------------------------------------------------------------------------
# inputs and limits
# ----------------------------------------------------------------------------------------

def test_too_few_rounds_is_an_input_error(coarse):
    """A refinement that needs more rounds than allowed stops with the count and the widths."""
    with pytest.raises(InputError, match=r"max_rounds = 1 .*still at or above the snap-back limit"):
        refine.refine_for_crack_band(coarse, MATS, max_rounds=1)


@pytest.mark.parametrize("kw, name", [({"snap_margin": 0.0}, "snap_margin"),
                                      ({"max_rounds": -1}, "max_rounds"),
                                      ({"max_rounds": 2.5}, "max_rounds"),
                                      ({"law_h": 3.0}, "law_h"),
                                      ({"materials": [ceramic()]}, "materials")])
def test_bad_inputs(coarse, kw, name):
    """Bad inputs stop with an InputError naming them."""
    args = {"materials": MATS, **kw}
    with pytest.raises(InputError, match=rf"^{name} = "):
        refine.refine_for_crack_band(coarse, **args)


def test_law_h_is_used(coarse):
    """A wider band-width function needs more cells."""
    _, rep1 = refine.refine_for_crack_band(coarse, MATS)
    _, rep2 = refine.refine_for_crack_band(coarse, MATS, law_h=lambda area: 2.0 * np.sqrt(2.0 * area))
    assert rep2.cells_after["ceramic"] > rep1.cells_after["ceramic"]
    assert rep2.rounds == rep1.rounds + 1


def test_digest_sees_tags_and_coordinates(refined):
    """The digest changes with one tag or one coordinate bit."""
    rve, rep = refined
    ct = rve.cell_tags
    vals = ct.values.copy()
    vals[0] = 3 - vals[0]
    other = dolfinx.mesh.meshtags(rve.mesh, 2, ct.indices, vals)
    assert refine.mesh_digest(rve.mesh, other) != rep.digest
    x = rve.mesh.geometry.x
    keep = x[5, 0]
    x[5, 0] = np.nextafter(keep, 1.0)
    try:
        assert refine.mesh_digest(rve.mesh, ct) != rep.digest
    finally:
        x[5, 0] = keep
    assert refine.mesh_digest(rve.mesh, ct) == rep.digest


# ----------------------------------------------------------------------------------------
# MPI
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("source", [[str(COARSE)], ["--box"]], ids=["rectangular_95", "half_box"])
def test_one_and_two_ranks_equal(tmp_path, mpi, source):
    """The same refined cells (digest), counts, vf and C* on 1 and 2 ranks; no ghost cells."""
    out = {}
    for n in (1, 2):
        f = tmp_path / f"r{n}.json"
        mpi(n, ["tests/mpi_refine.py", *source, str(f)])
        out[n] = json.loads(f.read_text())
    one, two = out[1], out[2]
    assert two["ranks"] == 2 and min(two["report"]["cells_per_rank_after"]) > 0
    assert one["report"]["digest"] == two["report"]["digest"]
    for key in ("cells_after", "cells_before", "rounds", "marked_per_round", "image_edges_per_round"):
        assert one["report"][key] == two["report"][key]
    assert one["cells_per_tag"] == two["cells_per_tag"] and one["facets_per_tag"] == two["facets_per_tag"]
    assert two["report"]["vf_after"] == pytest.approx(one["report"]["vf_after"], abs=1e-12)
    assert one["n_snapback"] == two["n_snapback"] == 0
    assert one["report"]["mismatch_after"] == two["report"]["mismatch_after"] == 0.0
    assert two["ghost_cells"] == 0
    np.testing.assert_allclose(two["C"], one["C"], rtol=1e-10, atol=1e-10 * np.abs(one["C"]).max())


# ----------------------------------------------------------------------------------------
# the strength: refined coarse mesh vs a mesh generated fine
# ----------------------------------------------------------------------------------------

def peak_sig11(rve, tmp_path, name) -> tuple[float, dict]:
    """Peak sig11 (Pa) of an explicit pass at theta 0, 100 1/s (stopped at half the peak)."""
    from rvehom.strength import StrengthParams, run_strength
    params = StrengthParams(theta_deg=0.0, rate=100.0, strain_end=2e-3, stop_drop=0.5, refine=False)
    sr = run_strength(rve, MATS, params, tmp_path / f"{name}.csv")
    return sr.result["peak"]["sig11"], sr.result


@pytest.mark.slow
def test_refined_peak_equals_fine_mesh_peak(coarse, refined, tmp_path):
    """100 1/s, theta 0: the refined coarse cell peaks within 3 % of a cell generated fine;
    the coarse cell as it is peaks far lower (its strength follows the mesh)."""
    fine = mesh.from_config("rectangular", 0.95, MPI.COMM_SELF, cache=tmp_path, h_ceramic=2.8e-4)
    p_fine, r_fine = peak_sig11(fine, tmp_path, "fine")
    p_ref, r_ref = peak_sig11(refined[0], tmp_path, "refined")
    p_coarse, r_coarse = peak_sig11(coarse, tmp_path, "coarse")
    assert r_fine["model"]["damage"]["n_snapback"] == r_ref["model"]["damage"]["n_snapback"] == 0
    assert r_coarse["model"]["damage"]["n_snapback"] > 0
    assert not r_ref["peak_at_end"] and not r_fine["peak_at_end"]
    assert abs(p_ref - p_fine) < 0.03 * p_fine
    assert p_coarse < 0.8 * p_fine
    # rvehom.strength refines by default: the coarse cell given as it is peaks like the fine one
    from rvehom.strength import StrengthParams, run_strength
    auto = run_strength(coarse, MATS, StrengthParams(theta_deg=0.0, rate=100.0, strain_end=2e-3, stop_drop=0.5),
                        tmp_path / "auto.csv").result
    assert auto["refinement"]["rounds"] > 0 and auto["model"]["damage"]["n_snapback"] == 0
    assert abs(auto["peak"]["sig11"] - p_fine) < 0.03 * p_fine


def test_band_limit_refines_below_the_snapback_size(coarse, refined):
    """band_limit (--refine-h) splits every brittle cell at or above it: after the call no
    ceramic band is that wide, the phases keep their areas, the cell stays periodic, and the
    report records the limit; a bad limit is an InputError naming --refine-h."""
    lim = 0.5 * refined[1].band_width_max_after["ceramic"]
    out, rep = refine.refine_for_crack_band(coarse, MATS, band_limit=lim)
    assert rep.band_width_max_after["ceramic"] < lim <= rep.h_limit["ceramic"] * (1 + 1e-12)
    assert rep.cells_after["ceramic"] > refined[1].cells_after["ceramic"]
    assert rep.vf_after == pytest.approx(rep.vf_before, rel=1e-12)
    assert rep.mismatch_after == 0.0
    assert_exactly_periodic(out)
    with pytest.raises(InputError, match=r"^--refine-h = "):
        refine.refine_for_crack_band(coarse, MATS, band_limit=-1e-4)


def _widest_polymer_band(rve, phase: int = 2) -> float:
    msh = rve.mesh
    n = msh.topology.index_map(2).size_local
    tag = np.zeros(n + msh.topology.index_map(2).num_ghosts, np.int32)
    tag[rve.cell_tags.indices] = rve.cell_tags.values
    x = msh.geometry.x[:, :2][msh.geometry.dofmaps[0][:n]]
    a, b = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    area = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    return float(band_width(area[tag[:n] == phase]).max())


def test_band_limit_refines_the_polymer_too_and_auto_is_a_share_of_the_snapback_size(coarse):
    """band_limit splits the cells of every phase (the polymer's elements at a tile corner set
    the corner stress: refining the ceramic alone lowered the 95 % cell's peak by 10 %);
    "auto" is AUTO_BAND_FRACTION_LOCAL x the smallest snap-back size on this graded mesh (local
    rounds), recorded as such; a bad key or
    length is an InputError naming the input and the allowed values."""
    hp = _widest_polymer_band(coarse)
    out, rep = refine.refine_for_crack_band(coarse, MATS, band_limit=0.6 * hp)
    assert _widest_polymer_band(out) < 0.6 * hp
    assert rep.cells_after["polymer"] > rep.cells_before["polymer"]
    assert rep.band_limit == 0.6 * hp and rep.band_limit_rule == "given"
    auto, ra = refine.refine_for_crack_band(coarse, MATS, band_limit="auto")
    h_max = min(ra.h_max.values())
    assert ra.band_limit == pytest.approx(refine.AUTO_BAND_FRACTION_LOCAL * h_max, rel=1e-12)   # local rounds
    assert ra.band_limit_rule == "auto"
    assert ra.band_spread > refine.UNIFORM_MAX_SPREAD and ra.mode == "local"     # a graded mesh: local rounds
    assert ra.band_width_max_after["ceramic"] < ra.band_limit and _widest_polymer_band(auto) < ra.band_limit
    assert ra.mismatch_after == 0.0
    assert_exactly_periodic(auto)
    for bad in ("fine", -1.0, 2.0):
        with pytest.raises(InputError, match=r'^--refine-h = .*"auto"' if isinstance(bad, str) else r"^--refine-h = "):
            refine.refine_for_crack_band(coarse, MATS, band_limit=bad)
    _, r0 = refine.refine_for_crack_band(coarse, MATS)
    assert r0.band_limit is None and r0.band_limit_rule is None


def test_uniform_mode_splits_every_cell_in_each_round_and_auto_is_uniform(coarse):
    """mode "uniform": every round splits every cell of both phases into four (the same pattern
    everywhere: no transition between split and unsplit cells near the target), until no
    band is at or above the limit; the cell stays exactly periodic with its tags and phase areas;
    band_limit "auto" picks it on a quasi-uniform mesh (the graded committed cell stays local), a
    given length stays local; a bad mode is refused."""
    lim = 0.9 * _widest_polymer_band(coarse, phase=1)    # the snap-back size then needs 3 rounds
    out, rep = refine.refine_for_crack_band(coarse, MATS, band_limit=lim, mode="uniform")
    n0 = rep.cells_before["total"]
    assert rep.mode == "uniform" and rep.rounds == 3
    assert rep.cells_after["total"] == n0 * 4 ** rep.rounds
    for ph in ("ceramic", "polymer"):
        assert rep.cells_after[ph] == rep.cells_before[ph] * 4 ** rep.rounds
    assert _widest_polymer_band(out) < lim and rep.band_width_max_after["ceramic"] < lim
    assert rep.vf_after == pytest.approx(rep.vf_before, rel=1e-12)
    assert rep.min_angle_after_deg >= 0.9 * rep.min_angle_before_deg      # Plaza: angles stay bounded
    assert rep.mismatch_after == 0.0
    assert_exactly_periodic(out)
    assert_side_tags(out)
    _, local = refine.refine_for_crack_band(coarse, MATS, band_limit=lim)
    assert local.mode == "local" and local.cells_after["total"] < rep.cells_after["total"]
    box = half_ceramic_box(MPI.COMM_SELF)
    hb = refine.refine_for_crack_band(box, MATS)[1]
    h_auto = refine.AUTO_BAND_FRACTION * min(hb.h_max.values())
    assert hb.band_width_max_before["ceramic"] >= h_auto     # the box needs the auto target
    _, ra = refine.refine_for_crack_band(box, MATS, band_limit="auto")
    assert ra.band_spread <= refine.UNIFORM_MAX_SPREAD        # a quasi-uniform mesh: uniform rounds
    assert ra.band_limit == pytest.approx(h_auto, rel=1e-12)
    assert ra.mode == "uniform" and ra.cells_after["total"] == ra.cells_before["total"] * 4 ** ra.rounds
    _, rl = refine.refine_for_crack_band(box, MATS, band_limit="auto", mode="local")
    assert rl.mode == "local" and rl.band_limit == pytest.approx(h_auto / 2, rel=1e-12)   # local: 1/6
    assert rl.band_width_max_after["ceramic"] < rl.band_limit < ra.band_width_max_after["ceramic"]
    with pytest.raises(InputError, match=r"^refinement mode = 'even' is not allowed: expected auto or local or uniform"):
        refine.refine_for_crack_band(coarse, MATS, mode="even")
