"""`rvehom run`: a study's stages cached by the hash of their inputs, --dry-run, the report hook."""

import json
import re
from pathlib import Path

import pytest

from conftest import MESHES, run_mpi
from rvehom.errors import InputError

STUDY = """
name = "tiny"
[mesh]
config = "laminate"
vf = 0.9
label = "lam"
[materials.ceramic]
E = {E}
f_t = {f_t}
[elastic]
[sweep.load]
thetas = [90]
rates = [1000]
strain_end = 1.0e-3
[sweep.output]
n_output = 30
[fit]
min_drop = {min_drop}
[report]
"""


def write_study(path, E=304e9, f_t=250e6, min_drop=0.05):
    path.write_text(STUDY.format(E=E, f_t=f_t, min_drop=min_drop))
    return path


def cli(*args):
    from rvehom.cli import main
    return main([str(a) for a in args])


def statuses(out) -> dict:
    """{stage key: status} of DIR/study.json."""
    return {e["key"]: e["status"] for e in json.loads((Path(out) / "study.json").read_text())["stages"]}


def test_rerun_executes_nothing_and_a_change_reruns_exactly_its_dependants(tmp_path, capsys):
    study, out = write_study(tmp_path / "study.toml"), tmp_path / "out"
    assert cli("run", study, "-o", out, "--quiet") == 0
    first = statuses(out)
    assert first == {"mesh-lam": "ran", "elastic-lam": "ran", "sweep": "ran", "fit": "ran", "report": "ran"}
    assert "## Strength law of lam" in (out / "report" / "report.md").read_text()     # rvehom.report.study_report
    el = json.loads((out / "elastic" / "lam.json").read_text())
    fit1 = json.loads((out / "fit" / "fit.json").read_text())
    assert (out / "mesh" / "lam.msh").is_file() and (out / "fit" / "card_lam.json").is_file()

    assert cli("run", study, "-o", out, "--quiet") == 0          # nothing changed: no stage runs
    assert statuses(out) == {k: "cached" for k in first}
    assert json.loads((out / "elastic" / "lam.json").read_text()) == el

    write_study(study, f_t=300e6)                                 # strength only: sweep and fit
    assert cli("run", study, "-o", out, "--quiet") == 0
    assert statuses(out) == {"mesh-lam": "cached", "elastic-lam": "cached", "sweep": "ran", "fit": "ran",
                             "report": "ran"}
    case = json.loads(next((out / "sweep" / "cases").glob("*.json")).read_text())
    assert case["inputs"]["materials"]["ceramic"]["f_t"] == 300e6

    write_study(study, E=280e9, f_t=300e6)                        # stiffness: elastic, sweep, fit
    assert cli("run", study, "-o", out, "--quiet") == 0
    assert statuses(out) == {"mesh-lam": "cached", "elastic-lam": "ran", "sweep": "ran", "fit": "ran",
                             "report": "ran"}
    el2 = json.loads((out / "elastic" / "lam.json").read_text())
    assert el2["E_star"] < el["E_star"]

    write_study(study, E=280e9, f_t=300e6, min_drop=0.1)          # a fit option: the fit alone
    assert cli("run", study, "-o", out, "--quiet") == 0
    assert statuses(out) == {"mesh-lam": "cached", "elastic-lam": "cached", "sweep": "cached", "fit": "ran",
                             "report": "ran"}
    assert json.loads((out / "fit" / "fit.json").read_text())["groups"]["lam"]["options"]["min_drop"] == 0.1
    assert fit1["groups"]["lam"]["options"]["min_drop"] == 0.05

    (out / "elastic" / "lam.json").write_text("{}")               # an output edited by hand: re-made
    assert cli("run", study, "-o", out, "--quiet") == 0
    assert statuses(out)["elastic-lam"] == "ran" and statuses(out)["sweep"] == "cached"


def test_dry_run_lists_stages_with_estimates_and_runs_nothing(tmp_path, capsys):
    study, out = write_study(tmp_path / "study.toml"), tmp_path / "out"
    assert cli("run", study, "-o", out, "--dry-run") == 0
    text = capsys.readouterr().out
    assert not out.exists()
    for key in ("mesh-lam", "elastic-lam", "sweep", "fit"):
        assert re.search(rf"^{key}\s+run\s", text, re.M), text
    assert re.search(r"^report\s+run", text, re.M)
    sweep = next(line for line in text.splitlines() if line.startswith("sweep"))
    lo, hi = map(float, re.search(r"(\d[\d.e+]*)-(\d[\d.e+]*)", sweep).groups())
    assert 0 < lo <= hi


def test_estimates_bracket_the_real_run(tmp_path):
    """The cell estimate of an unbuilt cell is within 40 % of gmsh's count; the steps of the real
    run lie inside the estimated range."""
    from rvehom.study import load_study, plan_study, run_study
    s = load_study(write_study(tmp_path / "study.toml"))
    before = {p.key: p for p in plan_study(s, tmp_path / "out")}
    doc = run_study(s, tmp_path / "out", progress=False)
    cells = next(e for e in doc["stages"] if e["key"] == "mesh-lam")["summary"]["cells"]
    assert 0.6 < before["mesh-lam"].cells / cells < 1.4
    after = {p.key: p for p in plan_study(s, tmp_path / "out")}
    assert after["mesh-lam"].cells == cells and all(p.status != "run" for p in after.values())
    steps = [json.loads(p.read_text())["steps"] for p in (tmp_path / "out" / "sweep" / "cases").glob("*.json")]
    lo, hi = after["sweep"].steps
    assert all(lo <= n <= hi for n in steps), (lo, hi, steps)


def test_report_hook_runs_when_given_and_is_cached(tmp_path):
    from rvehom.study import parse_study, run_study
    s = parse_study({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "elastic": {}, "report": {"title": "t"}})
    calls = []

    def report(study, records, out_dir):
        calls.append(sorted(records))
        out_dir.mkdir(parents=True, exist_ok=True)
        el = json.loads((out_dir.parent / "elastic" / "laminate_90.json").read_text())
        (out_dir / "r.md").write_text(f"E* {el['E_star']}")
        return [out_dir / "r.md"]
    doc = run_study(s, tmp_path, progress=False, report=report)
    assert [e["status"] for e in doc["stages"]] == ["ran", "ran", "ran"]
    assert calls == [["elastic-laminate_90", "mesh-laminate_90"]]
    doc = run_study(s, tmp_path, progress=False, report=report)
    assert [e["status"] for e in doc["stages"]] == ["cached"] * 3 and len(calls) == 1
    assert run_study(s, tmp_path, progress=False)["stages"][-1]["status"] == "not available"


def test_only_the_stages_asked_for_are_built(tmp_path):
    from rvehom.study import parse_study, run_study
    doc = run_study(parse_study({"mesh": {"file": str(MESHES / "laminate_90.msh")}}), tmp_path, progress=False)
    assert [(e["key"], e["status"]) for e in doc["stages"]] == [("mesh-laminate_90", "ran")]
    assert not (tmp_path / "elastic").exists() and not (tmp_path / "sweep").exists()


@pytest.mark.parametrize("data, name", [
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "elastc": {}}, "study top-level keys"),
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "elastic": {"bc": "free"}}, "study elastic.bc"),
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "fit": {}}, "study fit"),
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "sweep": {"load": {"rates": [-1]}}},
     "study sweep.load.rates entry"),
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "sweep": {}, "fit": {"min_drop": 2}}, "study fit.min_drop"),
    ({"mesh": {"config": "laminate"}}, "study mesh vf"),
    ({"mesh": {"file": str(MESHES / "laminate_90.msh")}, "materials": {"ceramic": {"E": -1}}},
     "study materials.ceramic.E"),
])
def test_bad_studies_are_refused_naming_the_input(data, name):
    from rvehom.study import parse_study
    with pytest.raises(InputError) as e:
        parse_study(data)
    assert e.value.name == name, str(e.value)


def test_cli_refuses_a_bad_study_with_exit_2(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text('[mesh]\nfile = "nope.msh"\n')
    assert cli("run", bad, "-o", tmp_path / "o") == 2
    assert "study mesh file" in capsys.readouterr().err


def test_two_ranks_then_one_rank_reuses_every_stage(tmp_path):
    study, out = write_study(tmp_path / "study.toml"), tmp_path / "out"
    run_mpi(2, ["-m", "rvehom.cli", "run", str(study), "-o", str(out), "--quiet"])
    assert set(statuses(out).values()) == {"ran"}
    assert cli("run", study, "-o", out, "--quiet") == 0
    assert set(statuses(out).values()) == {"cached"}


def test_the_study_of_docs_study_md_parses_and_dry_runs_as_shown(tmp_path, monkeypatch):
    """The schema example of docs/study.md is a valid study, and its --dry-run table is the one shown."""
    from rvehom.study import format_plan, parse_study, plan_study
    import tomllib
    text = (Path(__file__).resolve().parent.parent / "docs" / "study.md").read_text()
    toml = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    table = re.search(r"```\n(stage +status.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    study = parse_study(tomllib.loads(toml))
    assert [s for s in ("elastic", "sweep", "fit", "report") if getattr(study, s) is None] == []
    assert format_plan(plan_study(study, "out/rect95", report_available=True)).strip() == table.strip()


@pytest.mark.parametrize("mesh_name, refine_h", [("laminate_90.msh", "auto"), ("rectangular_95.msh", 1.4e-4)])
def test_cell_estimate_counts_the_refine_h_target(mesh_name, refine_h):
    """The planner's count of the refined cells follows the sweep's refine_h and mode as
    rvehom.refine makes them: exact for uniform rounds (laminate_90 is quasi-uniform, so "auto"
    refines it uniformly), a lower bound within 10 % for local rounds (the closure is not counted)."""
    from mpi4py import MPI

    from rvehom import mesh, refine
    from rvehom.materials import MaterialSet
    from rvehom.study import refine_rounds, target_rounds, triangle_steps
    mats = MaterialSet()
    _, h, tag = triangle_steps(MESHES / mesh_name, mats)
    k0 = refine_rounds(h, tag, mats, 0.05)
    k, rule = target_rounds(h, k0, mats, refine_h)
    est = int((4 ** k).sum())
    _, rep = refine.refine_for_crack_band(mesh.load(MESHES / mesh_name, MPI.COMM_SELF), mats, band_limit=refine_h)
    assert rule == rep.mode
    real = rep.cells_after["total"]
    assert est > int((4 ** k0).sum())                   # the target adds cells to the snap-back rounds
    if rule == "uniform":
        assert est == real
    else:
        assert 0.9 * real <= est <= real
