"""First-cracking (onset) macro stress vs ceramic mesh size on the 95 % rectangular cell.

    python bench/objectivity_onset.py THETA_DEG [H ...]      (default H: 4e-4 ... 0.7e-4 m)

One elastic solve per mesh (the static path's first load step: the macro stress at which the
first brittle cell reaches its threshold) and the place of that cell (mm). Prints one JSON line
per mesh (bench/RESULTS.md "Static", objectivity).
"""
import sys
import json
import time
import numpy as np
from mpi4py import MPI
from rvehom.source import MeshSource
from rvehom.materials import MaterialSet
from rvehom.strength import StrengthParams
from rvehom import static as S
from rvehom.refine import refine_if_needed

th = float(sys.argv[1]) if len(sys.argv) > 1 else 0.0
hs = [float(x) for x in sys.argv[2:]] or [4e-4, 2.8e-4, 2e-4, 1.4e-4, 1e-4, 0.7e-4]
mats = MaterialSet()
for h in hs:
    t0 = time.perf_counter()
    rve = MeshSource(config="rectangular", vf=0.95, h=h, h_ceramic=h).load(MPI.COMM_SELF)
    p = StrengthParams(theta_deg=th, static=True)
    rve, ref = refine_if_needed(rve, mats, p)
    m = mats.by_tag()
    g, (n_red, L, V) = S._gather_cells(rve, m, "periodic")
    prob = S._canonical(*g, n_red, L, "periodic")
    model = S.StaticModel(prob, m, p.strain_path(2).direction, p.explicit.law, p.explicit.snap_margin)
    ok, (lam, u, eps, sig, st) = model.step(0.0)
    sbar = (prob.area @ sig) / prob.volume
    # the first cell to crack: where eq strain / threshold is largest
    b = model.brittle
    e1 = eps / lam
    r = model.eq_strain(e1) / np.maximum(model.state.kappa[b], model.law.tensile.e0[b])
    i = b[np.argmax(r)]
    xy = prob.X[i].mean(axis=0).tolist() if prob.X is not None else None
    print(json.dumps({"h": h, "cells": int(model.n), "lam": lam, "sig11_MPa": sbar[0] / 1e6, "sig22_MPa": sbar[1] / 1e6,
                      "cell": int(i), "xy_mm": [1e3 * v for v in xy] if xy else None, "wall": time.perf_counter() - t0}), flush=True)
