"""rvehom.sweep + `rvehom fit` on a tiny sweep: serial vs 2 ranks, resume, scene changes, failures."""

import json
from pathlib import Path

import pytest

from conftest import MESHES, ROOT, run_mpi
from rvehom.errors import InputError

SCENE = """
name = "t"
[mesh]
file = "{mesh}"
[load]
thetas = {thetas}
rates = {rates}
strain_end = {strain_end}
refine = false
[output]
n_output = 40
"""


def write_scene(path, thetas="[0, 135]", rates="[1000, 3000]", strain_end=1.2e-3):
    path.write_text(SCENE.format(mesh=MESHES / "rectangular_95.msh", thetas=thetas, rates=rates,
                                 strain_end=strain_end))
    return path


def cli(*args):
    from rvehom.cli import main
    return main([str(a) for a in args])


def peaks(folder):
    s = json.loads((Path(folder) / "summary.json").read_text())
    return {r["case"]: (r["peak"]["sig11"], r["peak"]["sig22"]) for r in s["results"] if r["status"] == "ok"}


def test_scene_validation(tmp_path):
    from rvehom.sweep import load_scene, parse_scene
    with pytest.raises(InputError, match="load keys"):
        parse_scene({"mesh": {"file": str(MESHES / "rectangular_95.msh")}, "load": {"thetaz": [0]}})
    with pytest.raises(InputError, match=r"rates entry = -1"):
        parse_scene({"mesh": {"file": str(MESHES / "rectangular_95.msh")}, "load": {"rates": [-1]}})
    with pytest.raises(InputError, match="scene mesh file"):
        parse_scene({"mesh": {"file": "nope.msh"}})
    with pytest.raises(InputError, match="exactly one of"):
        parse_scene({"mesh": {"file": str(MESHES / "rectangular_95.msh"), "config": "laminate"}})
    s = load_scene(ROOT / "workflows/scenes/paper.toml")
    assert len(s.thetas) == 19 and s.meshes[0].file


@pytest.mark.slow
def test_sweep_serial_mpi_resume_fit(tmp_path):
    scene = write_scene(tmp_path / "s.toml")
    ser, par = tmp_path / "serial", tmp_path / "par"
    assert cli("sweep", scene, "-o", ser, "--quiet") == 0
    p_ser = peaks(ser)
    assert len(p_ser) == 4
    run_mpi(2, ["-m", "rvehom.cli", "sweep", str(scene), "-o", str(par), "--ranks-per-case", "1"])
    p_par = peaks(par)
    assert p_par.keys() == p_ser.keys()
    for k in p_ser:                                     # one rank per case: the same serial computation
        assert p_par[k] == pytest.approx(p_ser[k], rel=1e-12, abs=1e-6)
    ranks = {json.loads(p.read_text())["inputs"]["ranks"] for p in (par / "cases").glob("*.json")}
    assert ranks == {1}
    assert json.loads((par / "manifest.json").read_text())["groups"] == 2

    # resume: nothing re-run, result files untouched
    mt = {p.name: p.stat().st_mtime_ns for p in (ser / "cases").glob("*")}
    from rvehom.sweep import load_scene, run_sweep
    s = run_sweep(load_scene(scene), ser, progress=False)
    assert s["skipped"] == 4 and s["ran"] == 0 and s["ok"] == 4
    assert {p.name: p.stat().st_mtime_ns for p in (ser / "cases").glob("*")} == mt
    # a deleted result is re-run alone
    (ser / "cases" / "rectangular_95_r3000_t135.json").unlink()
    s = run_sweep(load_scene(scene), ser, progress=False)
    assert s["ran"] == 1 and s["skipped"] == 3
    # a changed scene invalidates the old results (new case hashes)
    write_scene(scene, strain_end=1.0e-3)
    s = run_sweep(load_scene(scene), ser, progress=False)
    assert s["ran"] == 4 and s["skipped"] == 0

    # fit of the 2-rate sweep: surface, curves, DIF table, cards
    fo = tmp_path / "fit"
    assert cli("fit", par, "-o", fo) == 0
    for f in ("fit.json", "yield_surface.png", "curves.png", "dif.md", "dif.csv", "card.json"):
        assert (fo / f).stat().st_size > 0, f
    g = json.loads((fo / "fit.json").read_text())["groups"]["rectangular_95"]
    assert g["reference_rate"] == 1000.0
    assert g["law"]["sigma_t"] > 0
    rows = g["dif"]["rows"]
    assert rows[0]["dif"] == pytest.approx(1.0) and rows[1]["rate"] == 3000.0
    st = {r: v["fit"]["sigma_t"] for r, v in g["per_rate"].items()}
    assert rows[1]["dif"] == pytest.approx(st["3000"] / st["1000"])


def test_failing_case_does_not_stop_the_sweep(tmp_path, monkeypatch):
    """A case that raises while running is recorded as an error and the sweep goes on; a bad angle
    is refused when the scene is read (exit 2), before anything runs."""
    import rvehom.sweep as sw
    bad_scene = write_scene(tmp_path / "b.toml", thetas="[0, 400]", rates="[3000]")
    assert cli("sweep", bad_scene, "-o", tmp_path / "nothing", "--quiet") == 2
    assert not (tmp_path / "nothing").exists()
    scene = write_scene(tmp_path / "s.toml", thetas="[0, 45]", rates="[3000]")
    out = tmp_path / "o"
    real = sw.run_case

    def flaky(case, scene_, out_dir, comm):
        if case.theta_deg == 45:
            raise FloatingPointError("a numerical failure of this case")
        return real(case, scene_, out_dir, comm)

    monkeypatch.setattr(sw, "run_case", flaky)
    r = sw.run_sweep(sw.load_scene(scene), out, progress=False)
    assert r["ok"] == 1 and r["failed"] == ["rectangular_95_r3000_t45"]
    bad = json.loads((out / "cases" / "rectangular_95_r3000_t45.json").read_text())
    assert bad["status"] == "error" and "numerical failure" in bad["error"]
    assert not list((out / "cases").glob("*.part"))
    # --keep-failed: the failed case is not retried
    r = sw.run_sweep(sw.load_scene(scene), out, keep_failed=True, progress=False)
    assert r["ran"] == 0


def test_fit_reads_only_the_manifest_cases(tmp_path, capsys):
    """Two scenes swept into one folder: `rvehom fit` fits the manifest's cases (the last scene's)
    and lists the other files as ignored."""
    import shutil
    out = tmp_path / "o"
    a = write_scene(tmp_path / "a.toml", thetas="[0, 90, 135, 180]", rates="[3000]")
    assert cli("sweep", a, "-o", out, "--quiet") == 0
    first = {p.name for p in (out / "cases").glob("*.json")}
    b = tmp_path / "b.toml"
    b.write_text(a.read_text() + '\n[materials.ceramic]\nf_t = 4.0e8\n')
    assert cli("sweep", b, "-o", out, "--quiet") == 0
    # the first scene's results of the same case ids were re-run (new hashes); plant a stale extra
    src = out / "cases" / sorted(first)[0]
    shutil.copy(src, out / "cases" / "stale_case.json")
    shutil.copy(src.with_suffix(".csv"), out / "cases" / "stale_case.csv")
    capsys.readouterr()
    assert cli("fit", out, "-o", tmp_path / "fit") == 0
    err = capsys.readouterr().err
    assert "stale_case.json" in err and "ignored" in err
    fit = json.loads((tmp_path / "fit" / "fit.json").read_text())
    man = json.loads((out / "manifest.json").read_text())
    assert {c["hash"] for c in man["cases"]} == {v["case_hash"] for g in fit["groups"].values()
                                               for v in g["inputs_cases"].values()}


def test_scene_refine_h_and_static_stop_drop_in_the_case_hash(monkeypatch):
    """load.refine_h reaches the case parameters and the case hash; a bad one is refused; a static
    case's hash carries the static path's own default stop drop (its results changed with it)."""
    import rvehom.static
    from rvehom.sweep import case_hash, case_params, make_cases, parse_scene
    base = {"mesh": {"file": str(MESHES / "rectangular_95.msh")}, "load": {"thetas": [0], "rates": ["static", 100]}}
    a = parse_scene(base)
    b = parse_scene({**base, "load": {**base["load"], "refine_h": 1.4e-4}})
    ca, cb = make_cases(a), make_cases(b)
    assert [case_params(c, b).refine_h for c in cb] == [1.4e-4, 1.4e-4]
    assert all(case_hash(x, a) != case_hash(y, b) for x, y in zip(ca, cb))
    st, dyn = [c for c in ca if c.static][0], [c for c in ca if not c.static][0]
    h_st, h_dyn = case_hash(st, a), case_hash(dyn, a)
    monkeypatch.setattr(rvehom.static, "DEFAULT_STOP_DROP", 0.8)
    assert case_hash(st, a) != h_st and case_hash(dyn, a) == h_dyn
    c = parse_scene({**base, "load": {**base["load"], "refine_h": "auto"}})
    assert [case_params(x, c).refine_h for x in make_cases(c)] == ["auto", "auto"]
    assert case_hash(make_cases(c)[0], c) not in {case_hash(x, a) for x in ca} | {case_hash(x, b) for x in cb}
    with pytest.raises(InputError, match=r"scene load.refine_h = 'fine' is not allowed: expected a length in m in \(0, 1\], or \"auto\""):
        parse_scene({**base, "load": {**base["load"], "refine_h": "fine"}})
    with pytest.raises(InputError, match=r"scene load.refine_h = -1"):
        parse_scene({**base, "load": {**base["load"], "refine_h": -1}})
    with pytest.raises(InputError, match=r"scene load.refine_h"):
        parse_scene({**base, "load": {**base["load"], "refine_h": 1e-4, "refine": False}})
    u = parse_scene({**base, "load": {**base["load"], "refine_h": "auto", "refine_mode": "local"}})
    assert [case_params(x, u).refine_mode for x in make_cases(u)] == ["local", "local"]
    assert {case_hash(x, u) for x in make_cases(u)}.isdisjoint({case_hash(x, c) for x in make_cases(c)})
    monkeypatch.setattr(rvehom.static, "PRE_PEAK_SHARE", 0.5)      # the static path's step rule is in its hash
    assert case_hash(st, a) != h_st and case_hash(dyn, a) == h_dyn
    with pytest.raises(InputError, match=r"scene load.refine_mode = 'even' is not allowed: expected auto or local or uniform"):
        parse_scene({**base, "load": {**base["load"], "refine_mode": "even"}})
    with pytest.raises(InputError, match=r"scene load.refine_mode = 'uniform' is not allowed"):
        parse_scene({**base, "load": {**base["load"], "refine_mode": "uniform", "refine": False}})


def test_scene_popin_reaches_the_static_cases_and_their_hash():
    """load.popin reaches a static case's parameters and its hash (not an explicit case's); a bad
    value is refused naming the key."""
    from rvehom.sweep import case_hash, case_params, make_cases, parse_scene
    base = {"mesh": {"file": str(MESHES / "rectangular_95.msh")}, "load": {"thetas": [0], "rates": ["static", 100]}}
    a, r = parse_scene(base), parse_scene({**base, "load": {**base["load"], "popin": "reload"}})
    ca, cr = make_cases(a), make_cases(r)
    assert [case_params(c, a).popin for c in ca if c.static] == ["stretch"]
    assert [case_params(c, r).popin for c in cr if c.static] == ["reload"]
    for x, y in zip(ca, cr):
        assert (case_hash(x, a) != case_hash(y, r)) == x.static
    with pytest.raises(InputError, match=r"scene load.popin = 'never' is not allowed: expected one of"):
        parse_scene({**base, "load": {**base["load"], "popin": "never"}})
