"""Crack-band-safe refinement (rvehom.refine): the measured tables of docs/refine.md.

    python bench/refine_study.py meshes [--json bench/refine_meshes.json]
        every committed mesh refined for the default materials: cells per phase before/after,
        rounds, widest ceramic band before/after, min angle, periodic closure, time
    python bench/refine_study.py peaks [--rates 100 1000] [--json bench/refine_peaks.json]
        95 % rectangular cell, theta 0: peak sig11 of the coarse committed mesh as it is, of the
        same mesh refined by rvehom.refine, and of a mesh generated fine (h_ceramic 0.28 mm)
    mpirun -n N python bench/refine_study.py plaza
        DOLFINx's own parallel Plaza refinement (no gathering) of a half-ceramic structured cell
        and of the committed rectangular_95: the digest of the refined cells on N ranks
        (compare N = 1 and 2), next to rvehom.refine's on the same cells

Timings: wall clock on this machine, with the load average (`uptime`) printed beside them.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import dolfinx_solver  # noqa: F401
import dolfinx
import numpy as np
from mpi4py import MPI

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from rvehom import mesh, refine  # noqa: E402
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.provenance import machine_info, write_json  # noqa: E402

FINE_H_CERAMIC = 2.8e-4


def load_average() -> float:
    """1-minute load average of the machine."""
    return os.getloadavg()[0]


def study_meshes(out_json):
    """Refine every committed mesh for the default materials; one row per mesh."""
    rows = []
    for path in sorted((ROOT / "meshes").glob("*.msh")):
        rve = mesh.load(path, MPI.COMM_SELF)
        t0 = time.perf_counter()
        _, rep = refine.refine_for_crack_band(rve, MaterialSet())
        rows.append({"mesh": path.stem, "time_s": time.perf_counter() - t0, "load": load_average(),
                     **rep.to_dict()})
        r = rows[-1]
        print(f"| {r['mesh']} | {r['cells_before']['ceramic']} / {r['cells_before']['polymer']} | "
              f"{r['cells_after']['ceramic']} / {r['cells_after']['polymer']} | {r['rounds']} | "
              f"{1e3 * r['band_width_max_before']['ceramic']:.3f} | {1e3 * r['band_width_max_after']['ceramic']:.3f} | "
              f"{r['min_angle_before_deg']:.1f} / {r['min_angle_after_deg']:.1f} | "
              f"{sum(r['image_edges_per_round'])} | {r['mismatch_after']:.1e} | {r['time_s']:.2f} | {r['load']:.1f} |",
              flush=True)
    write_json(out_json, {"rows": rows, "h_limit_ceramic_m": rows[0]["h_limit"]["ceramic"],
                          "machine": machine_info()})


def peak_row(name, rve, rate, tmp) -> dict:
    """One explicit pass at theta 0 (stopped at half the peak): peak sig11 and its cost."""
    from rvehom.strength import StrengthParams, run_strength
    params = StrengthParams(theta_deg=0.0, rate=rate, strain_end=2e-3, stop_drop=0.5)
    t0 = time.perf_counter()
    sr = run_strength(rve, MaterialSet(), params, Path(tmp) / f"{name}_{rate:g}.csv")
    res = sr.result
    return {"mesh": name, "rate": rate, "cells": int(rve.mesh.topology.index_map(2).size_global),
            "peak_sig11": res["peak"]["sig11"], "eps11_at_peak": res["peak"]["eps11"],
            "n_snapback": res["model"]["damage"]["n_snapback"], "steps": res["steps"],
            "dt": res["dt"], "run_s": time.perf_counter() - t0, "load": load_average()}


def elastic_row(rve) -> dict:
    """Periodic P1 C* (Pa) and E* of a cell."""
    from rvehom.elastic import homogenise
    res = homogenise(rve, MaterialSet())
    return {"cells": int(rve.mesh.topology.index_map(2).size_global), "C11": res.C[0, 0], "C12": res.C[0, 1],
            "C66": res.C[2, 2], "E_star": res.E_star}


def study_peaks(rates, out_json):
    """Coarse as it is, coarse refined, generated fine: peak sig11 at each rate."""
    with tempfile.TemporaryDirectory() as tmp:
        coarse = mesh.load(ROOT / "meshes" / "rectangular_95.msh", MPI.COMM_SELF)
        t0 = time.perf_counter()
        refined, rep = refine.refine_for_crack_band(coarse, MaterialSet())
        t_ref = time.perf_counter() - t0
        fine = mesh.from_config("rectangular", 0.95, MPI.COMM_SELF, cache=tmp, h_ceramic=FINE_H_CERAMIC)
        meshes = (("coarse", coarse), ("coarse refined", refined), ("generated fine", fine))
        stiff = {name: elastic_row(r) for name, r in meshes}
        rows = [peak_row(name, r, rate, tmp) for rate in rates for name, r in meshes]
    for name, e in stiff.items():
        print(f"| {name} | {e['cells']} | {e['C11'] / 1e9:.3f} | {e['C12'] / 1e9:.3f} | {e['C66'] / 1e9:.3f} | "
              f"{e['E_star'] / 1e9:.3f} |", flush=True)
    for r in rows:
        fine_peak = next(q["peak_sig11"] for q in rows if q["rate"] == r["rate"] and q["mesh"] == "generated fine")
        r["vs_fine"] = r["peak_sig11"] / fine_peak - 1.0
        print(f"| {r['rate']:g} | {r['mesh']} | {r['cells']} | {r['n_snapback']} | {r['peak_sig11'] / 1e6:.1f} | "
              f"{100 * r['vs_fine']:+.1f} % | {r['steps']} | {r['run_s']:.1f} | {r['load']:.1f} |", flush=True)
    write_json(out_json, {"rows": rows, "elastic": stiff, "refine": rep.to_dict(), "refine_s": t_ref,
                          "fine_h_ceramic_m": FINE_H_CERAMIC, "machine": machine_info()})


def parallel_plaza_digest(msh, mark, ct=None, rounds=3) -> str:
    """DOLFINx's parallel refinement of the cells mark(msh, ct) returns (owned indices), round by
    round on the distributed mesh (no gathering, no periodic closure): digest of the cells (with
    their phase tags when ct is given and the mesh has no ghosts, else one tag for all)."""
    for _ in range(rounds):
        msh.topology.create_entities(1)
        msh.topology.create_connectivity(2, 1)
        edges = dolfinx.mesh.compute_incident_entities(msh.topology, mark(msh, ct), 2, 1)
        new, pc, _ = dolfinx.mesh.refine(msh, edges, partitioner=None,
                                         option=dolfinx.mesh.RefinementOption.parent_cell)
        ct = dolfinx.mesh.transfer_meshtag(ct, new, pc) if ct is not None else None
        msh = new
    return refine.mesh_digest(msh, ct) if ct is not None else untagged_digest(msh)


def untagged_digest(msh) -> str:
    """mesh_digest with one tag on every cell (coordinates only)."""
    n = msh.topology.index_map(2).size_local
    return refine.mesh_digest(msh, dolfinx.mesh.meshtags(msh, 2, np.arange(n, dtype=np.int32), np.ones(n, np.int32)))


def mark_by_law(msh, ct):
    """Cells the cell law would weaken (default materials)."""
    return np.flatnonzero(refine._cells(msh, ct, MaterialSet().by_tag(), 0.05, refine.band_width).wide).astype(np.int32)


def mark_right_half(msh, ct):
    """Cells of the half box's ceramic (right) half wider than the ceramic limit (geometry only)."""
    from mpi_refine import BOX_SIDE
    n = msh.topology.index_map(2).size_local
    mid = dolfinx.mesh.compute_midpoints(msh, 2, np.arange(n, dtype=np.int32))
    signed, _, _ = refine._owned_geometry(msh)
    cer = MaterialSet().ceramic
    lam, mu = cer.lame
    h_lim = 2.0 * (lam + 2.0 * mu) * cer.G_f / cer.f_t ** 2 / 1.05      # h_max / (1 + margin), m
    return np.flatnonzero((mid[:, 0] > 0.5 * BOX_SIDE) & (refine.band_width(np.abs(signed)) >= h_lim)).astype(np.int32)


def parallel_periodic_rounds(rve) -> tuple[str, str]:
    """rvehom.refine's rounds (law marking, periodic closure, tag transfer) run on the distributed
    mesh instead of rank 0: (tagged digest, coordinates-only digest) of the result."""
    msh, ct, ft = rve.mesh, rve.cell_tags, rve.facet_tags
    x0, L = np.asarray(rve.x0, float), np.asarray(rve.lengths, float)
    by_tag = MaterialSet().by_tag()
    cells = refine._cells(msh, ct, by_tag, 0.05, refine.band_width)
    while msh.comm.allreduce(int(cells.wide.sum())):
        bnd = refine._boundary(msh, ft, L, "bench")
        msh, ct, ft, _, _ = refine._refine_round(msh, ct, ft, np.flatnonzero(cells.wide).astype(np.int32), bnd, x0, L)
        cells = refine._cells(msh, ct, by_tag, 0.05, refine.band_width)
    return refine.mesh_digest(msh, ct), untagged_digest(msh)


def study_plaza():
    """Digests of DOLFINx's parallel refinement and of rvehom.refine's on this many ranks."""
    from mpi_refine import half_ceramic_box
    comm = MPI.COMM_WORLD
    rect = ROOT / "meshes" / "rectangular_95.msh"
    cases = (("half box, shared_facet ghosts", lambda: half_ceramic_box(comm), mark_right_half, False),
             ("half box, no ghosts", lambda: half_box_without_ghosts(comm), mark_right_half, False),
             ("rectangular_95 (load: no ghosts)", lambda: mesh.load(rect, comm), mark_by_law, True))
    for name, make, mark, tagged in cases:
        rve = make()
        d_par = parallel_plaza_digest(rve.mesh, mark, rve.cell_tags if tagged else None)
        ours, rep = refine.refine_for_crack_band(make(), MaterialSet())
        if comm.allreduce(rve.mesh.topology.index_map(2).num_ghosts):
            per = "not run (dolfinx.mesh.transfer_meshtag refuses meshes with ghost cells)"
        else:
            tagged_d, cells_d = parallel_periodic_rounds(make())
            per = f"tagged {tagged_d}, cells {cells_d}"
        d_cells = untagged_digest(ours.mesh)          # collective: on every rank
        if comm.rank == 0:
            print(f"{name}, ranks {comm.size}:\n  DOLFINx parallel Plaza (cells) {d_par}\n"
                  f"  rounds with periodic closure on the distributed mesh: {per}\n"
                  f"  rvehom.refine (rank 0): tagged {rep.digest}, cells {d_cells}, {rep.time_s:.2f} s, "
                  f"cells per rank {rep.cells_per_rank_after}", flush=True)


def half_box_without_ghosts(comm):
    """tests/mpi_refine.py's half-ceramic structured cell, built without ghost cells."""
    from mpi_refine import BOX_SIDE
    from rvehom.periodic import BoxRVE
    x0, lengths = (0.0, 0.0), (BOX_SIDE, 0.8 * BOX_SIDE)
    msh = dolfinx.mesh.create_rectangle(comm, [np.array(x0), np.array(lengths)], [12, 9],
                                        ghost_mode=dolfinx.mesh.GhostMode.none)
    n = msh.topology.index_map(2).size_local + msh.topology.index_map(2).num_ghosts
    mid = dolfinx.mesh.compute_midpoints(msh, 2, np.arange(n, dtype=np.int32))
    ct = dolfinx.mesh.meshtags(msh, 2, np.arange(n, dtype=np.int32),
                               np.where(mid[:, 0] > 0.5 * lengths[0], 1, 2).astype(np.int32))
    msh.topology.create_connectivity(1, 2)
    fac, val = [], []
    lo, hi = np.array(x0), np.array(lengths)
    for tag, ax, v in ((11, 0, lo[0]), (12, 0, hi[0]), (13, 1, lo[1]), (14, 1, hi[1])):
        f = dolfinx.mesh.locate_entities_boundary(msh, 1, lambda x, ax=ax, v=v: np.abs(x[ax] - v) < 1e-12)
        fac.append(f)
        val.append(np.full(f.size, tag, np.int32))
    fac, val = np.concatenate(fac), np.concatenate(val)
    order = np.argsort(fac)
    ft = dolfinx.mesh.meshtags(msh, 1, fac[order], val[order])
    return BoxRVE(msh, ct, ft, None, None, x0, lengths, {})


def main():
    """Run one study."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=("meshes", "peaks", "plaza"))
    p.add_argument("--json", default=None)
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    a = p.parse_args()
    if MPI.COMM_WORLD.rank == 0:
        print(f"load average {load_average():.2f}", flush=True)
    if a.study == "meshes":
        study_meshes(a.json or ROOT / "bench" / "refine_meshes.json")
    elif a.study == "peaks":
        study_peaks(a.rates, a.json or ROOT / "bench" / "refine_peaks.json")
    else:
        study_plaza()


if __name__ == "__main__":
    main()
