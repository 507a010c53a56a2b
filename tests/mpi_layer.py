"""MPI check script of the layer driver: it is serial, so more than one rank must be refused
with a clear line on every rank (and one rank must run).

Usage: mpirun -n N python tests/mpi_layer.py out.json   (rank 0 writes the JSON)
"""

import json
import sys

import numpy as np
from mpi4py import MPI

from rvehom import mesh as meshmod
from rvehom.errors import InputError
from rvehom.layer import LoadSpec, params_from_card, run_layer
from rvehom.materials import MaterialSet


def main(out):
    comm = MPI.COMM_WORLD
    rve = meshmod.load("meshes/laminate_90.msh", comm=MPI.COMM_SELF)
    mats = MaterialSet()
    load = LoadSpec("tension", rate=1.0, t_end=2e-6, ramp=1e-6)
    res = {"ranks": comm.size}
    try:
        r = run_layer(rve, mats, lambda: params_from_card({"parameters": {"sigma_t": 1e8, "G_f": 40.0}},
                                                          np.diag([3e11, 3e11, 1e11]), 3000.0),
                      1, 1, load, model="both")
        res["ran"] = True
        res["peak"] = r["summaries"]["resolved"]["peak_load_N_per_m"]
    except InputError as e:
        res["ran"] = False
        res["refused"] = str(e)
    allres = comm.gather(res, root=0)
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump(allres, f)


if __name__ == "__main__":
    main(sys.argv[1])
