"""Pop-in continuations of the static path (rvehom.popin, rvehom.static.PopinWatch)."""

import json
import warnings

import numpy as np
import pytest
from mpi4py import MPI

from conftest import MESHES
from rvehom import fused, popin
from rvehom import static as S
from rvehom.averaging import loading_measure, read_curve
from rvehom.errors import InputError
from rvehom.materials import MaterialSet
from rvehom.periodic import box_rve
from rvehom.strength import StrengthParams, run_strength

L = 0.0204


def _model(rve, theta: float, kernel: str):
    """A StaticModel of rve (no refinement) and its continuation."""
    mats = MaterialSet().by_tag()
    g, info = S._gather_cells(rve, mats, "periodic")
    prob = S._canonical(*g, info[0], info[1], "periodic")
    d = StrengthParams(theta_deg=theta, static=True).strain_path(2).direction
    model = S.StaticModel(prob, mats, d, "linear", 0.05, kernel=kernel)
    return model, model.popin_dynamics()


def _two_phase(n=16):
    return box_rve((n, n), lengths=(L, L), comm=MPI.COMM_SELF,
                   ceramic=lambda m: (np.abs(m[0] - L / 2) < 0.4 * L) & (np.abs(m[1] - L / 2) < 0.4 * L))


@pytest.mark.parametrize("theta", [0.0, 45.0])
def test_continuation_from_an_elastic_state_follows_the_elastic_line(theta, monkeypatch):
    """From the static elastic state at a small macro strain, moving at the rate of the static
    path, the continuation at 10 1/s (mass, critical step, kernel, macro strain) stays on the
    implicit elastic line (lambda(t) u1 is an exact solution of the undamped dynamics): its
    loading stress equals C* (lambda d) . d to 1e-7 at the end and at every step, no cell's
    history grows, and it arrests once past lam_cross and MIN_TIME."""
    monkeypatch.setattr(popin, "MIN_TIME", 0.5)
    model, hold = _model(_two_phase(), theta, "numpy")
    assert hold is not None and hold.dt < 2.0 / np.sqrt(hold.lambda_max / 1.05)
    model.elastic_factor()
    sh, p = model.shared, model.prob
    lam0 = 1e-5
    u = np.zeros(p.n_red)
    u[p.free] = (1.0 + S.RESIDUAL_STIFFNESS) * lam0 * (sh.Y3 @ model.d)
    C = model.elastic_C()
    nd = np.linalg.norm(model.d[:2])
    s0 = float(C @ model.d @ model.d) * lam0 / nd
    out = hold.check(lam0, u, model.state, s0, 0.5, 1.02 * lam0)
    assert out["outcome"] == "arrests" and out["cells_grown"] == 0
    assert out["time_units"] >= 0.5 and out["strain_reached"] >= 1.02 * lam0
    s_end = float(C @ model.d @ model.d) * out["strain_reached"] / nd
    assert out["stress_last_Pa"] == pytest.approx(s_end, rel=1e-7)
    assert out["stress_min_Pa"] == pytest.approx(s0, rel=1e-7)


def test_compiled_continuation_equals_the_numpy_one_bit_for_bit(tmp_path):
    """hold_steps (compiled, the default where numba runs) and its numpy form (the same operations
    in the same order, CellLaw.update for the law) give the same continuation bit for bit from a
    damaged state, through the crack's run (two phases, linear softening)."""
    if not fused.available():
        pytest.skip("numba unavailable: no compiled kernel here")
    rve = _two_phase(12)
    out = {}
    for kernel in ("numpy", "compiled"):
        S._SHARED.clear()
        p = StrengthParams(theta_deg=45.0, static=True, refine=False, stop_drop=0.5, popin="always")
        from dataclasses import replace
        p = replace(p, explicit=replace(p.explicit, kernel=kernel))
        out[kernel] = S.run_static(rve, MaterialSet(), p, tmp_path / f"{kernel}.csv").result
    a, b = out["numpy"]["popin"], out["compiled"]["popin"]
    assert a["checks"] and a["checks"][0]["outcome"] == "runs" and a["checks"][0]["cells_grown"] > 3
    for ca, cb in zip(a["checks"], b["checks"]):
        assert {k: v for k, v in ca.items() if k != "wall_s"} == {k: v for k, v in cb.items() if k != "wall_s"}
    assert out["numpy"]["peak"] == out["compiled"]["peak"]


def test_popin_mode_refused_with_its_name():
    with pytest.raises(InputError, match="--popin"):
        StrengthParams(static=True, popin="sometimes")
    with pytest.raises(InputError, match=r"--popin = 'off' is not allowed: expected the default with an explicit run"):
        StrengthParams(rate=10.0, popin="off")


def test_static_peak_with_continuations():
    """static_peak with a continuation block: the largest row up to the pop-in whose crack runs,
    or that continuation's top where it is higher; every row when none ran; the POPIN_FALL rule
    only without continuations."""
    d = (1.0, 0.0, 0.0)
    rows = [{"sig11": v, "sig22": 0.0, "sig12": 0.0, "eps11": 1e-6 * i, "eps22": 0.0, "eps12": 0.0, "t": float(i)}
            for i, v in enumerate([0.0, 100.0, 131.0, 42.0, 136.0, 175.0, 60.0])]
    top = {"sig11": 135.0, "sig22": 1.0, "sig12": 0.0, "eps11": 3e-6, "eps22": 0.0, "eps12": 0.0, "measure": 135.0}
    ran = {"checked": True, "limit": 2, "checks": [{"outcome": "runs", "top": top}]}
    peak, later = S.static_peak(rows, d, ran)
    assert peak["sig11"] == 135.0 and peak["sig22"] == 1.0 and peak["index"] == 2 and peak["t"] == 2.0
    assert peak["source"].startswith("explicit continuation") and later == {"measure": 175.0, "index": 5}
    low = {"checked": True, "limit": 2, "checks": [{"outcome": "runs", "top": dict(top, measure=120.0)}]}
    peak, _ = S.static_peak(rows, d, low)
    assert peak["sig11"] == 131.0 and peak["source"] == "static path"
    peak, later = S.static_peak(rows, d, {"checked": True, "mode": "always", "limit": None, "checks": []})
    assert peak["sig11"] == 175.0 and later is None          # every pop-in decided: none ran through
    peak, _ = S.static_peak(rows, d, {"checked": True, "mode": "stretch", "limit": None, "checks": []})
    assert peak["sig11"] == 131.0                     # "stretch" without a run: the POPIN_FALL rule
    peak, _ = S.static_peak(rows, d, {"checked": False})
    assert peak["sig11"] == 131.0                     # the dip to 42 < 0.5 x 131


def test_continuation_decides_a_pop_in_with_either_stop_drop(tmp_path, capsys):
    """diamond_95 at 90 deg: a crack pops in at a tile corner (131.1 MPa), the static path dips to a
    third and reloads to higher tops; the explicit pass at 10 1/s survives that pop-in and fails at
    135.3 MPa (at 1 1/s at 130.2: the crack runs at the first pop-in). With `--popin always` and a
    stop drop of 0.8 the static path reloads above 131.1 and the continuation (10 1/s) from the
    pop-in runs then; with 0.5 the path ends in the dip and the continuation runs at the end: the
    same peak (the continuation's top) both ways, within 1 % of the 10 1/s explicit peak; the later
    top is reported, with one CLI line. The default ("stretch": no damaged stretch before this
    pop-in, so no continuation) and `--popin off` keep the top before the dip, 131.1 MPa."""
    from rvehom.cli import main
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        args = ["strength", "--mesh", str(MESHES / "diamond_95.msh"), "--theta", "90", "--static", "--popin",
                "always"]
        assert main([*args, "--stop-drop", "0.8", "--json", str(tmp_path / "a.json"),
                     "--csv", str(tmp_path / "a.csv")]) == 0
        err = capsys.readouterr().err
        assert main([*args, "--stop-drop", "0.5", "--json", str(tmp_path / "b.json"),
                     "--csv", str(tmp_path / "b.csv"), "--quiet"]) == 0
        assert main([*args[:-2], "--stop-drop", "0.5", "--popin", "off", "--json", str(tmp_path / "c.json"),
                     "--csv", str(tmp_path / "c.csv"), "--quiet"]) == 0
        assert main([*args[:-2], "--json", str(tmp_path / "d.json"), "--csv", str(tmp_path / "d.csv"), "--quiet"]) == 0
    a, b, c, dd = (json.loads((tmp_path / f"{k}.json").read_text()) for k in "abcd")
    assert dd["peak"] == c["peak"] and dd["popin"]["mode"] == "stretch" and not dd["popin"]["checks"]
    assert a["peak"] == b["peak"] and a["peak_found"] and a["steps"] > b["steps"]
    assert a["peak_source"].startswith("explicit continuation") and a["popin"]["limit"] == b["popin"]["limit"]
    assert a["peak"]["sig22"] == pytest.approx(135.3e6, rel=0.01)
    assert c["peak"]["sig22"] == pytest.approx(131.1e6, rel=0.002) and c["peak_source"] == "static path"
    later = a["peak_later_top"]
    assert later is not None and later["measure_Pa"] > 1.1 * a["peak"]["sig22"]
    curve = read_curve(tmp_path / "a.csv")
    assert curve["sig22"][later["row"]] == pytest.approx(later["measure_Pa"], rel=1e-12)
    assert "the path reloaded to" in err and "the explicit continuation found the crack to run" in err
    assert "the peak is the top of the explicit continuation" in err
    assert b["peak_later_top"] is None and a["peak_first_top"] is None


def test_continuation_where_the_static_path_reloads_gives_the_explicit_peak(tmp_path):
    """rectangular_99 at 45 deg: cracks pop in (214 MPa) and the static path reloads (dips to 91 %)
    to 235.5 MPa; the continuation from the first pop-in ("reload" mode: run when the path rises
    above 214 MPa) gives the peak of the explicit pass at 10 1/s within 1.5 %."""
    from rvehom.source import MeshSource
    rve = MeshSource(file=str(MESHES / "rectangular_99.msh")).load(MPI.COMM_SELF)
    rs = run_strength(rve, MaterialSet(), StrengthParams(theta_deg=45.0, static=True, popin="reload"),
                      tmp_path / "s.csv", force=True).result
    re_ = run_strength(rve, MaterialSet(), StrengthParams(theta_deg=45.0, rate=10.0, stop_drop=0.5),
                       tmp_path / "e.csv", force=True).result
    d = rs["direction"]
    chk = rs["popin"]["checks"]
    assert len(chk) == 1 and chk[0]["outcome"] == "runs" and rs["popin"]["limit"] == chk[0]["row"]
    ps, pe = (float(loading_measure([r["peak"]], d)[0]) for r in (rs, re_))
    assert ps == pytest.approx(pe, rel=0.015)
    curve = read_curve(tmp_path / "s.csv")
    s = loading_measure([dict(zip(curve, v)) for v in zip(*curve.values())], d)
    assert s[chk[0]["row"]] < 0.93 * pe and s.max() > s[chk[0]["row"]]     # the static path's first top


def test_continuation_over_a_damaged_pre_peak_stretch_gives_the_explicit_peak(tmp_path):
    """diamond_99 at 90 deg: damage spreads over the pre-peak path (22 cells), and the static
    path's finite steps put its peak 2.1 % above the explicit pass at 10 1/s (172.07 MPa,
    `python bench/static_strength.py explicit-check`: rate-converged there); the continuation at
    the end starts from the first damaged row at 0.9 x the maximum or above (not the pop-in) and
    gives the explicit peak within 1 %; from the pop-in alone ("reload": no continuation here,
    the path does not reload) the peak stays 2 % high."""
    from rvehom.source import MeshSource
    rve = MeshSource(file=str(MESHES / "diamond_99.msh")).load(MPI.COMM_SELF)
    out = {}
    for mode in ("always", "reload"):
        r = run_strength(rve, MaterialSet(), StrengthParams(theta_deg=90.0, static=True, popin=mode),
                         tmp_path / f"{mode}.csv", force=True).result
        out[mode] = (r, float(loading_measure([r["peak"]], r["direction"])[0]))
    (ra, pa), (rr, pr) = out["always"], out["reload"]
    chk = ra["popin"]["checks"][-1]
    assert chk["outcome"] == "runs" and chk["start_row"] < chk["row"] and ra["peak_index"] == chk["start_row"]
    curve = read_curve(tmp_path / "always.csv")
    s = loading_measure([dict(zip(curve, v)) for v in zip(*curve.values())], ra["direction"])
    k = chk["start_row"]
    assert curve["damaged_cells"][k] > 0 and s[k] >= 0.9 * s[:chk["row"] + 1].max()
    assert curve["damaged_cells"][k - 1] == 0 or s[k - 1] < 0.9 * s[:chk["row"] + 1].max()
    assert pa == pytest.approx(172.07e6, rel=0.01)
    assert pr > 1.015 * 172.07e6 and not rr["popin"]["checks"]


def test_simplified_cell_has_no_continuation_and_says_why(tmp_path):
    """bc 'simplified' (restrained sides: nodes with a fixed dof): the continuation does not run,
    the result says why, and the peak is the POPIN_FALL rule's."""
    from dataclasses import replace
    rve = _two_phase(10)
    p = StrengthParams(theta_deg=0.0, static=True, refine=False)
    p = replace(p, explicit=replace(p.explicit, bc="simplified"))
    S._SHARED.clear()
    r = S.run_static(rve, MaterialSet(), p, tmp_path / "c.csv").result
    assert r["popin"]["checked"] is False and "simplified" in r["popin"]["reason"] and not r["popin"]["checks"]
    assert r["peak_source"] == "static path" and r["peak_found"]
    curve = read_curve(tmp_path / "c.csv")
    rows = [dict(zip(curve, v)) for v in zip(*curve.values())]
    assert r["peak_index"] == S.static_peak(rows, r["direction"])[0]["index"]


def test_where_a_crack_pops_in_the_static_peak_is_the_slow_explicit_one(tmp_path):
    """diamond_95 at 90 deg: a crack pops in at a tile corner. The explicit pass is not rate-converged
    at 10 1/s there (the macro strain grows ~10 % while the popped-in crack runs): 1 1/s gives a
    peak at least 3 % below 10 1/s. The default static path (no continuation at a pop-in alone)
    is within 1.5 % of the 1 1/s explicit peak (docs/static.md "Pop-in")."""
    from rvehom.source import MeshSource
    rve = MeshSource(file=str(MESHES / "diamond_95.msh")).load(MPI.COMM_SELF)
    peaks = {}
    for kind, p in (("static", StrengthParams(theta_deg=90.0, static=True)),
                    ("1", StrengthParams(theta_deg=90.0, rate=1.0, stop_drop=0.5)),
                    ("10", StrengthParams(theta_deg=90.0, rate=10.0, stop_drop=0.5))):
        r = run_strength(rve, MaterialSet(), p, tmp_path / f"{kind}.csv", force=True).result
        assert r["peak_found"]
        peaks[kind] = float(loading_measure([r["peak"]], r["direction"])[0])
    assert peaks["1"] < 0.97 * peaks["10"]
    assert peaks["static"] == pytest.approx(peaks["1"], rel=0.015)
