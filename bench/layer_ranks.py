"""Bench of the layer driver on MPI ranks (issue 14): the resolved 8x2 tension strip of
bench/layer.py (the same load, read from bench/layer.json) on N ranks: wall time and the curves,
compared with the run on the other rank counts already in the output file.

    python bench/layer_ranks.py                 # 1 rank
    mpirun -n 2 python bench/layer_ranks.py     # 2 ranks (appends to bench/layer_ranks.json)
    python bench/layer_ranks.py --breakdown     # serial step breakdown (what a rank split can gain)

Each run replaces the record of its rank count; once two are present the file holds the wall
ratio and the largest curve difference between them (relative to the curve's maximum).
Machine load (os.getloadavg) is recorded before and after each run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mpi4py import MPI

from rvehom import layer as L
from rvehom import mesh as meshmod
from rvehom import provenance
from rvehom.materials import MaterialSet


def breakdown(a, n=300):
    """Serial step parts of the resolved strip: strains (split over ranks), law (split), force
    product (split only with split_rows), the rest (node update, replicated); the ideal 2-rank
    gain of each design (Amdahl, no exchange cost)."""
    load0 = os.getloadavg()
    rve = meshmod.load(a.mesh, comm=MPI.COMM_SELF)
    mats = MaterialSet()
    rm, rl, rr = L.resolved_model(L.rve_arrays(rve), mats, a.nx, a.ny)
    ops = L.Operators(rm, rr)
    pts = L._Points(ops, rl, None)
    u = np.random.default_rng(0).normal(size=2 * rm.n_nodes) * 1e-9      # elastic: ~1e-7 strains

    def timed(f):
        t = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t) / n

    t_se = timed(lambda: pts.eps.__setitem__(slice(None), (pts.Se @ u).reshape(3, pts.n)))
    t_law = timed(lambda: pts.law.update(pts.eps.T, pts.state, out=pts.sig_own.T, inplace=True))
    t_st = timed(lambda: ops.ST @ pts.sig.ravel())
    r = L.run_model(rm, rl, rr, L.LoadSpec("tension", rate=0.3264, t_end=4e-5, ramp=1e-5, n_out=20))
    step = r.wall_s / r.steps
    f1, f2 = (t_se + t_law) / step, (t_se + t_law + t_st) / step
    res = {"step_ms": 1e3 * step, "strains_ms": 1e3 * t_se, "law_ms": 1e3 * t_law, "force_product_ms": 1e3 * t_st,
           "rest_ms": 1e3 * (step - t_se - t_law - t_st), "steps_timed": r.steps,
           "ideal_2_rank_speedup_default": 1.0 / (1.0 - f1 / 2.0),
           "ideal_2_rank_speedup_split_rows": 1.0 / (1.0 - f2 / 2.0),
           "load_avg_before": list(load0), "load_avg_after": list(os.getloadavg())}
    path = Path(a.out)
    old = json.loads(path.read_text()) if path.is_file() else {"runs": {}}
    old["breakdown"] = res
    provenance.write_json(path, old)
    print(json.dumps(res))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default=str(ROOT / "meshes" / "rectangular_90.msh"))
    ap.add_argument("--bench", default=str(ROOT / "bench" / "layer.json"), help="bench/layer.py output (the load)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "layer_ranks.json"))
    ap.add_argument("--nx", type=int, default=8)
    ap.add_argument("--ny", type=int, default=2)
    ap.add_argument("--breakdown", action="store_true",
                    help="time the parts of a serial step (elastic phase) instead, into the file's 'breakdown'")
    a = ap.parse_args()
    if a.breakdown:
        return breakdown(a)
    comm = MPI.COMM_WORLD
    load0 = os.getloadavg()
    rec = [t for t in json.loads(Path(a.bench).read_text())["tension"] if (t["nx"], t["ny"]) == (a.nx, a.ny)]
    if not rec:
        raise SystemExit(f"no {a.nx}x{a.ny} tension record in {a.bench}")
    load = L.LoadSpec(**rec[0]["load"])
    rve = meshmod.load(a.mesh, comm=MPI.COMM_SELF)
    mats = MaterialSet()
    t0 = time.perf_counter()
    out = L.run_layer(rve, mats, None, a.nx, a.ny, load, model="resolved", comm=comm)
    total = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    r = out["runs"]["resolved"]
    s = out["summaries"]["resolved"]
    if comm.rank != 0:
        return
    path = Path(a.out)
    old = json.loads(path.read_text()) if path.is_file() else {"runs": {}}
    old["runs"][str(comm.size)] = {
        "ranks": comm.size, "wall_s": r.wall_s, "run_layer_s": total, "steps": r.steps,
        "triangles": r.info["triangles"], "peak_load_N_per_m": s["peak_load_N_per_m"],
        "t_at_peak_s": s["t_at_peak_s"], "first_failure": s["first_failure"],
        "energy_balance_error": r.info["energy_balance_error"],
        "curves": {k: np.asarray(r.curves[k]).tolist() for k in ("t", "load", "W_int", "E_kin", "D")},
        "load_avg_before": list(load0), "load_avg_after": list(os.getloadavg()),
        "machine": provenance.machine_info(),
        "inputs": provenance.provenance({"mesh": a.mesh, "mesh_sha256": rve.sha256, "nx": a.nx, "ny": a.ny,
                                         "load": rec[0]["load"], "load_from": a.bench,
                                         "materials": mats.to_dict()})}
    runs = old["runs"]
    if "1" in runs and len(runs) > 1:
        cmp_ = {}
        for n, rr in runs.items():
            if n == "1":
                continue
            c1, cn = runs["1"]["curves"], rr["curves"]
            up = int(np.argmax(c1["load"])) + 1
            diff = {k: float(np.max(np.abs(np.subtract(c1[k], cn[k]))) / max(np.max(np.abs(c1[k])), 1e-300))
                    for k in c1}
            diff_peak = {k: float(np.max(np.abs(np.subtract(c1[k][:up], cn[k][:up])))
                                  / max(np.max(np.abs(c1[k])), 1e-300)) for k in c1}
            cmp_[n] = {"wall_ratio_1_over_n": runs["1"]["wall_s"] / rr["wall_s"],
                       "max_rel_curve_difference": diff, "max_rel_curve_difference_to_peak": diff_peak,
                       "same_first_failure": runs["1"]["first_failure"] == rr["first_failure"]}
        old["compare_to_1_rank"] = cmp_
    provenance.write_json(path, old)
    print(f"{comm.size} rank(s): wall {r.wall_s:.1f} s, {r.steps} steps, peak {s['peak_load_N_per_m']:.6g} N/m;",
          json.dumps(old.get("compare_to_1_rank", {})))


if __name__ == "__main__":
    main()
