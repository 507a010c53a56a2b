"""The homogenised law as a defensible result: 95 % intervals (coverage), refusal rules, the
static DIF reference, validity flags, card elastic constants from the implicit C*, `rvehom fit`
on a synthetic sweep folder with static cases."""

import json
import math
import warnings

import numpy as np
import pytest
from test_fit import ANGLES, C_TRUE, PHI_TRUE, ST_TRUE, synthetic_points

from rvehom import fit

C_IMPL = np.array([[300e9, 60e9, 0.0], [60e9, 300e9, 0.0], [0.0, 0.0, 120e9]])


# ---------------------------------------------------------------------------------------
# intervals

@pytest.mark.parametrize("mode", ["ignore", 0.2])
def test_intervals_cover_true_parameters(mode):
    """100 seeded repetitions of the paper's 19 directions with 2 % scatter of each strength along
    its loading ray: every 95 % interval holds the true value in >= 90 of them."""
    pts0 = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=ANGLES, out_of_plane=mode)
    hits = {"c": 0, "phi_deg": 0, "sigma_t": 0}
    widths = []
    for seed in range(100):
        rng = np.random.default_rng(seed)
        noisy = pts0 * (1 + 0.02 * rng.standard_normal((len(pts0), 1)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fit.FitWarning)
            r = fit.fit_modified_mc(noisy, out_of_plane=mode)
        for k, truth in (("c", C_TRUE), ("phi_deg", PHI_TRUE), ("sigma_t", ST_TRUE)):
            lo, hi = r.intervals[k]["ci95"]
            assert lo < r.intervals[k]["value"] < hi
            hits[k] += lo <= truth <= hi
        widths.append(r.intervals["sigma_t"]["ci95"][1] - r.intervals["sigma_t"]["ci95"][0])
    assert min(hits.values()) >= 90, hits
    assert max(hits.values()) <= 100
    # not vacuous: the sigma_t interval is a few per cent wide, not the whole axis
    assert np.median(widths) < 0.05 * ST_TRUE


def test_intervals_shrink_with_less_noise():
    pts0 = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=np.arange(0, 360, 7.5), out_of_plane="ignore")
    w = []
    for lvl in (0.04, 0.01):
        noisy = pts0 * (1 + lvl * np.random.default_rng(1).standard_normal((len(pts0), 1)))
        r = fit.fit_modified_mc(noisy, warn=False)
        w.append(np.diff(r.intervals["phi_deg"]["ci95"])[0])
    assert w[1] < 0.5 * w[0]


def test_mc_refused_from_two_points():
    # two mixed points on the MC line and three tension points on the cut-off
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=(0, 45, 90, 170, 190))
    r = fit.fit_modified_mc(pts, warn=False)
    assert r.c is None and r.phi_deg is None
    assert r.refused is not None and "need >= 3" in r.refused
    assert r.sigma_t == pytest.approx(ST_TRUE, rel=1e-9)
    assert "c" not in r.intervals and r.intervals["sigma_t"]["ci95"] is not None
    # a third point on the line: fitted
    r3 = fit.fit_modified_mc(synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=(0, 45, 90, 170, 180, 190)),
                             warn=False)
    assert r3.refused is None and r3.c == pytest.approx(C_TRUE, rel=1e-6)


def test_mc_refused_from_a_narrow_angle_span():
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=(0, 45, 90, 170, 171, 172))
    s1, s3 = fit.major_minor(pts)
    span = math.degrees(np.ptp(np.arctan2(s3[s3 < 0], s1[s3 < 0])))
    assert span < fit.MIN_MC_SPAN_DEG
    r = fit.fit_modified_mc(pts, warn=False)
    assert r.c is None and "spanning" in r.refused


# ---------------------------------------------------------------------------------------
# synthetic cases: (result, curve) pairs

def _curve(point, n=41, C=C_IMPL, stiff=1.0, drop=0.95):
    """A curve through a stress point: elastic (stiffness C x stiff) to the peak at row n//2,
    then the stress falls by `drop` while the strain keeps growing."""
    S = np.linalg.inv(np.asarray(C)[:2, :2] * stiff)
    t = np.linspace(0.0, 1.0, n)
    sp = np.array([point[0], point[1]])
    k = n // 2
    amp = np.where(np.arange(n) <= k, t / t[k], 1.0 - drop * (t - t[k]) / (1.0 - t[k]))
    sig = np.outer(amp, sp)
    eps = np.outer(t / t[k], S @ sp)
    z = np.zeros(n)
    return {"t": t * 1e-3, "eps11": eps[:, 0], "eps22": eps[:, 1], "eps12": z, "sig11": sig[:, 0],
            "sig22": sig[:, 1], "sig12": z, "kinetic": z, "elastic": z, "dissipated": amp * 0 + 1.0 * t,
            "damping": z, "external": z, "damaged_cells": (np.arange(n) > k).astype(float)}


def _result(case, rate, point, valid=True, peak_found=True, crack_length=None):
    d = np.array([point[0], point[1], 0.0]) / np.hypot(*point)
    res = {"case": case, "status": "ok", "rate": rate, "method": "static" if rate == "static" else "explicit",
           "theta_deg": math.degrees(math.atan2(point[1], point[0])), "direction": d.tolist(),
           "mesh_label": "syn", "cell_lengths": [0.0204, 0.0204], "dissipated_end": 1.5, "peak_found": peak_found,
           "elastic": {"C_Pa": C_IMPL.tolist(), "E_star_Pa": None, "nu_star": None}}
    if rate != "static":
        res["rve_validity"] = {"verdict": "valid" if valid else "not valid", "ratio": 20.0 if valid else 1.5}
    if crack_length is not None:
        res["crack_length"] = crack_length
    return res


def inertial_factor(rate, rate_c=300.0):
    """Synthetic strength increase: 1 + (rate / rate_c)^2 (1 below the static-equivalent rate)."""
    return 1.0 if rate == "static" else 1.0 + (rate / rate_c) ** 2


def synthetic_cases(rates=("static", 0.1, 1000.0), invalid_rates=(1000.0,), stiff=1.0):
    pts = synthetic_points(C_TRUE, PHI_TRUE, ST_TRUE, angles=(0, 45, 90, 110, 135, 170, 180, 190))
    cases = []
    for r in rates:
        for i, p in enumerate(pts):
            q = p * inertial_factor(r)
            cid = f"syn_r{r}_t{i}"
            cases.append((_result(cid, r, q, valid=r not in invalid_rates, crack_length=0.03),
                          _curve(q, stiff=stiff)))
    return cases


def test_dif_static_reference_and_static_equivalent_rate():
    g = fit.analyse_cases(synthetic_cases())
    assert g["reference_rate"] == "static" and g["dif"]["reference_rate"] == "static"
    rows = {fit.rate_key(r["rate"]): r for r in g["dif"]["rows"]}
    assert rows["static"]["dif"] == 1.0                                  # by construction
    assert rows["0.1"]["dif"] == pytest.approx(1.0, abs=0.02)            # below the static-equivalent rate
    assert rows["1000"]["dif"] == pytest.approx(inertial_factor(1000.0), rel=1e-6)
    # the paper's Table 4 beside it, both normalisations
    assert rows["1000"]["paper_dif"] == 1.70 and rows["1000"]["paper_dif_rel_1"] == pytest.approx(357.58 / 252.40)
    # static is a rate key, first in order; c, phi, sigma_t as {value, ci95}
    assert next(iter(g["per_rate"])) == "static"
    ps = g["per_rate"]["static"]["parameters"]
    assert ps["c"]["value"] == pytest.approx(C_TRUE, rel=1e-6) and len(ps["c"]["ci95"]) == 2
    assert ps["sigma_t"]["value"] == pytest.approx(ST_TRUE, rel=1e-9)
    assert set(g["per_rate"]["static"]["conventions"]) == {"ignore", "zero"}
    # rate laws over the numeric rates, with intervals (sigma_t(0.1), sigma_t(1000): exact line, no noise)
    law = g["rate_laws"]["sigma_t"]
    assert law["rates"] == [0.1, 1000.0] and law["a"]["value"] is not None
    from rvehom.provenance import _default
    json.dumps(g, default=_default)


def test_without_static_the_lowest_rate_is_the_reference_and_says_so():
    g = fit.analyse_cases(synthetic_cases(rates=(10.0, 1000.0)))
    assert g["reference_rate"] == 10.0
    assert "NO static result" in g["dif"]["reference_note"]
    assert g["dif"]["rows"][0]["dif"] == 1.0


def test_validity_flags_kept_and_excluded():
    cases = synthetic_cases()
    # one static-rate case whose run ended at its peak: never fitted
    cases[0][0]["peak_found"] = False
    g = fit.analyse_cases(cases)
    st = g["per_rate"]["static"]
    assert cases[0][0]["case"] in st["excluded"] and "peak_found" in st["excluded"][cases[0][0]["case"]]
    hi = g["per_rate"]["1000"]
    assert hi["validity"]["rve_valid"] is False and hi["validity"]["n_rve_invalid"] == len(hi["cases"])
    assert any("rve_validity" in w for w in hi["warnings"])
    rows = {fit.rate_key(r["rate"]): r for r in g["dif"]["rows"]}
    assert rows["1000"]["rve_valid"] is False and rows["0.1"]["rve_valid"] is True
    assert rows["static"]["rve_valid"] is None            # not applicable without inertia
    assert "NO" in fit.dif_markdown(g["dif"])
    ex = fit.analyse_cases(cases, invalid="exclude")
    assert ex["per_rate"]["1000"]["cases"] == [] and ex["per_rate"]["1000"]["parameters"] is None
    assert len(ex["selection"]["excluded"]) == 1 + len(hi["cases"])


def test_card_elastic_constants_from_the_implicit_solve():
    # curves 15 % stiffer than the implicit C* (as inertia makes a dynamic cell look)
    g = fit.analyse_cases(synthetic_cases(rates=(1000.0,), stiff=1.15))
    E_impl, nu_impl = fit.E_nu_from_C2(C_IMPL[:2, :2])
    assert g["properties"]["E"] == pytest.approx(E_impl, rel=1e-12)
    assert g["properties"]["nu"] == pytest.approx(nu_impl, rel=1e-12)
    chk = g["elastic"]["curve_check"]
    assert chk["E_curves_over_implicit"] == pytest.approx(1.15, rel=1e-6)
    # no implicit block: no E on the card, never the curves' value
    cases = synthetic_cases(rates=(1000.0,), stiff=1.15)
    for res, _ in cases:
        del res["elastic"]
    g2 = fit.analyse_cases(cases)
    assert g2["properties"]["E"] is None and any("implicit" in n for n in g2["law"]["notes"])


def test_fracture_energy_per_measured_crack_length():
    g = fit.analyse_cases(synthetic_cases(rates=("static",)))
    gf = g["fracture_energy"]
    assert gf["G_f"] == pytest.approx(1.5 / 0.03) and "measured crack length" in gf["basis"]
    cases = synthetic_cases(rates=("static",))
    for res, _ in cases:
        del res["crack_length"]
    gf2 = fit.analyse_cases(cases)["fracture_energy"]
    assert gf2["G_f"] == pytest.approx(1.5 / 0.0204) and "no measured crack length" in gf2["basis"]


def test_mesh_convergence_column():
    a = fit.analyse_cases(synthetic_cases(rates=("static", 1000.0)))
    b = fit.analyse_cases([(r | {"mesh_label": "fine"}, c) for r, c in synthetic_cases(rates=("static", 1000.0))])
    b["per_rate"]["1000"]["parameters"]["sigma_t"]["value"] *= 1.1
    t = fit.mesh_convergence({"coarse": a, "fine": b})
    assert t["static"]["spread"] == pytest.approx(0.0, abs=1e-12)
    assert t["1000"]["spread"] == pytest.approx(0.1 / 1.05, rel=1e-9)
    assert a["dif"]["rows"][-1]["mesh_convergence"]["spread"] == t["1000"]["spread"]


# ---------------------------------------------------------------------------------------
# the command on a synthetic sweep folder

def _write_sweep(folder, cases):
    from rvehom.averaging import CSV_COLUMNS
    (folder / "cases").mkdir(parents=True)
    man = []
    for res, cv in cases:
        res = dict(res, case_hash=f"h{res['case']}", csv=f"{res['case']}.csv", inputs={})
        (folder / "cases" / f"{res['case']}.json").write_text(json.dumps(res))
        rows = np.column_stack([cv[k] for k in CSV_COLUMNS])
        lines = [",".join(CSV_COLUMNS)] + [",".join(repr(float(x)) for x in r) for r in rows]
        (folder / "cases" / f"{res['case']}.csv").write_text("\n".join(lines) + "\n")
        man.append({"id": res["case"], "hash": res["case_hash"]})
    (folder / "manifest.json").write_text(json.dumps({"cases": man}))


def test_fit_command_with_static_cases(tmp_path, capsys):
    from rvehom.cli import main
    cases = synthetic_cases()
    # at 0.1 1/s only two mixed points and the tension ones: the MC line is refused there
    keep = {"syn_r0.1_t0", "syn_r0.1_t1", "syn_r0.1_t2", "syn_r0.1_t5", "syn_r0.1_t6"}
    cases = [(r, c) for r, c in cases if r["rate"] != 0.1 or r["case"] in keep]
    _write_sweep(tmp_path / "sw", cases)
    assert main(["fit", str(tmp_path / "sw"), "-o", str(tmp_path / "fit")]) == 0
    out = capsys.readouterr().out
    assert "MC line refused" in out and "rate 0.1" in out
    assert "fail rve_validity" in out
    f = json.loads((tmp_path / "fit" / "fit.json").read_text())
    g = f["groups"]["syn"]
    assert g["dif"]["reference_rate"] == "static"
    assert g["per_rate"]["0.1"]["parameters"]["c"]["value"] is None
    assert g["per_rate"]["0.1"]["fit"]["refused"]
    assert g["per_rate"]["static"]["parameters"]["phi_deg"]["ci95"] is not None
    md = (tmp_path / "fit" / "dif.md").read_text()
    assert "| static | 1.000 |" in md and "paper DIF (ref static)" in md
    csv = (tmp_path / "fit" / "dif.csv").read_text().splitlines()
    assert csv[1].startswith("static,1.0,")
    card = json.loads((tmp_path / "fit" / "card.json").read_text())
    assert card["parameters"]["E"] == pytest.approx(fit.E_nu_from_C2(C_IMPL[:2, :2])[0])
    assert "rate static: DIF 1.0000" in (tmp_path / "fit" / "card.inp").read_text()


def test_rate_laws_recover_a_linear_law_in_ln_rate_with_calibrated_intervals():
    rates = [1.0, 10.0, 100.0, 1000.0]
    a_true, b_true, se = 200e6, 8e6, 3e6
    hit_b = hit_C = 0
    for seed in range(200):
        rng = np.random.default_rng(seed)
        per_rate = {}
        for r in rates:
            v = a_true + b_true * math.log(r) + se * rng.standard_normal()
            per_rate[f"{r:g}"] = {"rate": r, "parameters": {
                "c": fit.param(v, (v - 1.96 * se, v + 1.96 * se), se=se),
                "phi_deg": fit.param(None), "sigma_t": fit.param(v, None, se=None)}}
        laws = fit.rate_laws(per_rate)
        lo, hi = laws["c"]["b"]["ci95"]
        hit_b += lo <= b_true <= hi
        lo, hi = laws["c"]["C"]["ci95"]
        hit_C += lo <= b_true / a_true <= hi
        assert laws["phi_deg"]["law"] is None and laws["sigma_t"]["law"]["method"].startswith("unweighted")
    assert hit_b >= 180 and hit_C >= 180, (hit_b, hit_C)
    # no scatter: exact recovery
    exact = {f"{r:g}": {"rate": r, "parameters": {"c": fit.param(a_true + b_true * math.log(r), se=se),
                                                  "phi_deg": fit.param(None), "sigma_t": fit.param(None)}}
             for r in rates}
    law = fit.rate_laws(exact)["c"]
    assert law["a"]["value"] == pytest.approx(a_true, rel=1e-12) and law["b"]["value"] == pytest.approx(b_true, rel=1e-9)


def test_fracture_results_measure_their_crack_length(tmp_path):
    """A discrete-fracture sweep case records crack_length (the opened facets' total length) and
    the fit divides the dissipated energy by it."""
    from conftest import MESHES

    from rvehom.cli import main
    from rvehom.study import sweep_cases
    scene = tmp_path / "s.toml"
    scene.write_text(f'''name = "f"
[mesh]
file = "{MESHES / 'rectangular_95.msh'}"
[load]
thetas = [0]
rates = [3000]
strain_end = 1.5e-3
[fracture]
enabled = true
every = 7
[output]
n_output = 40
''')
    assert main(["sweep", str(scene), "-o", str(tmp_path / "out"), "--quiet"]) == 0
    (res, cv), = sweep_cases(tmp_path / "out")
    b = res["cell_lengths"][1]
    # at least one crack across the cell (3000 1/s fragments it: measured ~37 b of cracks)
    assert res["crack_length"] >= b, res["crack_length"]
    assert res["fracture"]["crack_length"] == res["crack_length"]
    g = fit.analyse_cases([(res, cv)])
    gf = g["fracture_energy"]["cases"][res["case"]]
    assert gf["G_f_per_crack_length"] == pytest.approx(res["dissipated_end"] / res["crack_length"])
    # objectivity: per unit crack length the dissipated energy is the ceramic's own G_f (38.5 N/m,
    # measured 37.7), per cell side it is ~37x more
    G_ceramic = res["inputs"]["materials"]["ceramic"]["G_f"]
    assert gf["G_f_per_crack_length"] == pytest.approx(G_ceramic, rel=0.25)
    assert gf["G_f_dissipated"] > 5 * G_ceramic


def test_given_reference_strength():
    g = fit.analyse_cases(synthetic_cases(rates=(1.0, 1000.0)), reference_strength=ST_TRUE / 1.2)
    d = g["dif"]
    assert d["reference_rate"] == "given" and d["rows"][0]["dif"] == pytest.approx(1.2 * inertial_factor(1.0))
    assert "given" in fit.dif_markdown(d) and fit.dif_csv(d).count("\n") == 3
