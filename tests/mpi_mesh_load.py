"""MPI helper for tests/test_mesh.py: load a mesh (or build one) on N ranks, write a JSON.

    mpirun -n 2 python tests/mpi_mesh_load.py MESH.msh OUT.json
    mpirun -n 2 python tests/mpi_mesh_load.py --config laminate --vf 0.9 --cache DIR OUT.json
"""

import argparse
import json

from mpi4py import MPI

from rvehom import mesh


def main():
    """Load on COMM_WORLD and record global counts and areas on rank 0."""
    p = argparse.ArgumentParser()
    p.add_argument("mesh", nargs="?")
    p.add_argument("out")
    p.add_argument("--config")
    p.add_argument("--vf", type=float)
    p.add_argument("--cache")
    a = p.parse_args()
    comm = MPI.COMM_WORLD
    if a.config:
        rve = mesh.from_config(a.config, a.vf, comm, cache=a.cache, h_ceramic=0.004)
    else:
        rve = mesh.load(a.mesh, comm)
    d = rve.report["distributed"]
    local_cells = rve.mesh.topology.index_map(2).size_local
    all_local = comm.gather(local_cells, root=0)
    if comm.rank == 0:
        with open(a.out, "w") as f:
            json.dump({"ranks": comm.size, "cells_global": d["cells_global"],
                       "area_per_tag": d["area_per_tag"], "facets_per_tag": d["facets_per_tag"],
                       "cells_per_tag": d["cells_per_tag"], "local_cells": all_local,
                       "vf": rve.report["vf"], "path": rve.path, "sha256": rve.sha256,
                       "lengths": rve.lengths}, f)


if __name__ == "__main__":
    main()
