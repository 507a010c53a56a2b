"""Speed against error of the 3D periodic elastic homogenisation (rvehom.elastic, six load cases).

    python bench/elastic3d.py [--levels 0.7,1,2,3,5.5] [--p2-levels 0.7,1,2] [--budget 900]
                              [--peer-python out/peer-venv/bin/python] [--write-results] [--quick]

Cell: rectangular bricks at vf 0.90 (joint t = 0.70 mm in a 20.4 mm cube), level f: polymer
element size h = t / f and ceramic size 6 h (HXT). Cases per level: P1 and P2 x {direct MUMPS,
iterative CG + GAMG (rtol: rvehom's 3D default, ITERATIVE_RTOL_3D)} x {1, 2} ranks, each in its own process (`mpirun -n R
python bench/elastic3d.py --worker ...`), as far as the time budget per case allows (a case
whose predicted time, from the previous level's growth, exceeds --budget is not run and is
listed as such). Timings are rvehom.elastic's (assembly incl. forms and P^T K P, solver
set-up, six solves, averages; mesh loading apart); memory is the sum over ranks of the peak
resident set size. Error: max |C - C_ref| / max |C_ref| against the P2 result on the finest
level solved with P2. The machine load (uptime) is recorded before and after every case.
--gamg-ab F compares rvehom's 3D GAMG setting (unsmoothed aggregation) with PETSc's default
smoothing in alternating runs on level F. With --peer-python, sfepy's periodic homogenisation (bench/sfepy_periodic3d.py, run by that
interpreter) is timed on the same meshes. Writes bench/elastic3d.json and, with
--write-results, the "## 3D elastic" section of bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CONFIG, VF = "rectangular", 0.90
#: CG rtol: None = rvehom's default (rvehom.elastic.default_rtol: ITERATIVE_RTOL_3D for 3D cells);
#: the 2026-12-16 run used 1e-8
RTOL = None
SECTION = "## 3D elastic"
#: direct (MUMPS) cases above this many dofs are refused: 329k P1 dofs took 5.0 GB (1 rank) and
#: 6.6 GB (2 ranks), 250k P2 dofs 7.0 / 9.8 GB; beyond it the fill-in passes the 8 GB goal and
#: would endanger the other jobs on the shared 23 GB machine (no swap)
MAX_DIRECT_DOFS = 600_000


def load_avg() -> str:
    """The 1/5/15-minute load averages of the machine."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def mesh_path(f: float, folder: Path) -> Path:
    """Build (once) the level-f mesh: h = joint / f, ceramic 6 h; returns its path."""
    from rvehom import geometry3d as g3
    p = folder / f"{CONFIG}_3d_{round(100 * VF)}_f{f:g}.msh"
    if not p.exists():
        h = g3.layout3d(CONFIG, VF).joint / f
        g3.build3d(CONFIG, VF, p, h=h, h_ceramic=min(6 * h, g3.SIDE / 4))
    return p


def worker(a) -> int:
    """One homogenisation in this (MPI) process; prints a JSON line on rank 0."""
    import resource

    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from rvehom import mesh as rmesh
    from rvehom.elastic import homogenise
    from rvehom.periodic import box_rve
    homogenise(box_rve((2, 2, 2), (0.01,) * 3), degree=a.degree, solver=a.solver)  # JIT warm-up
    t0 = time.perf_counter()
    rve = rmesh.load(a.worker)
    t_load = time.perf_counter() - t0
    comm = MPI.COMM_WORLD
    if a.solver == "direct":
        import dolfinx
        V = dolfinx.fem.functionspace(rve.mesh, ("Lagrange", a.degree, (3,)))
        n = 3 * V.dofmap.index_map.size_global
        if n > MAX_DIRECT_DOFS:
            if comm.rank == 0:
                print(f"refused: {n} dofs > {MAX_DIRECT_DOFS} for MUMPS (memory; see MAX_DIRECT_DOFS)",
                      file=sys.stderr, flush=True)
            return 1
    r = homogenise(rve, degree=a.degree, solver=a.solver, rtol=a.rtol)
    rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0)  # bytes (Linux: kB)
    if comm.rank == 0:
        print("RESULT " + json.dumps({"C": r.C.tolist(), "ndofs": r.ndofs, "ndofs_solved": r.ndofs_solved,
                                      "timings": r.timings, "load_s": t_load, "setup_s": r.checks.get("setup_s"),
                                      "iterations": r.checks.get("iterations"), "ranks": r.ranks,
                                      "rtol": r.inputs["options"]["rtol"],
                                      "energy_tol": r.inputs["options"].get("energy_tol"),
                                      "stages": r.checks.get("reduced_assembly_s"),
                                      "rss_bytes": rss, "cells": rve.report["cells"],
                                      "offrank_pairs": r.checks.get("n_offrank_pairs"),
                                      "mesh_cache": rve.report.get("cache"),
                                      "mesh_partition": rve.report.get("cache_partition")}), flush=True)
    return 0


def run_case(path: Path, degree: int, solver: str, ranks: int, timeout: float, petsc_options: str = "",
             script: Path | None = None, rtol: float | None = RTOL) -> dict:
    """Run one case in a fresh `mpirun -n ranks` process; the worker's result dict (or an error).
    script: another checkout's bench/elastic3d.py (its own rvehom), for a baseline."""
    exe = Path(sys.executable).parent / "mpirun"
    cmd = [str(exe), "-n", str(ranks), sys.executable, str(script or __file__), "--worker", str(path),
           "--degree", str(degree), "--solver", solver] + ([] if rtol is None else ["--rtol", str(rtol)])
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PETSC_OPTIONS=petsc_options)
    before = load_avg()
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s", "load_before": before, "load_after": load_avg()}
    wall = time.perf_counter() - t0
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        return {"error": (p.stderr or p.stdout)[-600:], "load_before": before, "load_after": load_avg()}
    return dict(json.loads(lines[-1][7:]), wall_s=wall, load_before=before, load_after=load_avg())


def run_peer(peer: str, path: Path, warm: Path, timeout: float) -> dict:
    """sfepy on the same mesh (bench/sfepy_periodic3d.py under the peer interpreter)."""
    out = path.with_suffix(".sfepy.json")
    from rvehom.materials import MaterialSet
    m = MaterialSet()
    cmd = [peer, str(ROOT / "bench" / "sfepy_periodic3d.py"), str(path), str(out), "--warmup", str(warm),
           "--ceramic", f"{m.ceramic.E},{m.ceramic.nu}", "--polymer", f"{m.polymer.E},{m.polymer.nu}"]
    before = load_avg()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                           env=dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1"))
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s", "load_before": before}
    if p.returncode != 0 or not out.exists():
        return {"error": p.stderr[-600:], "load_before": before}
    return dict(json.loads(out.read_text()), load_before=before, load_after=load_avg())


def gamg_ab(path: Path, f: float, repeats: int, timeout: float) -> list[dict]:
    """P1 iterative, 1 rank, alternating rvehom's 3D GAMG (unsmoothed aggregation) and PETSc's
    default (one smoothing step), so that both see the same machine load."""
    rows = []
    for _ in range(repeats):
        for name, opt in (("unsmoothed (rvehom 3D default)", ""),
                          ("smoothed (PETSc default)", "-rvehom_per_pc_gamg_agg_nsmooths 1")):
            r = run_case(path, 1, "iterative", 1, timeout, opt)
            rows.append(dict(r, variant=name, f=f))
            print(f"  GAMG {name}: {r.get('timings')}, set-up {r.get('setup_s')}, its {r.get('iterations')}", flush=True)
    return rows


def baseline_ab(path: Path, f: float, root: Path, rtol: float | None, repeats: int, timeout: float,
                keep_copies: bool = False) -> list[dict]:
    """P1 CG + GAMG, 2 ranks on level f: this checkout (its defaults) against the checkout at root
    (its bench/elastic3d.py and rvehom, CG rtol `rtol`; None: its default), alternating so that both
    see the same load. This checkout's binary mesh copies (rvehom.meshcache) are deleted first: its
    first run reads the .msh and writes them (cold), the later ones read them; one more run of this
    checkout closes the sequence. keep_copies: keep the existing copies (every run reads them; the
    baseline reads them too when its rvehom has the same copy format)."""
    for old in ([] if keep_copies else path.parent.glob(f"{path.name}.*.npz")):
        old.unlink()
    rows = []
    seq = [("this checkout", None, None), (f"baseline {root}", root / "bench" / "elastic3d.py", rtol)] * repeats
    for name, script, rt in seq + seq[:1]:
        r = run_case(path, 1, "iterative", 2, timeout, script=script, rtol=rt)
        rows.append(dict(r, variant=name, f=f, rtol=r.get("rtol", rt)))
        print(f"  {name}: load {r.get('load_s')} s ({r.get('mesh_cache')}), {r.get('timings')}, set-up {r.get('setup_s')}, "
              f"its {r.get('iterations')}, wall {r.get('wall_s')}, load avg {r.get('load_before')}", flush=True)
    return rows


def plane_strain_study(folder: Path, levels=(1, 2, 4, 8)) -> list[dict]:
    """The in-plane block of the 3D C* of z-prisms (rectangular 0.8, unstructured, periodic in z)
    against the 2D plane-strain C* on meshes of the same h (P1 and P2)."""
    import numpy as np

    import dolfinx_solver  # noqa: F401
    from rvehom import geometry, geometry3d as g3, mesh as rmesh
    from rvehom.elastic import homogenise
    lay = geometry.layout("rectangular", 0.8)
    rows = []
    for f in levels:
        h, hc = lay.strip / f, geometry.SIDE / (4 * f)
        s3 = g3.build_columns("rectangular", 0.8, folder / f"columns_f{f}.msh", height=0.002, h=h, h_ceramic=hc)
        s2 = geometry.build("rectangular", 0.8, folder / f"square_f{f}.msh", h=h, h_ceramic=hc)
        for deg in (1, 2):
            C3 = homogenise(rmesh.load(s3["path"]), degree=deg).C[np.ix_([0, 1, 5], [0, 1, 5])]
            C2 = homogenise(rmesh.load(s2["path"]), degree=deg).C
            rows.append({"f": f, "h": h, "degree": deg, "cells_3d": s3["cells"], "cells_2d": s2["cells"],
                         "C3": C3.tolist(), "C2": C2.tolist(), "diff": rel_err(C3, C2)})
            print(f"  plane strain f={f} P{deg}: 3D {s3['cells']} tets, 2D {s2['cells']} triangles, "
                  f"max rel diff {rows[-1]['diff']:.2e}", flush=True)
    return rows


def rel_err(C, ref) -> float:
    """max |C - ref| / max |ref| over the 6x6 entries."""
    import numpy as np
    C, ref = np.asarray(C, float), np.asarray(ref, float)
    return float(np.abs(C - ref).max() / np.abs(ref).max())


def predicted(prev: list[dict], ndofs: int) -> float | None:
    """Time (s) predicted for ndofs from the last two runs of a case kind (power law), else None."""
    ok = [r for r in prev if "timings" in r]
    if len(ok) < 2:
        return None if not ok else ok[-1]["timings"]["total_s"] * (ndofs / ok[-1]["ndofs"]) ** 1.5
    a, b = ok[-2], ok[-1]
    e = math.log(b["timings"]["total_s"] / a["timings"]["total_s"]) / math.log(b["ndofs"] / a["ndofs"])
    return b["timings"]["total_s"] * (ndofs / b["ndofs"]) ** max(e, 1.0)


def exponents(rows: list[dict]) -> dict:
    """Solve-time growth exponent d log(solve) / d log(N) between consecutive levels, per kind."""
    out = {}
    for kind in {(r["degree"], r["solver"], r["ranks"]) for r in rows}:
        ok = sorted((r for r in rows if (r["degree"], r["solver"], r["ranks"]) == kind and "timings" in r),
                    key=lambda r: r["ndofs"])
        out["P%d %s %d" % kind] = [
            (b["ndofs"], math.log(b["timings"]["solve_s"] / a["timings"]["solve_s"]) / math.log(b["ndofs"] / a["ndofs"]))
            for a, b in zip(ok, ok[1:])]
    return out


def table(rows: list[dict]) -> list[str]:
    """Markdown rows of every case."""
    lines = ["| level f | P | solver | ranks | dofs | error of C* | total s | assembly s | solver set-up s | "
             "solve s (set-up + 6 solves) | iterations | memory GB | load before / after |",
             "|" + "---|" * 13]
    for r in sorted(rows, key=lambda r: (r["degree"], r["solver"], r["ranks"], r["f"])):
        head = f"| {r['f']:g} | {r['degree']} | {r['solver']} | {r['ranks']} |"
        if "timings" not in r:
            msg = str(r.get("error", r.get("skipped", "?")))
            msg = msg[msg.find("refused"):] if "refused" in msg else msg
            lines.append(f"{head} {r.get('ndofs', '-')} | not run: {msg.splitlines()[0][:110]} "
                         f"| | | | | | | {r.get('load_before', '')} |")
            continue
        t = r["timings"]
        its = r["iterations"][0] if r["solver"] == "iterative" else "-"
        err = "ref" if r.get("is_ref") else f"{r['error_C']:.1e}" if "error_C" in r else "-"
        lines.append(f"{head} {r['ndofs']} | {err} | {t['total_s']:.1f} | {t['assemble_s']:.1f} | "
                     f"{r['setup_s']:.1f} | {t['solve_s']:.1f} | {its} | {r['rss_bytes'] / 1e9:.2f} | "
                     f"{r['load_before']} / {r['load_after']} |")
    return lines


def goal_lines(rows: list[dict]) -> list[str]:
    """The 1M-dof goal (<= 60 s, <= 8 GB, 2 cores) and the N^1.2 solve-time growth."""
    big = [r for r in rows if "timings" in r and r["ndofs"] >= 1e6]
    lines = []
    if not big:
        lines.append("- 1M-dof goal: no case with >= 1M dofs finished in this run.")
    for r in sorted(big, key=lambda r: r["timings"]["total_s"]):
        ok = r["timings"]["total_s"] <= 60 and r["rss_bytes"] <= 8e9
        lines.append(f"- {r['ndofs']} dofs, P{r['degree']} {r['solver']}, {r['ranks']} rank(s): total "
                     f"{r['timings']['total_s']:.1f} s, {r['rss_bytes'] / 1e9:.2f} GB (load {r['load_before']}) "
                     f"-> goal (<= 60 s, <= 8 GB) {'met' if ok else 'not met'}")
    for kind, ex in sorted(exponents(rows).items()):
        if ex:
            lines.append(f"- solve-time exponent {kind}: " + ", ".join(f"{e:.2f} (to {n} dofs)" for n, e in ex))
    return lines


def _rtol_text(rtol: float | None = RTOL) -> str:
    """The CG tolerance of the iterative cases of a run, as text (None: the library default)."""
    if rtol is not None:
        return f"{rtol:g}"
    from rvehom.elastic import ITERATIVE_RTOL_3D
    return f"{ITERATIVE_RTOL_3D:g} (rvehom's 3D default)"


def baseline_lines(data: dict) -> list[str]:
    """The before/after table of a --baseline run (data['baseline_ab'])."""
    lines = ["", "### Before/after (P1 CG + GAMG, 2 ranks, alternating runs, same mesh)", "",
             f"`{data.get('baseline_command', '')}`", "",
             "mesh read: rvehom.mesh.load (the .msh, or this checkout's binary copy: `cold` = first read, "
             "which writes it; `hit` = read from it); C* s: rvehom.elastic.homogenise (forms, assembly, "
             "P^T K P, set-up, six solves, averages); wall: the whole `mpirun` process (start-up, JIT "
             "warm-up, read, C*).", "",
             "| variant | dofs | CG stop (rtol or energy tol) | mesh read s | C* s | assembly s | set-up s | solve s (set-up + 6 solves) | "
             "iterations | wall s | C* vs first row | memory GB | load before / after |", "|" + "---|" * 13]
    ok = [r for r in data["baseline_ab"] if "timings" in r]
    for r in ok:
        t = r["timings"]
        tag = {"hit": " (hit)", "written": " (cold)"}.get(r.get("mesh_cache"), "")
        stop = f"energy {r['energy_tol']:g}" if r.get("energy_tol") else r.get("rtol", "?")
        lines.append(f"| {r['variant']}{tag} | {r['ndofs']} | {stop} | "
                         f"{r['load_s']:.1f} | {t['total_s']:.1f} | "
                         f"{t['assemble_s']:.1f} | {r['setup_s']:.1f} | {t['solve_s']:.1f} | {r['iterations'][0]} | "
                         f"{r.get('wall_s', float('nan')):.1f} | "
                         f"{rel_err(r['C'], ok[0]['C']):.1e} | {r['rss_bytes'] / 1e9:.2f} | "
                         f"{r['load_before']} / {r['load_after']} |")
    return lines


def sweep_lines(name: str, title: str, note: str, ref=None) -> list[str]:
    """The subsection of a saved level sweep bench/NAME (absent: none): its table and goals, the
    error of C* against ref when given, and its before/after table when it has one."""
    path = ROOT / "bench" / name
    if not path.exists():
        return []
    sw = json.loads(path.read_text())
    lines = ["", f"### {title}", "", f"`{sw['command']}` ({sw['created']}; bench/{name}). {note}", ""]
    if ref is not None:
        for r in sw["rows"]:
            if "C" in r:
                r["error_C"], r["is_ref"] = rel_err(r["C"], ref), False
    lines += table(sw["rows"]) + ["", "Goals (this run):"] + goal_lines(sw["rows"])
    if sw.get("baseline_ab"):
        lines += baseline_lines(sw)
    return lines


def section(data: dict) -> str:
    """The '## 3D elastic' section of bench/RESULTS.md."""
    m = data["machine"]
    lines = [SECTION, "",
             f"`{data['command']}` on {m.get('cpu', '?')} ({m.get('cpus')} cores), DOLFINx {m.get('dolfinx')}, "
             f"PETSc {m.get('petsc')}, {data['created']}. Cell: {CONFIG} bricks, vf {VF}, level f: h = joint/f, "
             f"ceramic 6 h. CG rtol {_rtol_text(data.get('inputs', {}).get('rtol'))}. Reference C*: {data['reference']}. The machine is shared by all "
             "engineers: the load averages before/after each case are in the table; compare cases of similar "
             "load, and ratios rather than absolute times.", ""]
    lines += table(data["rows"])
    lines += ["", "Goals:"] + goal_lines(data["rows"])
    if data.get("plane_strain"):
        lines += ["", "### 3D z-prisms against 2D plane strain (rectangular 0.8, h = strip/f, same h in both)", "",
                  f"`{data.get('plane_strain_command', '')}`", "",
                  "| f | P | tetrahedra | triangles | max rel. diff of the [11, 22, 12] block |", "|---|---|---|---|---|"]
        for r in data["plane_strain"]:
            lines.append(f"| {r['f']} | {r['degree']} | {r['cells_3d']} | {r['cells_2d']} | {r['diff']:.2e} |")
    if data.get("gamg_ab"):
        lines += ["", "### GAMG smoothing A/B (P1 iterative, 1 rank, alternating runs)", "",
                  "| variant | dofs | set-up s | solve s (set-up + 6 solves) | iterations | load |", "|---|---|---|---|---|---|"]
        for r in data["gamg_ab"]:
            if "timings" in r:
                lines.append(f"| {r['variant']} | {r['ndofs']} | {r['setup_s']:.2f} | {r['timings']['solve_s']:.1f} | "
                             f"{r['iterations'][0]} | {r['load_before']} |")
    ref = data.get("reference_C") or next((r["C"] for r in data["rows"] if r.get("is_ref")), None)
    lines += sweep_lines("elastic3d_cg.json", "P1 CG + GAMG with the 3D defaults (2 ranks), for the 1M-dof goal "
                         "and the exponent", "Error of C* against the reference above (P2, f = 1).", ref)
    lines += sweep_lines("elastic3d_cg_energy.json", "P1 CG + GAMG, reduced assembly and energy stop (2 ranks), "
                         "idle machine", "Nothing else ran on the machine (load averages in the table).")
    profiles = sorted((ROOT / "bench").glob("elastic3d_solver_f*.json"))
    if profiles:
        from elastic3d_solver import render
        lines += ["", "### Where the time goes; CG + GAMG variants on one assembled system", "",
                  "`bench/elastic3d_solver.py`: the stages of rvehom.elastic._run_periodic timed one by one (max "
                  "over ranks), then each variant's set-up and six solves on the same system, its C* against a "
                  "tight solve (algebraic error). Variants run one after the other: compare them at similar load.",
                  "", render([str(p) for p in profiles])]
    mread = ROOT / "bench" / "mesh_read.json"
    if mread.exists():
        from mesh_read import render as render_read
        lines += ["", "### Mesh reading: the .msh path by phase, and the binary copy (rvehom.meshcache)", "",
                  render_read(str(mread))]
    if data.get("baseline_ab"):
        lines += baseline_lines(data)
    if data.get("peer"):
        lines += ["", "### Peer (sfepy, same meshes, P1, one process, direct solver as sfepy chose)", "",
                  "| level f | dofs | max rel. diff of C* vs rvehom P1 | sfepy wall s | sfepy solver s | "
                  "rvehom P1 direct total s (1 rank) | load |", "|---|---|---|---|---|---|---|"]
        for p in data["peer"]:
            if "C" not in p:
                lines.append(f"| {p['f']:g} | - | not run: {p.get('error', '')[:80]} | | | | {p.get('load_before', '')} |")
                continue
            lines.append(f"| {p['f']:g} | {p['ndofs']} | {p['diff']:.1e} | {p['wall_s']:.1f} | {p['solve_s']:.1f} | "
                         f"{p['ours_s']:.1f} | {p['load_before']} |")
    return "\n".join(lines) + "\n\n"


def write_results_md(text: str, path: Path) -> None:
    """Replace (or append) the '## 3D elastic' section of RESULTS.md, keeping the others."""
    from rvehom.provenance import atomic_write_text
    old = path.read_text() if path.exists() else "# Benchmark results\n"
    start = old.find(SECTION + "\n")
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text
    else:
        nxt = old.find("\n## ", start + len(SECTION))
        new = old[:start] + text + ("" if nxt < 0 else old[nxt + 1:])
    atomic_write_text(path, new)


def main(argv=None) -> int:
    """Drive the cases, pick the reference, write JSON (and RESULTS.md)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--degree", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--solver", default="direct", help=argparse.SUPPRESS)
    p.add_argument("--rtol", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--levels", default="0.7,1,2,3,5.5", help="P1 levels f (h = joint/f)")
    p.add_argument("--p2-levels", default="0.7,1,2", help="P2 levels f")
    p.add_argument("--budget", type=float, default=900.0, help="largest predicted seconds per case")
    p.add_argument("--peer-python", default=None, help="a Python with sfepy: run the peer on the P1 levels")
    p.add_argument("--peer-levels", default="0.7,1,2", help="levels for the peer")
    p.add_argument("--kinds", default=None,
                   help="only these cases, e.g. 1:iterative:2,1:direct:1 (degree:solver:ranks)")
    p.add_argument("--out", default=str(ROOT / "bench" / "_work" / "elastic3d"))
    p.add_argument("--json", default=str(ROOT / "bench" / "elastic3d.json"))
    p.add_argument("--write-results", action="store_true")
    p.add_argument("--quick", action="store_true", help="levels 0.7,1 only (a smoke run)")
    p.add_argument("--add", action="store_true",
                   help="add this run's cases to the existing --json (e.g. one more level or case) instead of replacing it")
    p.add_argument("--render", action="store_true",
                   help="only (re)write the RESULTS.md section from --json (with --write-results)")
    p.add_argument("--plane-strain-json", default=None, metavar="FILE",
                   help="--render: take the plane-strain study from this JSON (a separate --plane-strain run)")
    p.add_argument("--plane-strain", action="store_true",
                   help="only the z-prism vs plane-strain study (prints its table, merges it into the JSON)")
    p.add_argument("--baseline", default=None, metavar="ROOT",
                   help="only: A/B this checkout's P1 CG (2 ranks) against the checkout at ROOT on level --baseline-level")
    p.add_argument("--baseline-level", type=float, default=4.7)
    p.add_argument("--repeats", type=int, default=2, help="--baseline: alternating rounds")
    p.add_argument("--baseline-rtol", type=float, default=None, help="the baseline's CG rtol (default: its own)")
    p.add_argument("--keep-copies", action="store_true",
                   help="--baseline: keep the binary mesh copies (no cold first read)")
    p.add_argument("--gamg-ab", type=float, default=None, metavar="F",
                   help="also compare the GAMG smoothing variants on level F (2 alternating repeats)")
    a = p.parse_args(argv)
    if a.worker:
        return worker(a)
    from rvehom.provenance import machine_info, write_json
    folder = Path(a.out)
    folder.mkdir(parents=True, exist_ok=True)
    if a.render:
        data = json.loads(Path(a.json).read_text())
        if a.plane_strain_json:
            ps = json.loads(Path(a.plane_strain_json).read_text())
            data["plane_strain"], data["plane_strain_command"] = ps["plane_strain"], ps.get("plane_strain_command")
            write_json(a.json, data)
        text = section(data)
        print(text)
        if a.write_results:
            write_results_md(text, ROOT / "bench" / "RESULTS.md")
        return 0
    if a.baseline:
        data = json.loads(Path(a.json).read_text())
        data["baseline_ab"] = baseline_ab(mesh_path(a.baseline_level, folder), a.baseline_level, Path(a.baseline),
                                          a.baseline_rtol, a.repeats, 3 * a.budget, a.keep_copies)
        data["baseline_command"] = " ".join(["python"] + sys.argv) + f"  ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})"
        write_json(a.json, data)
        if a.write_results:
            write_results_md(section(data), ROOT / "bench" / "RESULTS.md")
        return 0
    if a.plane_strain:
        data = json.loads(Path(a.json).read_text()) if Path(a.json).exists() else \
            {"rows": [], "machine": machine_info(), "command": "", "created": "", "reference": "none"}
        data["plane_strain"] = plane_strain_study(folder)
        data["plane_strain_command"] = " ".join(["python"] + sys.argv)
        write_json(a.json, data)
        if a.write_results and data["rows"]:
            write_results_md(section(data), ROOT / "bench" / "RESULTS.md")
        return 0
    p1 = [float(v) for v in ("0.7,1" if a.quick else a.levels).split(",") if v]
    p2 = [float(v) for v in ("0.7" if a.quick else a.p2_levels).split(",") if v]
    kinds = [(1, "direct", 1), (1, "direct", 2), (1, "iterative", 1), (1, "iterative", 2),
             (2, "direct", 1), (2, "direct", 2), (2, "iterative", 2)]
    if a.kinds:
        want = {(int(d), s, int(r)) for d, s, r in (k.split(":") for k in a.kinds.split(","))}
        kinds = [k for k in kinds if k in want]
    rows, done = [], {k: [] for k in kinds}
    for f in sorted(set(p1) | set(p2)):
        t0 = time.perf_counter()
        path = mesh_path(f, folder)
        print(f"mesh f={f:g}: {path.name} ({time.perf_counter() - t0:.0f} s)", flush=True)
        for kind in kinds:
            degree, solver, ranks = kind
            if f not in (p1 if degree == 1 else p2):
                continue
            size = next((r["ndofs"] for r in rows if r["f"] == f and r["degree"] == degree and "ndofs" in r), None)
            guess = predicted(done[kind], size) if size else None
            if done[kind] and "timings" not in done[kind][-1]:
                row = {"skipped": "the previous level of this kind did not finish"}
            elif guess is not None and guess > a.budget:
                row = {"skipped": f"predicted {guess:.0f} s > budget {a.budget:.0f} s", "ndofs": size}
            else:
                row = run_case(path, degree, solver, ranks, timeout=3 * a.budget)
            row.update(f=f, degree=degree, solver=solver, ranks=ranks, mesh=str(path))
            rows.append(row)
            done[kind].append(row)
            t = row.get("timings", {})
            print(f"  P{degree} {solver} {ranks} rank(s): {row.get('ndofs')} dofs, total {t.get('total_s', float('nan')):.1f} s"
                  f", its {row.get('iterations')}, {row.get('rss_bytes', 0) / 1e9:.2f} GB, load {row.get('load_before')}"
                  + ("" if t else f" [{str(row.get('error', row.get('skipped')))[:120]}]"), flush=True)
    p2_ok = [r for r in rows if r["degree"] == 2 and "C" in r]
    fmax = max(r["f"] for r in p2_ok) if p2_ok else None
    ref_rows = sorted((r for r in p2_ok if r["f"] == fmax),
                      key=lambda r: (r["solver"] != "direct", r["ranks"]))[:1]
    ref = ref_rows[0]["C"] if ref_rows else None
    for r in rows:
        if "C" in r and ref is not None:
            r["error_C"] = rel_err(r["C"], ref)
            r["is_ref"] = r in ref_rows
    peer = []
    if a.peer_python:
        warm = mesh_path(min(p1), folder)
        for f in [float(v) for v in a.peer_levels.split(",")]:
            ours = next((r for r in rows if r["f"] == f and r["degree"] == 1 and r["solver"] == "direct"
                         and r["ranks"] == 1 and "C" in r), None)
            q = run_peer(a.peer_python, mesh_path(f, folder), warm, timeout=3 * a.budget)
            q["f"] = f
            if "C" in q and ours:
                q.update(diff=rel_err(q["C"], ours["C"]), ndofs=ours["ndofs"], ours_s=ours["timings"]["total_s"])
            peer.append(q)
            print(f"  peer f={f:g}: {q.get('wall_s')} s, diff {q.get('diff')}", flush=True)
    ab = gamg_ab(mesh_path(a.gamg_ab, folder), a.gamg_ab, 2, 3 * a.budget) if a.gamg_ab else []
    if a.add and Path(a.json).exists():
        old = json.loads(Path(a.json).read_text())
        was_ref = [r for r in old["rows"] if r.get("is_ref")]
        old.setdefault("reference_C", was_ref[0]["C"] if was_ref else None)
        old.setdefault("reference_f", was_ref[0]["f"] if was_ref else None)
        rows = old["rows"] + rows
        peer, ab = old.get("peer", []) + peer, old.get("gamg_ab", []) + ab
        if ref is None or (old.get("reference_C") is not None and fmax is not None and fmax <= old.get("reference_f", -1)):
            ref, fmax, ref_rows = old.get("reference_C"), old.get("reference_f"), []
        for r in rows:
            if "C" in r and ref is not None:
                r["error_C"] = rel_err(r["C"], ref)
    data = {"rows": rows, "peer": peer, "gamg_ab": ab, "machine": machine_info(), "command": " ".join(["python"] + sys.argv),
            "created": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "reference": f"P2 at level f = {fmax:g} ({ref_rows[0]['solver']}, {ref_rows[0]['ndofs']} dofs)"
            if ref_rows else (old.get("reference", "none") if a.add and Path(a.json).exists() else "none (no P2 case finished)"),
            "reference_C": ref, "reference_f": fmax,
            "inputs": {"config": CONFIG, "vf": VF, "rtol": RTOL, "levels": p1, "p2_levels": p2,
                       "budget_s": a.budget}}
    write_json(a.json, data)
    text = section(data)
    print(text)
    if a.write_results:
        write_results_md(text, ROOT / "bench" / "RESULTS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
