"""MPI check script: the same weak-seeded explicit runs on any rank count; peaks to JSON.

Usage: mpirun -n N python tests/mpi_explicit.py out.json
"""

import json
import sys


import dolfinx_solver  # noqa: F401
import dolfinx
from mpi4py import MPI

from rvehom.explicit import ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import ceramic
from rvehom.periodic import box_rve

L = 0.0204


def main(out):
    comm = MPI.COMM_WORLD
    mat = ceramic(G_f_given=4000.0)
    rve = box_rve((10, 10), lengths=(L, L), comm=comm)
    res = {"ranks": comm.size, "peaks": {}, "dissipated": {}}
    for th in (0, 45):
        m = ExplicitRVE(rve, {1: mat, 2: mat}, StrainPath(th, 100.0))
        mid = dolfinx.mesh.compute_midpoints(m.mesh, 2, m.cells)
        col = (mid[:, 0] > L / 2) & (mid[:, 0] < L / 2 + L / 10)
        ft = m.law.tensile.f_t_nominal.copy()
        ft[col] *= 0.95
        m.set_cell_strength(ft)
        h = m.run(2.5e-5, n_output=100)
        res["peaks"][str(th)] = h.peak
        res["dissipated"][str(th)] = h.rows[-1]["dissipated"]
        res["dt"] = m.dt
        res.setdefault("rows", {})[str(th)] = [[r["t"], r["sig11"], r["sig22"], r["dissipated"], r["damaged_cells"]] for r in h.rows]
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
