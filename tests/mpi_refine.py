"""MPI driver for tests/test_refine.py: refine a cell on N ranks, write what must not depend on N.

    mpirun -n 2 python tests/mpi_refine.py MESH.msh OUT.json
    mpirun -n 2 python tests/mpi_refine.py --box OUT.json      (half-ceramic structured cell)

Writes (rank 0): the RefineReport, global cell counts and areas per tag, the law's snap-back
count on the refined cells, the periodic C* (Pa) and the cells per rank.

Also holds two helpers imported by tests/test_refine.py: `half_ceramic_box` and
`law_snapbacks` (the cell law's own verdict on a mesh, from areas assembled by DOLFINx).
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import dolfinx_solver  # noqa: F401,E402
import dolfinx  # noqa: E402
import numpy as np  # noqa: E402
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402

from rvehom import elastic, laws, mesh, refine  # noqa: E402
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.periodic import box_rve  # noqa: E402

BOX_SIDE = 0.0204


def half_ceramic_box(comm):
    """A structured cell whose right half is ceramic: refinement reaches only the right side."""
    return box_rve(n=(12, 9), lengths=(BOX_SIDE, 0.8 * BOX_SIDE), comm=comm,
                   ceramic=lambda m: m[0] > 0.5 * BOX_SIDE)


def law_snapbacks(rve, materials) -> int:
    """Cells (all ranks) whose strength the cell law lowers, from DG0-assembled areas (m^2)."""
    msh = rve.mesh
    Q = dolfinx.fem.functionspace(msh, ("DG", 0))
    area = dolfinx.fem.assemble_vector(dolfinx.fem.form(ufl.TestFunction(Q) * ufl.dx)).array
    n = msh.topology.index_map(2).size_local
    tag = np.zeros(n + msh.topology.index_map(2).num_ghosts, np.int32)
    tag[rve.cell_tags.indices] = rve.cell_tags.values
    cells = np.arange(n)
    law = laws.from_materials(materials.by_tag() if isinstance(materials, MaterialSet) else materials,
                                tag[cells], area[Q.dofmap.list[cells, 0]], warn=False)
    return msh.comm.allreduce(int(law.tensile.n_snapback + law.compressive.n_snapback_c))


def main():
    """Refine on COMM_WORLD and record the partition-independent results on rank 0."""
    p = argparse.ArgumentParser()
    p.add_argument("mesh", nargs="?")
    p.add_argument("out")
    p.add_argument("--box", action="store_true")
    a = p.parse_args()
    comm = MPI.COMM_WORLD
    mats = MaterialSet()
    rve = half_ceramic_box(comm) if a.box else mesh.load(a.mesh, comm)
    ref, rep = refine.refine_for_crack_band(rve, mats)
    dist = mesh.distributed_summary(ref.mesh, ref.cell_tags, ref.facet_tags, comm)
    C = elastic.homogenise(ref, mats).C
    n_snap = law_snapbacks(ref, mats)
    ghosts = comm.allreduce(ref.mesh.topology.index_map(2).num_ghosts)
    if comm.rank == 0:
        Path(a.out).write_text(json.dumps({
            "ranks": comm.size, "report": rep.to_dict(), "area_per_tag": dist["area_per_tag"],
            "cells_per_tag": dist["cells_per_tag"], "facets_per_tag": dist["facets_per_tag"],
            "n_snapback": n_snap, "C": C.tolist(), "ghost_cells": ghosts}))


if __name__ == "__main__":
    main()
