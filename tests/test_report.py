"""`rvehom report paper` on a tiny scene: every table and figure, the vf hypothesis, the cache; the
readers of both fit.json shapes (bare numbers and {"value", "ci95"} objects, rate "static")."""

import json

import pytest
from conftest import ROOT

from rvehom.errors import InputError

TINY = ROOT / "tests" / "data" / "report_tiny.toml"


def cli(*args):
    from rvehom.cli import main
    return main([str(a) for a in args])


def test_report_paper_on_the_tiny_scene_writes_every_table_and_figure_and_reuses_its_stages(tmp_path):
    out = tmp_path / "paper"
    assert cli("report", "paper", "-o", out, "--scene", TINY, "--quiet") == 0
    md = (out / "report.md").read_text()
    for head in ("## Table 2", "## Table 3", "## Table 4", "## Fig 4", "## Figs 5 and 6", "## Fig 7",
                 "## Wall time per stage", "**vf hypothesis.**"):
        assert head in md, head
    for f in ("fig4_crack.png", "fig5_curves_vf.png", "fig6_curves_config.png", "fig7_yield_surface.png"):
        assert (out / f).stat().st_size > 10_000, f
    doc = json.loads((out / "report.json").read_text())
    # the paper's values stand beside ours in each table
    assert "| **paper Table 2**" in md and "50.83" in md and "357.58" in md
    # Table 2's hypothesis: square tiles hit the paper's implicit E* inside the bracket, nu* and C11 near its values
    hyp = doc["table2"]["hypothesis"]
    assert 0.95 < hyp["vf"] < 0.995 and abs(hyp["E"] / 269e9 - 1) < 0.01
    assert 0.18 < hyp["nu"] < 0.21 and 280e9 < hyp["C11"] < 310e9
    # Table 4: sigma_t at both DIF rates, DIF 1 at the reference by construction
    rows = doc["table4"]["rows"]
    assert len(rows) == 2 and rows[0]["dif"] == pytest.approx(1.0) and all(r["sigma_t"] > 0 for r in rows)
    assert doc["table3"]["ours"]["sigma_t"] is not None
    assert {t["part"] for t in doc["stage_times"]} >= {"elastic", "main", "dif", "curves", "hypothesis", "crack"}
    assert all(t["status"] == "ran" for t in doc["stage_times"])
    # a re-run reuses every finished stage, also on 2 ranks (--ranks 2 re-launches under mpirun)
    assert cli("report", "paper", "-o", out, "--scene", TINY, "--quiet", "--ranks", "2") == 0
    doc2 = json.loads((out / "report.json").read_text())
    assert {t["status"] for t in doc2["stage_times"] if t["part"] != "report"} == {"cached"}
    assert doc2["table2"]["hypothesis"]["vf"] == hyp["vf"]
    assert doc2["wall_s"] < doc["wall_s"] and doc2["inputs"]["ranks"] == 2


def test_bad_report_scene_is_refused_naming_the_key(tmp_path):
    from rvehom.report import report_scene
    bad = tmp_path / "s.toml"
    bad.write_text('[main]\nthetas = [0.0]\nratez = [1.0]\n')
    with pytest.raises(InputError, match="ratez"):
        report_scene(bad)
    bad.write_text('[hypothesis]\nconfig = "rectangular"\nlo = 0.99\nhi = 0.95\ntol = 0.01\ntarget_E = 269e9\n')
    with pytest.raises(InputError, match="hypothesis.hi"):
        report_scene(bad)
    assert cli("report", "paper", "-o", tmp_path / "o", "--scene", bad) == 2
    bad.write_text('[main]\nmesh = { config = "rectangular", vf = 0.9, h_ceramic = 2.8e-4 }\nthetas = [0.0]\n'
                   'rates = [1000.0]\nstrain_end = 1e-3\nn_output = 10\n')
    with pytest.raises(InputError, match="rectangular_90: h_ceramic"):      # below the default polymer size
        report_scene(bad)


def test_tables_read_both_fit_shapes_and_a_static_reference():
    from rvehom.materials import MaterialSet
    from rvehom.report import _val, table3, table4
    assert _val(3.0) == 3.0 and _val({"value": 2.0, "ci95": [1.0, 3.0]}) == 2.0 and _val(None) is None
    law = {"c": {"value": 60e6, "ci95": [50e6, 70e6]}, "phi_deg": {"value": 30.0, "ci95": [28.0, 32.0]},
           "sigma_t": {"value": 200e6, "ci95": [190e6, 210e6]}, "sigma_c": 208e6, "mc_points": ["a", "b", "c"],
           "cutoff_points": ["d"]}
    group = {"reference_rate": "static", "law": law, "properties": {"psi_deg": 5.0, "G_f": 100.0},
             "dif": {"reference_rate": "static", "reference_strength": {"value": 200e6, "ci95": [190e6, 210e6]},
                     "rows": [{"rate": "static", "dif": 1.0, "strength": 200e6},
                              {"rate": 1000.0, "dif": {"value": 1.1, "ci95": [1.05, 1.15]}, "strength": 220e6}]}}
    md3, d3 = table3(group, MaterialSet())
    assert "60 [50, 70]" in md3 and "quasi-static RVE runs at static" in md3 and d3["mc_points"] == 3
    md4, d4 = table4(group)
    assert "1.1 [1.05, 1.15]" in md4 and d4["reference_rate"] == "static"
    r1000 = next(r for r in d4["rows"] if r["rate"] == 1000.0)
    assert r1000["paper_dif"] == 1.70 and r1000["paper_dif_same_ref"] == pytest.approx(357.58 / 210)
