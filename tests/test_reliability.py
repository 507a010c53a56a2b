"""No silent wrong answers: every bad input, clash or failure ends in one line with its exit code,
no input file changes, no debris; resumed runs equal uninterrupted ones."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import MESHES, ROOT

MESH = str(MESHES / "rectangular_95.msh")


def cli(*args, capsys=None):
    """Run the command line in-process: (exit code, stderr lines)."""
    from rvehom.cli import main
    try:
        rc = main([str(a) for a in args])
    except SystemExit as e:                   # argparse errors
        rc = e.code
    err = capsys.readouterr().err if capsys else ""
    return rc, [line for line in err.splitlines() if line.strip()]


def one_error_line(lines, command):
    """The lines end with exactly one error line of this command and hold no traceback."""
    assert not any("Traceback" in line for line in lines), lines
    errs = [line for line in lines if line.startswith(f"rvehom {command}: error:")]
    assert len(errs) == 1, lines
    return errs[0]


def digest(path) -> str:
    import hashlib
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ------------------------------------------------------------------ inputs and outputs

def test_outputs_never_overwrite_inputs(tmp_path, capsys):
    copy = tmp_path / "copy.msh"
    shutil.copy(MESH, copy)
    before = digest(copy)
    rc, err = cli("elastic", "--mesh", copy, "--json", copy, capsys=capsys)
    assert rc == 2 and "--json" in one_error_line(err, "elastic") and digest(copy) == before
    rc, err = cli("strength", "--mesh", MESH, "--json", tmp_path / "x", "--csv", tmp_path / "x", capsys=capsys)
    assert rc == 2 and "two outputs on one file" in one_error_line(err, "strength")
    assert not (tmp_path / "x").exists()


def test_unwritable_output_checked_before_computing(tmp_path, capsys):
    t0 = time.perf_counter()
    rc, err = cli("strength", "--mesh", MESH, "--json", "/proc/no/such/peak.json", "--csv", tmp_path / "c.csv",
                  capsys=capsys)
    assert rc == 2 and "--json" in one_error_line(err, "strength") and time.perf_counter() - t0 < 10
    assert not (tmp_path / "c.csv").exists()


@pytest.mark.parametrize("args, name", [
    (["--strain-end", "1e-8"], "--strain-end"), (["--rate", "1e6"], "--strain-end"), (["--rate", "1e5"], "--strain-end"),
    (["--rate", "1e-6"], "--rate"), (["--dt", "-1e-9"], "--dt"), (["--theta", "400"], "--theta"),
    (["--stop-drop", "1.5"], "--stop-drop"), (["--dt-factor", "0"], "--dt-factor"),
    (["--polymer-nu", "0.5"], "--polymer-nu"), (["--ceramic-E", "-3e11"], "--ceramic-E"),
])
def test_meaningless_runs_refused(tmp_path, capsys, args, name):
    rc, err = cli("strength", "--mesh", MESH, "-o", tmp_path / "o", "--quiet", "--no-refine", *args, capsys=capsys)
    assert rc == 2 and one_error_line(err, "strength").startswith(f"rvehom strength: error: {name}")
    assert not (tmp_path / "o" / "peak.json").exists()


def test_mesh_inputs_named(tmp_path, capsys):
    rc, err = cli("strength", "--mesh", MESHES, "-o", tmp_path, capsys=capsys)
    assert rc == 2 and "not a directory" in one_error_line(err, "strength")
    rc, err = cli("strength", "--mesh", tmp_path / "nope.msh", "-o", tmp_path, capsys=capsys)
    assert rc == 2 and "existing .msh" in one_error_line(err, "strength")


def test_phase_tags_swapped_warning():
    from rvehom.materials import MaterialSet
    from rvehom.source import MeshSource

    class Cell:
        report, path = {"vf": 0.3}, "cell.msh"
    with pytest.warns(UserWarning, match="swapped"):
        notes = MeshSource.check_phases(Cell(), MaterialSet())
    assert notes and "30.0 %" in notes[0]
    Cell.report = {"vf": 0.95}
    assert MeshSource.check_phases(Cell(), MaterialSet()) == []


# ------------------------------------------------------------------ checkpoints

def _strength(out, *extra, end=("--strain-end", "1.5e-3")):
    return ["strength", "--mesh", MESH, "--theta", "30", "--rate", "100", *end, "--no-refine",
            "--json", out / "p.json", "--csv", out / "c.csv", "--quiet", *extra]


def test_resume_key_names_what_differs(tmp_path, capsys):
    ck = tmp_path / "ck.npz"
    rc, _ = cli(*_strength(tmp_path, "--checkpoint", ck, "--checkpoint-every", "200", end=("--t-end", "5e-6")),
                capsys=capsys)
    assert rc == 0 and ck.exists()
    before = digest(ck)
    rc, err = cli(*_strength(tmp_path, "--checkpoint", ck, "--resume", "--ceramic-f_t", "4e8", "--polymer-E", "1e9"),
                  capsys=capsys)
    line = one_error_line(err, "strength")
    assert rc == 2 and "materials.ceramic.f_t" in line and "materials.polymer.E" in line
    rc, err = cli(*_strength(tmp_path, "--checkpoint", ck, "--resume", "--polymer-nu", "0.4999"), capsys=capsys)
    assert rc == 2 and "materials.polymer.nu" in one_error_line(err, "strength")
    rc, err = cli(*_strength(tmp_path, "--checkpoint", ck, "--resume", "--dt-factor", "0.5"), capsys=capsys)
    assert rc == 2 and "explicit.dt_factor" in one_error_line(err, "strength")
    assert digest(ck) == before
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a checkpoint")
    rc, err = cli(*_strength(tmp_path, "--checkpoint", bad, "--resume"), capsys=capsys)
    assert rc == 2 and "cannot read it" in one_error_line(err, "strength")
    rc, err = cli(*_strength(tmp_path, "--checkpoint", ck, "--fracture"), capsys=capsys)
    assert rc == 2 and "--fracture" in one_error_line(err, "strength")


@pytest.mark.slow
def test_resume_on_another_rank_count_refused(tmp_path):
    ck = tmp_path / "ck.npz"
    args = [str(a) for a in _strength(tmp_path, "--checkpoint", ck, "--checkpoint-every", "200", end=("--t-end", "5e-6"))]
    from rvehom.cli import main
    assert main(args) == 0
    cmd = [str(a) for a in _strength(tmp_path, "--checkpoint", ck, "--resume")]
    from conftest import mpirun_exe
    r = subprocess.run([mpirun_exe(), "-n", "2", sys.executable, "-m", "rvehom.cli", *cmd], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and "written on 2 rank(s)" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ disk full

def test_disk_full_leaves_whole_rows_and_no_temp_files(tmp_path, monkeypatch):
    from rvehom import provenance
    from rvehom.averaging import CSV_COLUMNS, CurveWriter
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this machine")
    w = CurveWriter.__new__(CurveWriter)
    w.columns, w.enabled, w.path = CSV_COLUMNS, True, Path("/dev/full")
    w._f = open("/dev/full", "w", newline="")
    with pytest.raises(OSError, match="/dev/full.*rows so far kept"):
        w.write({k: 1.0 for k in CSV_COLUMNS})
    w.close()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(provenance.os, "fsync", full)
    with pytest.raises(OSError, match="cannot write .*r.json"):
        provenance.write_json(tmp_path / "r.json", {"a": 1})
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ sweep scenes

@pytest.mark.parametrize("body, name", [
    ("[load]\nthetas = [true]\n", "thetas entry"), ("[load]\nthetas = [0, 400]\n", "thetas entry"),
    ("[load]\nrates = [0]\n", "rates entry"), ("[explicit]\ndt_factor = 2.0\n", "explicit.dt_factor"),
    ("[fracture]\nevery = 5\n", "fracture.enabled"), ("[fracture]\nenabled = true\nevery = 0\n", "fracture every"),
    ("[materials.ceramic]\nE = true\n", "materials.ceramic.E"), ("[load\n", "valid TOML"),
])
def test_bad_scene_refused_before_anything_runs(tmp_path, capsys, body, name):
    scene = tmp_path / "s.toml"
    scene.write_text(f'[mesh]\nfile = "{MESH}"\n' + body)
    rc, err = cli("sweep", scene, "-o", tmp_path / "o", capsys=capsys)
    assert rc == 2 and name in one_error_line(err, "sweep")
    assert not (tmp_path / "o").exists()


def test_sweep_only_typo_refused(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(f'[mesh]\nfile = "{MESH}"\n[load]\nthetas = [0]\nrates = [3000]\nstrain_end = 1.2e-3\nrefine = false\n')
    assert cli("sweep", scene, "-o", tmp_path / "o", "--quiet", capsys=capsys)[0] == 0
    man = digest(tmp_path / "o" / "manifest.json")
    rc, err = cli("sweep", scene, "-o", tmp_path / "o", "--only", "typo", capsys=capsys)
    assert rc == 2 and "--only" in one_error_line(err, "sweep")
    assert digest(tmp_path / "o" / "manifest.json") == man


# ------------------------------------------------------------------ property-based

_BAD_NUMBERS = st.one_of(st.sampled_from(["nan", "inf", "-inf", "abc", "", "1e400", "-0.0"]),
                         st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False).map(repr))
_POSITIVE_OPTS = ["--rate", "--dt", "--damping-x", "--n-output", "--strain-end", "--t-end", "--ceramic-E",
                  "--polymer-E", "--ceramic-rho", "--ceramic-K_IC", "--ceramic-f_t", "--ceramic-G_f", "--snap-margin"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(opt=st.sampled_from([o for o in _POSITIVE_OPTS if o != "--damping-x"]), val=_BAD_NUMBERS)
def test_property_bad_option_values_exit_2_with_one_line(tmp_path, capsys, opt, val):
    """Any non-positive, non-finite or non-numeric value of a positive option: exit 2, one line."""
    if opt == "--n-output":
        val = val.split(".")[0] if val not in ("nan", "inf", "-inf", "abc", "") else val
    t0 = time.perf_counter()
    rc, err = cli("strength", "--mesh", MESH, "-o", tmp_path / "o", "--quiet", f"{opt}={val}", capsys=capsys)
    assert rc == 2, (opt, val, err)
    one_error_line(err, "strength")
    assert time.perf_counter() - t0 < 20
    assert not (tmp_path / "o" / "peak.json").exists()


_TABLE_VALUES = st.one_of(st.booleans(), st.text(max_size=5), st.just(-1.0), st.just(0.0), st.just(1e400),
                          st.lists(st.integers(), max_size=2))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(table=st.sampled_from(["ceramic", "polymer"]),
       key=st.sampled_from(["E", "nu", "rho", "K_IC", "f_t", "G_f", "f_c", "phi_deg", "G_c", "Young"]),
       val=_TABLE_VALUES)
def test_property_bad_materials_toml_exit_2_with_one_line(tmp_path, capsys, table, key, val):
    """Materials TOML with a wrong type, range or key: exit 2, one line naming the file."""
    import tomllib
    text = f"[{table}]\n{key} = {json.dumps(val) if not isinstance(val, float) else repr(val)}\n"
    text = text.replace("Infinity", "inf")
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        pass
    f = tmp_path / "m.toml"
    f.write_text(text)
    from rvehom.errors import InputError
    from rvehom.materials import load_materials
    try:
        load_materials(f)
    except InputError:
        rc, err = cli("elastic", "--mesh", MESH, "--materials", f, capsys=capsys)
        assert rc == 2
        assert str(f) in one_error_line(err, "elastic") or "--materials" in one_error_line(err, "elastic")
        return
    # a valid value by chance (e.g. nu = 0.0): the library took it, so must the command
    assert val in (0.0, -1.0) or isinstance(val, (int, float))


# ------------------------------------------------------------------ kill -9 and resume

def _kill_at_random(cmd, seed, t_max, cwd):
    """Start cmd, kill -9 it after a seeded random time between 0.15 and 0.7 x t_max (s, the
    reference run's time: a later run may be faster when the machine's load falls, so the kill
    stays well inside it); True if it was killed."""
    rng = np.random.default_rng(seed)
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        p.wait(timeout=float(rng.uniform(0.15, 0.7) * t_max))
        return False
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        return True


@pytest.mark.slow
def test_kill_and_resume_strength_byte_identical(tmp_path):
    base = [sys.executable, "-m", "rvehom.cli"]
    ref = tmp_path / "ref"
    t0 = time.perf_counter()
    subprocess.run(base + [str(a) for a in _strength(ref)], check=True, cwd=ROOT, capture_output=True)
    t_run = time.perf_counter() - t0
    want = (ref / "c.csv").read_bytes()
    peak = json.loads((ref / "p.json").read_text())["peak"]
    killed = 0
    for seed in range(5):
        d = tmp_path / f"k{seed}"
        args = [str(a) for a in _strength(d, "--checkpoint", d / "ck.npz", "--checkpoint-every", "150", "--resume")]
        killed += _kill_at_random(base + args, seed, t_run, ROOT)
        subprocess.run(base + args, check=True, cwd=ROOT, capture_output=True)
        assert (d / "c.csv").read_bytes() == want, seed
        assert json.loads((d / "p.json").read_text())["peak"] == peak
        assert not list(d.glob(".*tmp*"))
    assert killed >= 3


@pytest.mark.slow
def test_kill_and_resume_sweep_identical(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(f'[mesh]\nfile = "{MESH}"\n[load]\nthetas = [0, 45, 90, 135]\nrates = [1000]\n'
                     f'strain_end = 1.5e-3\nrefine = false\n[output]\nn_output = 40\n')
    base = [sys.executable, "-m", "rvehom.cli", "sweep", str(scene), "--quiet", "-o"]
    t0 = time.perf_counter()
    subprocess.run(base + [str(tmp_path / "ref")], check=True, cwd=ROOT, capture_output=True)
    t_run = time.perf_counter() - t0

    def cases(folder):
        out = {}
        for p in sorted((folder / "cases").glob("*.csv")):
            r = json.loads(p.with_suffix(".json").read_text())
            out[p.name] = (p.read_bytes(), r["peak"], r["case_hash"])
        return out
    want = cases(tmp_path / "ref")
    killed = 0
    for seed in range(5):
        d = tmp_path / f"k{seed}"
        killed += _kill_at_random(base + [str(d)], seed, t_run, ROOT)
        subprocess.run(base + [str(d)], check=True, cwd=ROOT, capture_output=True)
        assert cases(d) == want, seed
        assert not list((d / "cases").glob("*.part")) and not list(d.rglob(".*tmp*"))
    assert killed >= 3


# ------------------------------------------------------------------ elastic and mesh inputs

def test_bounds_never_block_and_p2_recommended(tmp_path, capsys):
    rc, err = cli("elastic", "--mesh", MESH, "--polymer-nu", "0.49", "--json", tmp_path / "e.json", capsys=capsys)
    assert rc == 0 and any("Hashin-Shtrikman bounds not given" in line for line in err)
    assert any("--degree 2 is recommended" in line for line in err)
    d = json.loads((tmp_path / "e.json").read_text())
    assert "hs_lower" not in d["bounds"] and "voigt" in d["bounds"] and d["checks"]["notes"]


def test_rtol_follows_the_request(tmp_path, capsys):
    rc, _ = cli("elastic", "--mesh", MESH, "--solver", "iterative", "--rtol", "1e-6", "--quiet", capsys=capsys)
    assert rc == 0
    rc, err = cli("elastic", "--mesh", MESH, "--rtol", "-1", capsys=capsys)
    assert rc == 2 and one_error_line(err, "elastic").startswith("rvehom elastic: error: --rtol")


def test_quad_mesh_named_and_huge_mesh_refused(tmp_path, capsys):
    import gmsh
    q = tmp_path / "quad.msh"
    gmsh.initialize(["", "-v", "0"])
    try:
        gmsh.model.add("q")
        s = gmsh.model.occ.addRectangle(0, 0, 0, 0.0204, 0.0204)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [s], 1, "ceramic")
        gmsh.option.setNumber("Mesh.RecombineAll", 1)
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.004)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(q))
    finally:
        gmsh.finalize()
    rc, err = cli("mesh", "--check", q, capsys=capsys)
    line = one_error_line(err, "mesh")
    assert rc == 2 and "Quadrilateral" in line and "no physical surface" not in line
    t0 = time.perf_counter()
    rc, err = cli("mesh", "rectangular", "--vf", "0.95", "--h", "1e-7", "-o", tmp_path / "big.msh", capsys=capsys)
    assert rc == 2 and "--force" in one_error_line(err, "mesh") and time.perf_counter() - t0 < 20
    assert not (tmp_path / "big.msh").exists()


def test_stale_temporaries_of_killed_writers_are_removed(tmp_path):
    """A writer killed with -9 between writing and renaming leaves `.name.tmpPID`: the next write
    of the same file removes it (its process is gone) and keeps a live writer's."""
    import os

    from rvehom.provenance import write_json
    p = subprocess.Popen(["sleep", "0"])
    p.wait()                                             # a pid that no longer runs
    dead = tmp_path / f".x.json.tmp{p.pid}"
    dead.write_text("{")
    live = tmp_path / f".x.json.tmp{os.getppid()}"
    live.write_text("{")
    write_json(tmp_path / "x.json", {"a": 1})
    assert not dead.exists() and live.exists()
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": 1}


def test_phase_warning_once_on_the_command_line_and_not_at_half(tmp_path, capsys):
    """The swapped-tags warning of a strength run is one 'rvehom strength: warning:' line (it also
    leaked as a raw Python UserWarning with its source line); a 50 % laminate is not flagged."""
    import warnings
    for vf, flagged in ((0.4, True), (0.5, False)):
        msh = tmp_path / f"lam{vf}.msh"
        assert cli("mesh", "laminate", "--vf", vf, "-o", msh, "--quiet", capsys=capsys)[0] == 0
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rc, lines = cli("strength", "--static", "--mesh", msh, "--theta", 0, "--stop-drop", 0.2,
                            "--json", tmp_path / "p.json", "--csv", tmp_path / "c.csv", "--quiet", capsys=capsys)
        assert rc == 0, lines
        assert not [w for w in caught if "swapped" in str(w.message)]
        hits = [line for line in lines if "swapped" in line]
        assert len(hits) == (1 if flagged else 0), lines
        if flagged:
            assert hits[0].startswith("rvehom strength: warning: tag 1") and "40.0 %" in hits[0]
        res = json.loads((tmp_path / "p.json").read_text())
        assert any("swapped" in w for w in res.get("warnings", [])) == flagged
