"""MPI check script: a static run of a notched weak-column cell; every curve row to JSON.

Usage: mpirun -n N python tests/mpi_static.py out.json
"""

import json
import sys

import dolfinx_solver  # noqa: F401
import dolfinx
import numpy as np
from mpi4py import MPI

from rvehom.materials import ceramic
from rvehom.periodic import box_rve
from rvehom.static import run_static
from rvehom.strength import StrengthParams

L = 0.0204


def notched_column(n, comm):
    """n x n ceramic cell, a weak column (0.95 f_t, tag 1) right of x = L/2 with one notch cell (0.9 f_t, tag 3)."""
    rve = box_rve((n, n), lengths=(L, L), comm=comm, ceramic=lambda m: (m[0] > L / 2) & (m[0] < L / 2 + L / n))
    ct = rve.cell_tags
    mid = dolfinx.mesh.compute_midpoints(rve.mesh, 2, ct.indices)
    v = ct.values.copy()
    # the notch: the lowest-left weak cell by position (partition independent)
    cand = (v == 1) & (mid[:, 1] < L / n) & (mid[:, 0] < L / 2 + 0.5 * L / n)
    v[cand] = 3
    rve.cell_tags = dolfinx.mesh.meshtags(rve.mesh, 2, ct.indices, v)
    mat = ceramic()
    return rve, {1: mat.replace(f_t=0.95 * mat.f_t), 2: mat, 3: mat.replace(f_t=0.9 * mat.f_t)}, mat


def main(out, csv):
    comm = MPI.COMM_WORLD
    rve, mats, _ = notched_column(24, comm)
    mats = {k: m.replace(G_f_given=400.0) for k, m in mats.items()}
    params = StrengthParams(theta_deg=0.0, static=True, refine=False, stop_drop=0.8)
    r = run_static(rve, mats, params, csv).result
    # again on a freshly built cell object: the set-up shared by content, the same curve
    rve2, _, _ = notched_column(24, comm)
    r2 = run_static(rve2, mats, params, csv + ".again").result
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump({"ranks": comm.size, "peak": r["peak"], "dissipated_end": r["dissipated_end"],
                       "steps": r["steps"], "crack_length": r["crack_length"],
                       "setup_reused": [r["setup_reused"], r2["setup_reused"]],
                       "again_same_curve": open(csv).read() == open(csv + ".again").read()}, f)
    assert np.isfinite(r["dissipated_end"])


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
