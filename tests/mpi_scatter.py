"""MPI check script: the per-tile strength field of an explicit model and of a refined cell,
gathered by cell centroid, to JSON (the same on any rank count).

Usage: mpirun -n N python tests/mpi_scatter.py out.json
"""

import json
import sys

import dolfinx_solver  # noqa: F401
import dolfinx
import numpy as np
from mpi4py import MPI

from rvehom import mesh
from rvehom.explicit import ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import MaterialSet, ceramic
from rvehom.refine import refine_for_crack_band


def field_by_centroid(m):
    """(centroid x, centroid y, nominal f_t) of every cell of the model, sorted, on rank 0."""
    mid = dolfinx.mesh.compute_midpoints(m.mesh, 2, m.cells)[:, :2]
    loc = np.column_stack([np.round(mid, 12), m.law.tensile.f_t_nominal])
    allc = m.comm.gather(loc, root=0)
    if m.comm.rank != 0:
        return None
    a = np.concatenate(allc)
    return a[np.lexsort((a[:, 1], a[:, 0]))].tolist()


def main(out):
    comm = MPI.COMM_WORLD
    res = {"ranks": comm.size}
    mats = MaterialSet(ceramic(f_t_weibull_m=5.0, strength_seed=7))
    rve = mesh.load("meshes/pellets_70.msh", comm)
    m = ExplicitRVE(rve, mats, StrainPath(0.0, 100.0))
    res["pellets"] = {"field": field_by_centroid(m), "info": m.strength_field}
    # a refined cell: the coarse ceramic cells of diamond_90 snap back (default materials)
    mats_r = MaterialSet(ceramic(f_t_weibull_m=5.0, strength_seed=7))
    rve = mesh.load("meshes/diamond_90.msh", comm)
    ref, rep = refine_for_crack_band(rve, mats_r)
    m = ExplicitRVE(ref, mats_r, StrainPath(0.0, 100.0))
    res["refined"] = {"field": field_by_centroid(m), "info": m.strength_field, "rounds": rep.rounds,
                      "cells": int(ref.mesh.topology.index_map(2).size_global)}
    m0 = ExplicitRVE(rve, mats_r, StrainPath(0.0, 100.0))
    res["unrefined_info"] = m0.strength_field
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump(res, f)


if __name__ == "__main__":
    main(sys.argv[1])
