"""Quasi-static strength path (rvehom.static): the measured tables of docs/static.md.

    python bench/static_strength.py compare [--angles 0 45 135 315] [--rate 10] [--mesh M]
        static vs explicit at --rate on --mesh (default meshes/rectangular_95.msh; both refined by
        rvehom.refine, the default of strength runs): wall time of each, their ratio, peak
        difference. Each angle's static run twice: cold (rvehom.static's shared set-up cleared:
        refinement, gather, factorisation, C* paid by this run) and then with the set-up shared
        (as a sweep's or `surface`'s later angles run: the mesh, the factorisation and C* reused;
        the cold run's Woodbury columns are dropped first, so none of this angle's own is reused):
        both walls recorded
    mpirun -n 2 python bench/static_strength.py surface [--angles ...] [--mesh M]
        the paper's 19-angle static surface on that mesh, cases spread over the ranks (one rank
        per case: the static path runs on one rank), total wall time
    python bench/static_strength.py objectivity [--h 2.8e-4 1.4e-4 0.7e-4] [--angles 0 90]
            [--mesh meshes/rectangular_95.msh] [--refine-h auto] [--stop-drop 0.5] [--section S] [--progress]
            [--max-steps N]
        95 % rectangular cells generated at those ceramic sizes (and the --mesh files), each run with
        that --refine-h: static peak, dissipated energy, measured crack length, dissipation /
        (G_f x crack length), the refinement (cells, rounds, mode) and the spread of the peaks
    python bench/static_strength.py steps [--mesh M] [--theta 0] [--shares 1 0.04 0.01 0.0025]
            [--refine-h auto] [--refine-mode local] [--section S]
        the static peak against the largest control share of a load step while the stress rises
        (rvehom.static.PRE_PEAK_SHARE; 1 was the behaviour before 2026-12-24)

    python bench/static_strength.py law-kernels [--angles 0 45 135 315] [--repeat 3] [--mesh M]
        the static path with the numpy law (CellLaw.update) against the compiled law
        (fused.law_update), interleaved in one process: fastest wall of each, ratio, same curve

    python bench/static_strength.py explicit-check [--angles 0 45 90] [--rate 10] [--meshes M ...]
        static against explicit on every committed mesh x angles: the explicit peak and the static
        peaks of both stop rules (STOP_RULE "stress", the default, and "envelope"), read from one
        static curve

    python bench/static_strength.py meshes [--angles 0 45 90 135 200] [--solver reduced] [--section S]
        every committed mesh (meshes/*.msh) x those angles in this process (the set-up shared across
        one mesh's angles, as a sweep does), default refinement and stop drop 0.5: exit status,
        peak, steps, energy errors, wall; the total wall
    --solver (surface, meshes): reduced (the default of rvehom.static: Method 3c), whole-mesh
        (REDUCED_NEWTON and COLUMN_BATCH off: the solver before 2026-12-24) or
        whole-mesh-batched (only the Woodbury columns' round-off differs from whole-mesh)

Every mode appends its rows to bench/static_strength.json (section per mode) with the
machine, the load average before and after each run, and the command. Timings: wall clock
on this machine (2 cores shared by several sessions: read the load column).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

# one BLAS thread per process, as the rvehom command sets it (rvehom/cli.py): with OpenBLAS worker
# threads the static path ran 8.5x slower on the shared 2-core machine (theta 0: 94 s against 11 s
# at load 5, this session); the explicit runs get the same setting
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import dolfinx_solver  # noqa: F401
import numpy as np
from mpi4py import MPI

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rvehom.errors import InputError, SimulationError  # noqa: E402
from rvehom.commands.options import length_or_auto  # noqa: E402
from rvehom.loading import PAPER_ANGLES_DEG  # noqa: E402
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.provenance import machine_info, write_json  # noqa: E402
from rvehom.source import MeshSource  # noqa: E402
from rvehom.strength import StrengthParams, run_strength  # noqa: E402

OUT = ROOT / "bench" / "static_strength.json"
MESH = ROOT / "meshes" / "rectangular_95.msh"


def load() -> float:
    return os.getloadavg()[0]


def one(rve, params, tmp, progress: bool = False):
    """(result dict or error text, wall s, load before, load after) of one strength run; the
    result carries bench_cpu_s, the process CPU time of the run (less sensitive than the wall to
    the other sessions' load on the shared cores). progress: the static path's progress line."""
    l0, t0, c0 = load(), time.perf_counter(), time.process_time()
    try:
        r = run_strength(rve, MaterialSet(), params, Path(tmp) / "c.csv", force=True, progress=progress).result
        r["bench_cpu_s"] = time.process_time() - c0
    except (InputError, SimulationError) as e:
        r = f"{type(e).__name__}: {e}"
    return r, time.perf_counter() - t0, l0, load()


def _cpu(r) -> float:
    return r["bench_cpu_s"] if isinstance(r, dict) else float("nan")


def summary(r):
    if isinstance(r, str):
        return {"error": r[:300]}
    keep = ("peak", "method", "steps", "solves", "energy_balance_error", "energy_balance_error_max",
            "dissipated_end", "crack_length", "crack_length_damaged", "post_peak_drop", "peak_found",
            "damaged_cells", "iterations", "factorisations", "cg_iterations", "linear_solver", "elastic_solves",
            "woodbury_cells", "cg_fallback_solves", "timings", "newton_steps", "newton_iterations",
            "newton_fallbacks", "secant_iterations", "newton_dampings", "energy_balance_error_end",
            "setup_reused", "woodbury_cells_reused", "woodbury_refinements", "bench_cpu_s")
    return {k: r.get(k) for k in keep}


def save(mode, rows, extra=None):
    if MPI.COMM_WORLD.rank:
        return
    d = json.loads(OUT.read_text()) if OUT.exists() else {}
    d[mode] = {"command": " ".join(sys.argv), "machine": machine_info(), "ranks": MPI.COMM_WORLD.size,
               "rows": rows, **(extra or {})}
    write_json(OUT, d)


def compare(args):
    from rvehom import fused, static
    # the compiled kernels (the explicit step's and the static path's law) load once per process:
    # before any timed run, so the first (cold static) run does not pay the explicit kernels' load
    fused.available()
    mesh = Path(args.mesh)
    rve = MeshSource(file=str(mesh)).load(MPI.COMM_SELF)
    rows = []
    known = {}
    if args.explicit_from:                  # the explicit rows of an earlier section (same rate, stop drop, mesh)
        sec = json.loads(OUT.read_text())[args.explicit_from]
        if (sec.get("rate"), sec.get("stop_drop"), sec.get("mesh")) != (args.rate, args.stop_drop, _rel(mesh)):
            raise SystemExit(f"--explicit-from {args.explicit_from}: rate {sec.get('rate')}, stop drop "
                             f"{sec.get('stop_drop')}, mesh {sec.get('mesh')}: not this run's")
        known = {r["theta_deg"]: r for r in sec["rows"]}
    with tempfile.TemporaryDirectory() as tmp:
        for th in args.angles:
            sp = StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop, popin=args.popin)
            getattr(static, "_SHARED", {}).clear()        # cold: this run pays the whole set-up
            rc, wc, lc0, lc1 = one(rve, sp, tmp)
            for sh in getattr(static, "_SHARED", {}).values():
                sh.factor._cols.clear()                   # not this angle's own Woodbury columns
            rs, ws, ls0, ls1 = one(rve, sp, tmp)          # the set-up shared (a sweep's later angles)
            if th in known:                       # the explicit run of an earlier section: its wall and CPU
                k = known[th]
                re, we, le0, le1 = dict(k["explicit"]), k["explicit_wall_s"], *k["explicit_load"]   # (its bench_cpu_s)
            else:
                re, we, le0, le1 = one(rve, StrengthParams(theta_deg=th, rate=args.rate, stop_drop=args.stop_drop),
                                       tmp)
            row = {"theta_deg": th, "static": summary(rs), "static_wall_s": ws, "static_load": [ls0, ls1],
                   "static_cold": summary(rc), "static_cold_wall_s": wc, "static_cold_load": [lc0, lc1],
                   "explicit": summary(re), "explicit_wall_s": we, "explicit_load": [le0, le1],
                   "wall_ratio_explicit_over_static": we / ws, "wall_ratio_explicit_over_static_cold": we / wc,
                   "cpu_ratio_explicit_over_static": _cpu(re) / _cpu(rs), "cpu_ratio_explicit_over_static_cold":
                       _cpu(re) / _cpu(rc),
                   "static_same_as_cold": (not isinstance(rs, str) and not isinstance(rc, str)
                                           and all(rs[k] == rc[k] for k in ("peak", "dissipated_end", "steps", "solves")))}
            if not isinstance(rs, str) and not isinstance(re, str):
                row["peak_sig11_diff_rel"] = rs["peak"]["sig11"] / re["peak"]["sig11"] - 1
                row["peak_sig22_diff_rel"] = rs["peak"]["sig22"] / re["peak"]["sig22"] - 1 \
                    if abs(re["peak"]["sig22"]) > 1e6 else None
            if th in known:
                row["explicit_from_section"] = args.explicit_from
            rs_ = rs if isinstance(rs, dict) else {}
            row["peak_source"] = rs_.get("peak_source")
            row["popin_checks"] = [{k: c[k] for k in ("outcome", "row", "steps", "wall_s")}
                                   for c in (rs_.get("popin") or {}).get("checks", [])]
            rows.append(row)
            print(json.dumps({k: row[k] for k in row if k not in ("static", "explicit", "static_cold")}), flush=True)
            save(args.section, rows, {"stop_drop": args.stop_drop, "rate": args.rate, "mesh": _rel(mesh),
                                      "popin": args.popin, "explicit_from": args.explicit_from})


def _rel(p: Path) -> str:
    p = p.resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


SOLVERS = {"reduced": {"REDUCED_NEWTON": True, "COLUMN_BATCH": True},
           "whole-mesh": {"REDUCED_NEWTON": False, "COLUMN_BATCH": False},
           "whole-mesh-batched": {"REDUCED_NEWTON": False, "COLUMN_BATCH": True}}


def use_solver(name: str) -> dict:
    """Set rvehom.static's solver switches for --solver name; returns them (for the JSON)."""
    from rvehom import static
    for k, v in SOLVERS[name].items():
        setattr(static, k, v)
    return {"solver": name, **SOLVERS[name]}


def meshes(args):
    from rvehom import static
    extra = use_solver(args.solver)
    rows = []
    t0, l0 = time.perf_counter(), load()
    with tempfile.TemporaryDirectory() as tmp:
        for mesh in sorted((ROOT / "meshes").glob("*.msh")):
            static._SHARED.clear()
            rve = MeshSource(file=str(mesh)).load(MPI.COMM_SELF)
            for th in args.angles:
                r, w, a, b = one(rve, StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop), tmp)
                row = {"mesh": _rel(mesh), "theta_deg": th, "wall_s": w, "load": [a, b], **summary(r)}
                rows.append(row)
                pk = row.get("peak") or {}
                print(f"{mesh.stem} {th:g}: {w:.1f} s, peak sig11 {pk.get('sig11', float('nan')) / 1e6:.2f} MPa, "
                      f"steps {row.get('steps')}, error {row.get('error', 'none')}", flush=True)
    total = time.perf_counter() - t0
    print(f"{len(rows)} cases, {args.solver}: {total:.1f} s, {sum('error' in r for r in rows)} errors")
    save(args.section, rows, {**extra, "stop_drop": args.stop_drop, "total_wall_s": total, "load_start": l0,
                              "load_end": load()})


def law_kernels(args):
    """The static path with the numpy law against the compiled law (fused.law_update), in this
    process, interleaved: per angle `--repeat` pairs, each run with the set-up shared and no cached
    Woodbury columns (each run solves its own); the fastest wall of each, their ratio, and whether
    the two curves are byte-identical."""
    import dataclasses

    from rvehom import static
    mesh = Path(args.mesh)
    rve = MeshSource(file=str(mesh)).load(MPI.COMM_SELF)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        def run(th, kernel):
            sp = StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop)
            sp = dataclasses.replace(sp, explicit=dataclasses.replace(sp.explicit, kernel=kernel))
            for sh in static._SHARED.values():
                if sh.factor is not None:
                    sh.factor._cols.clear()
            csv = Path(tmp) / f"{kernel}.csv"
            l0, t0 = load(), time.perf_counter()
            r = run_strength(rve, MaterialSet(), sp, csv, force=True).result
            return r, time.perf_counter() - t0, l0, csv.read_bytes()
        run(args.angles[0], "compiled")                   # set-up, compilation or cache load: not timed
        for th in args.angles:
            best = {}
            for _ in range(args.repeat):
                for kernel in ("numpy", "compiled"):
                    r, w, l0, curve = run(th, kernel)
                    if kernel not in best or w < best[kernel][1]:
                        best[kernel] = (r, w, l0, curve)
            (rn, wn, ln, cn), (rc, wc, lc, cc) = best["numpy"], best["compiled"]
            row = {"theta_deg": th, "numpy_wall_s": wn, "compiled_wall_s": wc, "ratio_numpy_over_compiled": wn / wc,
                   "load": [ln, lc], "same_curve": cn == cc, "law_kernel": rc["model"]["law_kernel"],
                   "steps": rc["steps"], "peak": rc["peak"], "woodbury_cells": rc.get("woodbury_cells"),
                   "timings_compiled": rc.get("timings"), "timings_numpy": rn.get("timings")}
            rows.append(row)
            print(f"theta {th:g}: numpy {wn:.3f} s, compiled {wc:.3f} s: {wn / wc:.2f}x, same curve {cn == cc}",
                  flush=True)
    save(args.section, rows, {"mesh": _rel(mesh), "stop_drop": args.stop_drop, "repeat": args.repeat})


def explicit_check(args):
    """Static against explicit (--rate, default 10 1/s) on every committed mesh x --angles, both at
    stop drop --stop-drop, default refinement, one process. The static run's own peak (with the
    pop-in continuations of rvehom.popin) and, from the same curve, the peak without them
    (rvehom.static.static_peak's POPIN_FALL rule: the checks do not change the curve), both
    against the explicit one; the continuations' outcomes and wall time."""
    from rvehom import static
    from rvehom.averaging import loading_measure, read_curve
    rows = []
    meshes = sorted((ROOT / "meshes").glob("*.msh")) if not args.meshes else [Path(m) for m in args.meshes]
    known = {}
    if args.explicit_from:                  # the explicit rows of an earlier section (same rate and stop drop)
        sec = json.loads(OUT.read_text())[args.explicit_from]
        if (sec.get("rate"), sec.get("stop_drop")) != (args.rate, args.stop_drop):
            raise SystemExit(f"--explicit-from {args.explicit_from}: rate {sec.get('rate')}, stop drop "
                             f"{sec.get('stop_drop')}, not {args.rate}, {args.stop_drop}")
        known = {(r["mesh"], r["theta_deg"]): r["explicit"] for r in sec["rows"]}
    if args.pre_peak_share is not None:
        static.PRE_PEAK_SHARE = args.pre_peak_share
    with tempfile.TemporaryDirectory() as tmp:
        for mesh in meshes:
            static._SHARED.clear()
            rve = MeshSource(file=str(mesh)).load(MPI.COMM_SELF)
            for th in args.angles:
                row = {"mesh": _rel(mesh), "theta_deg": th}
                if (row["mesh"], th) in known:
                    row["explicit"] = dict(known[(row["mesh"], th)], from_section=args.explicit_from)
                for kind in ("static", "explicit"):
                    if kind in row:
                        continue
                    sp = StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop, popin=args.popin) \
                        if kind == "static" \
                        else StrengthParams(theta_deg=th, rate=args.rate, stop_drop=args.stop_drop)
                    r, w, a, b = one(rve, sp, tmp)
                    if isinstance(r, str):
                        row[kind] = {"error": r[:300]}
                        continue
                    d = np.asarray(r["direction"], float)
                    out = {"peak": float(loading_measure([r["peak"]], d)[0]), "peak_found": r["peak_found"],
                           "damaged_cells": r["damaged_cells"], "wall_s": w, "load": [a, b]}
                    if kind == "static":              # the peak without the pop-in checks, same curve
                        cols = read_curve(Path(tmp) / "c.csv")
                        curve = [dict(zip(cols, v)) for v in zip(*cols.values())]
                        out["peak_no_popin_check"] = static.static_peak(curve, d)[0]["measure"]
                        out["peak_source"] = r["peak_source"]
                        out["popin_checks"] = [{k: c[k] for k in ("outcome", "row", "steps", "time_units", "wall_s",
                                                                    "stress_max_Pa")} for c in r["popin"]["checks"]]
                        out["path_s"] = r["timings"]["path_s"]
                    row[kind] = out
                e, st = row.get("explicit", {}).get("peak"), row.get("static", {})
                if e and st.get("peak"):
                    row["diff_rel"] = st["peak"] / e - 1.0
                    row["no_popin_check_diff_rel"] = st["peak_no_popin_check"] / e - 1.0
                rows.append(row)
                print(f"{mesh.stem} {th:g}: explicit {(e or float('nan')) / 1e6:.1f} MPa, static "
                      f"{100 * row.get('diff_rel', float('nan')):+.2f} % (without the pop-in checks "
                      f"{100 * row.get('no_popin_check_diff_rel', float('nan')):+.2f} %), checks "
                      f"{[(c['outcome'], round(c['wall_s'], 2)) for c in st.get('popin_checks', [])]}", flush=True)
                save(args.section, rows, {"rate": args.rate, "stop_drop": args.stop_drop,
                                          "pre_peak_share": static.PRE_PEAK_SHARE, "popin": args.popin})


def surface(args):
    extra = use_solver(args.solver)
    world = MPI.COMM_WORLD
    mesh = Path(args.mesh)
    rve = MeshSource(file=str(mesh)).load(MPI.COMM_SELF)
    mine = [th for i, th in enumerate(args.angles) if i % world.size == world.rank]
    world.barrier()
    t0, l0 = time.perf_counter(), load()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for th in mine:
            r, w, a, b = one(rve, StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop), tmp)
            rows.append({"theta_deg": th, "wall_s": w, "load": [a, b], "stop_drop": args.stop_drop, **summary(r)})
            print(f"rank {world.rank} theta {th}: {w:.1f} s", {k: rows[-1].get(k) for k in (
                "steps", "solves", "newton_steps", "newton_fallbacks", "secant_iterations", "woodbury_cells")},
                flush=True)
    world.barrier()
    total = time.perf_counter() - t0
    gathered = world.gather(rows, root=0)                  # collective: every rank takes part
    allrows = sorted(sum(gathered, []), key=lambda r: r["theta_deg"]) if world.rank == 0 else []
    if world.rank == 0:
        print(f"{len(args.angles)} angles on {world.size} rank(s): {total:.1f} s (load {l0:.1f} -> {load():.1f})")
    save(args.section, allrows, {**extra, "stop_drop": args.stop_drop, "total_wall_s": total, "load_start": l0,
                                 "load_end": load(), "mesh": _rel(mesh)})


def objectivity(args):
    from rvehom import static
    if args.max_steps:
        static.MAX_STEPS = args.max_steps              # a run's first load steps only (the rest of its path)
    refine_h = None if args.refine_h == "none" else length_or_auto(args.refine_h)
    sources = [(f"generated h_ceramic {h:g} m", h, dict(config="rectangular", vf=0.95, h=h, h_ceramic=h))
               for h in args.h]
    sources += [(_rel(Path(m)), None, dict(file=str(m))) for m in args.mesh]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, h, src in sources:
            t0 = time.perf_counter()
            rve = MeshSource(**src).load(MPI.COMM_SELF)
            t_mesh = time.perf_counter() - t0
            cells = int(rve.mesh.topology.index_map(2).size_global)
            G_f = MaterialSet().ceramic.G_f
            for th in args.angles:
                r, w, a, b = one(rve, StrengthParams(theta_deg=th, static=True, stop_drop=args.stop_drop,
                                                     refine_h=refine_h), tmp, progress=args.progress)
                row = {"mesh": name, "h_ceramic": h, "cells": cells, "mesh_s": t_mesh, "theta_deg": th,
                       "refine_h": refine_h, "stop_drop": args.stop_drop, "wall_s": w, "load": [a, b], **summary(r)}
                if not isinstance(r, str):
                    ref = r.get("refinement", {})
                    row["refinement"] = {k: ref.get(k) for k in ("cells_after", "rounds", "mode", "band_spread", "band_limit",
                                                                 "band_width_max_after", "min_angle_after_deg")}
                    if r["crack_length"] > 0:
                        row["dissipated_over_Gf_crack"] = r["dissipated_end"] / (G_f * r["crack_length"])
                rows.append(row)
                print(json.dumps({k: row.get(k) for k in ("mesh", "cells", "theta_deg", "wall_s", "peak",
                                                           "dissipated_end", "crack_length",
                                                           "dissipated_over_Gf_crack", "error")}), flush=True)
                save(args.section, rows)
    ok = [r for r in rows if "error" not in r and r.get("peak")]
    for th in args.angles:
        p = [r["peak"]["sig11"] if th % 180 == 0 else r["peak"]["sig22"] for r in ok if r["theta_deg"] == th]
        if len(p) > 1:
            spread = (max(p) - min(p)) / min(p)
            print(f"theta {th:g}: peaks {', '.join(f'{v / 1e6:.2f}' for v in p)} MPa, spread {100 * spread:.2f} %")
            save(args.section, rows, {f"peak_spread_theta_{th:g}": spread})


def steps(args):
    """The peak against the largest load-step share while the stress rises (static.PRE_PEAK_SHARE)."""
    from rvehom import static
    rve = MeshSource(file=str(args.mesh)).load(MPI.COMM_SELF)
    refine_h = None if args.refine_h == "none" else length_or_auto(args.refine_h)
    keep = static.PRE_PEAK_SHARE, static.MIN_SHARE
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for share in args.shares:
                static.PRE_PEAK_SHARE = share
                static.MIN_SHARE = min(keep[1], share)
                r, w, a, b = one(rve, StrengthParams(theta_deg=args.theta, static=True, stop_drop=args.stop_drop,
                                                     refine_h=refine_h, refine_mode=args.refine_mode), tmp)
                row = {"mesh": _rel(Path(args.mesh)), "theta_deg": args.theta, "pre_peak_share": share,
                       "min_share": static.MIN_SHARE, "refine_h": refine_h, "refine_mode": args.refine_mode,
                       "wall_s": w, "load": [a, b], **summary(r)}
                if not isinstance(r, str):
                    row["cells"] = r.get("refinement", {}).get("cells_after")
                rows.append(row)
                print(json.dumps({k: row.get(k) for k in ("pre_peak_share", "wall_s", "peak", "steps", "solves",
                                                           "error")}), flush=True)
                save(args.section, rows)
    finally:
        static.PRE_PEAK_SHARE, static.MIN_SHARE = keep


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("compare")
    c.add_argument("--angles", type=float, nargs="+", default=[0, 45, 135, 315])
    c.add_argument("--rate", type=float, default=10.0)
    c.add_argument("--stop-drop", type=float, default=0.8, help="envelope drop that ends both runs")
    c.add_argument("--section", default="compare", help="JSON section to write (default compare)")
    c.add_argument("--mesh", default=str(MESH), help="the cell's mesh file (default meshes/rectangular_95.msh)")
    c.add_argument("--popin", default="stretch", choices=["stretch", "always", "reload", "off"],
                   help="the static runs' continuations (default stretch, the package's)")
    c.add_argument("--explicit-from", default=None, metavar="SECTION",
                   help="take the explicit runs (peaks, wall and CPU time) from this earlier section; the "
                        "ratios then compare runs of two sessions (said in the section)")
    s = sub.add_parser("surface")
    s.add_argument("--angles", type=float, nargs="+", default=list(PAPER_ANGLES_DEG))
    s.add_argument("--stop-drop", type=float, default=0.8,
                   help="envelope drop that ends each run (a yield surface needs the peaks only: 0.5 is enough)")
    s.add_argument("--section", default="surface", help="JSON section to write (default surface)")
    s.add_argument("--mesh", default=str(MESH), help="the cell's mesh file (default meshes/rectangular_95.msh)")
    s.add_argument("--solver", default="reduced", choices=sorted(SOLVERS))
    g = sub.add_parser("meshes")
    g.add_argument("--angles", type=float, nargs="+", default=[0, 45, 90, 135, 200])
    g.add_argument("--stop-drop", type=float, default=0.5)
    g.add_argument("--solver", default="reduced", choices=sorted(SOLVERS))
    g.add_argument("--section", default="meshes", help="JSON section to write (default meshes)")
    k = sub.add_parser("law-kernels")
    k.add_argument("--angles", type=float, nargs="+", default=[0, 45, 135, 315])
    k.add_argument("--stop-drop", type=float, default=0.5)
    k.add_argument("--repeat", type=int, default=3)
    k.add_argument("--mesh", default=str(MESH), help="the cell's mesh file (default meshes/rectangular_95.msh)")
    k.add_argument("--section", default="law_kernels", help="JSON section to write (default law_kernels)")
    x = sub.add_parser("explicit-check")
    x.add_argument("--angles", type=float, nargs="+", default=[0, 45, 90])
    x.add_argument("--rate", type=float, default=10.0)
    x.add_argument("--stop-drop", type=float, default=0.5)
    x.add_argument("--meshes", nargs="*", default=[], help="mesh files (default: every meshes/*.msh)")
    x.add_argument("--section", default="explicit_check", help="JSON section to write (default explicit_check)")
    x.add_argument("--explicit-from", default=None, metavar="SECTION",
                   help="take the explicit rows from this earlier section (the explicit path is unchanged)")
    x.add_argument("--pre-peak-share", type=float, default=None,
                   help="rvehom.static.PRE_PEAK_SHARE for the static runs (default: the package's)")
    x.add_argument("--popin", default="stretch", choices=["stretch", "always", "reload", "off"],
                   help="the static runs' continuations (default stretch, the package's)")
    o = sub.add_parser("objectivity")
    o.add_argument("--h", type=float, nargs="+", default=[2.8e-4, 1.4e-4, 0.7e-4])
    o.add_argument("--angles", type=float, nargs="+", default=[0, 90])
    o.add_argument("--mesh", nargs="*", default=[], help="mesh files to add (e.g. meshes/rectangular_95.msh)")
    o.add_argument("--refine-h", default="none", help='the runs\' --refine-h: "auto", a length (m) or "none"')
    o.add_argument("--stop-drop", type=float, default=0.8)
    o.add_argument("--section", default="objectivity", help="JSON section to write (default objectivity)")
    o.add_argument("--progress", action="store_true", help="the static path's progress line on stderr")
    o.add_argument("--max-steps", type=int, default=0, help="end each static run after this many load steps (0: no limit)")
    t = sub.add_parser("steps")
    t.add_argument("--mesh", default=str(MESH))
    t.add_argument("--theta", type=float, default=0.0)
    t.add_argument("--shares", type=float, nargs="+", default=[1.0, 0.04, 0.01, 0.0025])
    t.add_argument("--refine-h", default="none", help='"auto", a length (m) or "none"')
    t.add_argument("--refine-mode", default="auto", choices=["auto", "local", "uniform"])
    t.add_argument("--stop-drop", type=float, default=0.5)
    t.add_argument("--section", default="steps", help="JSON section to write (default steps)")
    args = ap.parse_args()
    {"compare": compare, "surface": surface, "objectivity": objectivity, "steps": steps, "meshes": meshes,
     "law-kernels": law_kernels, "explicit-check": explicit_check}[args.mode](args)


if __name__ == "__main__":
    main()
