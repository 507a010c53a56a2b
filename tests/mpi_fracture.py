"""MPI driver for the fracture tests: `mpirun -n N python tests/mpi_fracture.py MODE OUT.json`.

synthetic: a FractureHook on a structured cell with a prescribed failed band (no dynamics):
  checks gather -> facet choice -> split -> create_mesh -> Remesh maps on N ranks.
explicit: a short fractured explicit run (rvehom.explicit) on a coarse mesh.
Writes the opened facets (as rounded coordinates, rank independent) and counts to JSON.
"""

import json
import sys

import dolfinx_solver  # noqa: F401
import dolfinx
import numpy as np
from mpi4py import MPI

from rvehom import fracture as fr
from rvehom.damage import from_materials
from rvehom.materials import MaterialSet
from rvehom.periodic import box_rve

L = 0.0204


class FakeModel:
    """The attributes of explicit.ExplicitRVE that FractureHook uses, without dynamics."""

    def __init__(self, rve, mats):
        self.mesh = rve.mesh
        self.V = dolfinx.fem.functionspace(rve.mesh, ("Lagrange", 1, (2,)))
        tdim = 2
        n = rve.mesh.topology.index_map(tdim).size_local
        self.cells = np.arange(n, dtype=np.int32)
        mid = dolfinx.mesh.compute_midpoints(rve.mesh, tdim, self.cells)
        self.mid = mid[:, :2]
        tag = np.zeros(n, np.int32)
        ct = rve.cell_tags
        keep = ct.indices < n
        tag[ct.indices[keep]] = ct.values[keep]
        area = np.full(n, (L / 8) ** 2 / 2)
        self.damage = from_materials(mats.by_tag(), tag, area, warn=False)
        self.t, self.nstep, self.dt = 0.0, 0, 1e-8
        # a horizontal band fails: strain along y with a tilt so directions are not trivial
        self.eps = np.zeros((3, n))
        self.eps[1] = 1.0
        self.eps[2] = 0.2
        band = np.abs(self.mid[:, 1] - 0.52 * L) < L / 16
        st = self.damage.state
        st.kappa[band] = 1.0
        st.omega[band] = 1.0

    def full_displacement(self):
        imap = self.V.dofmap.index_map
        return np.zeros((imap.size_local + imap.num_ghosts, 2))

    def request_dt_update(self):
        pass


def synthetic(out):
    comm = MPI.COMM_WORLD
    mats = MaterialSet()
    rve = box_rve((8, 8), (L, L), ceramic=lambda x: x[0] < 0.7 * L, comm=comm)
    model = FakeModel(rve, mats)
    hook = fr.FractureHook(rve, mats, "periodic")
    r = hook(model)
    seg = np.round(hook.crack_segments() / L * 1e6).astype(int)
    seg = sorted(tuple(sorted(map(tuple, s))) for s in seg.tolist())
    V1 = dolfinx.fem.functionspace(r.rve.mesh, ("Lagrange", 1, (2,)))
    # node_parent: the new node sits where its old parent sat
    Xold = model.V.tabulate_dof_coordinates()[:, :2]
    imap = model.V.dofmap.index_map
    n_loc = imap.size_local + imap.num_ghosts
    gl = imap.local_to_global(np.arange(n_loc, dtype=np.int32))
    Xg = np.zeros((imap.size_global, 2))
    Xg[gl[: imap.size_local]] = Xold[: imap.size_local]
    Xg = comm.allreduce(Xg)
    Xnew = V1.tabulate_dof_coordinates()[:, :2]
    err_nodes = comm.allreduce(float(np.abs(Xg[r.node_parent] - Xnew).max()), op=MPI.MAX)
    pm = r.periodic_factory(V1, r.rve)
    area = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
        dolfinx.fem.Constant(r.rve.mesh, 1.0) * __import__("ufl").dx(domain=r.rve.mesh))))
    res = {"ranks": comm.size, "opened": hook.n_opened, "segments": seg,
           "new_nodes": hook.events[0]["new_nodes"], "node_parent_max_dist": err_nodes,
           "n_reduced": pm.n_reduced_global, "area": area,
           "cells": comm.allreduce(r.rve.mesh.topology.index_map(2).size_local),
           "cell_parent_ok": bool(comm.allreduce(int(len(np.unique(r.cell_parent)) == len(r.cell_parent)), op=MPI.MIN))}
    if comm.rank == 0:
        json.dump(res, open(out, "w"))


if __name__ == "__main__":
    mode, out = sys.argv[1], sys.argv[2]
    {"synthetic": synthetic}[mode](out)
