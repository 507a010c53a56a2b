"""Cost of discrete fracture: one insertion event vs one explicit step, and the slowdown of a
fractured run over a smeared-only run on the same mesh.

    python bench/fracture_cost.py [--sizes 12 24 48] [--json out.json]

Scene: ceramic cell (G_f raised to 500 N/m so coarse cells need no snap-back reduction),
y tension at 5 /s, a 20 % weaker row of squares at mid height (tests/mpi_fracture.py).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import dolfinx_solver  # noqa: F401
import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import mpi_fracture as scene  # noqa: E402


def smeared_run(n, t_end):
    """Same scene, fracture off."""
    import dolfinx
    from rvehom.explicit import ExplicitOptions, ExplicitRVE
    from rvehom.loading import StrainPath
    from rvehom.materials import MaterialSet, ceramic
    L = scene.L
    mats = MaterialSet(ceramic=ceramic(G_f_given=500.0))
    rve = scene.box_rve((n, n), (L, L))
    model = ExplicitRVE(rve, mats, StrainPath(theta_deg=90, rate=5.0), ExplicitOptions(bc="periodic"))
    mid = dolfinx.mesh.compute_midpoints(model.mesh, 2, model.cells)
    band = np.abs(mid[:, 1] - (L / 2 + 0.25 * L / n)) < 0.5 * L / n
    model.damage.set_strength(np.where(band, 0.8, 1.0) * mats.ceramic.f_t, warn=False)
    t0 = time.perf_counter()
    hist = model.run(t_end, n_output=150)
    return model, hist, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[12, 24, 48])
    ap.add_argument("--t-end", type=float, default=1.5e-4)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    out = []
    for n in a.sizes:
        m0, h0, w0 = smeared_run(n, a.t_end)
        t0 = time.perf_counter()
        m1, hook, h1 = scene.explicit_run(n=n, t_end=a.t_end)
        w1 = time.perf_counter() - t0
        ev = hook.events
        tim = m1.timings()
        rec = {"n": n, "cells": 2 * n * n, "ranks": comm.size,
               "smeared_wall_s": w0, "smeared_step_ms": 1e3 * m0.timings()["per_step_s"], "smeared_steps": m0.nstep,
               "fractured_wall_s": w1, "fractured_step_ms": 1e3 * tim["per_step_s"], "fractured_steps": m1.nstep,
               "slowdown": w1 / w0, "events": len(ev), "opened": hook.n_opened,
               "event_topology_ms": 1e3 * float(np.mean([e["time_topology"] for e in ev])) if ev else None,
               "event_create_mesh_ms": 1e3 * float(np.mean([e["time_create_mesh"] for e in ev])) if ev else None,
               "event_maps_ms": 1e3 * float(np.mean([e["time_maps"] for e in ev])) if ev else None,
               "model_rebuild_ms": 1e3 * tim.get("rebuild_s", 0.0) / max(1, tim.get("rebuilds", 1)),
               "energy_error_max": max(r["energy_error"] for r in h1.rows)}
        ins = sum(rec[k] or 0 for k in ("event_topology_ms", "event_create_mesh_ms", "event_maps_ms")) + rec["model_rebuild_ms"]
        rec["insertion_over_step"] = ins / rec["smeared_step_ms"]
        out.append(rec)
        if comm.rank == 0:
            print(json.dumps(rec))
    if a.json and comm.rank == 0:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
