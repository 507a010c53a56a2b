"""MPI driver for tests/test_3d_meshcache.py: `mpirun -n 2 python tests/mpi_meshcache.py MESH.msh OUT.json`.

Loads MESH.msh (which the caller copied into a scratch folder) three times: from the .msh
(cache=False), from the .msh writing the binary copy and the partition (cache=True), then
from the copy (cache=True); checks on every rank that the distributed meshes are the same
(geometry, cell dofmap, original cell index, tags) and writes each load's cache state and the
C* (P1, direct) of every load on rank 0.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import dolfinx_solver  # noqa: F401,E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from rvehom import mesh  # noqa: E402
from rvehom.elastic import homogenise  # noqa: E402


def same(a, b) -> bool:
    """The two RVEMesh objects hold the same local mesh and tags on this rank."""
    ma, mb = a.mesh, b.mesh
    return bool(np.array_equal(ma.geometry.x, mb.geometry.x)
                and np.array_equal(ma.geometry.dofmaps[0], mb.geometry.dofmaps[0])
                and np.array_equal(ma.topology.original_cell_index, mb.topology.original_cell_index)
                and all(np.array_equal(getattr(ta, k), getattr(tb, k))
                        for ta, tb in ((a.cell_tags, b.cell_tags), (a.facet_tags, b.facet_tags))
                        for k in ("indices", "values")))


def main() -> int:
    comm = MPI.COMM_WORLD
    path, out = Path(sys.argv[1]), Path(sys.argv[2])
    loads = [mesh.load(path, comm, cache=c) for c in (False, True, True)]
    ok = comm.allreduce(int(all(same(loads[0], b) for b in loads[1:])), op=MPI.MIN)
    C = [homogenise(r, solver="direct").C.tolist() for r in loads]
    if comm.rank == 0:
        out.write_text(json.dumps({"ranks": comm.size, "same_mesh": bool(ok), "C": C,
                                   "cache": [r.report["cache"] for r in loads],
                                   "partition": [r.report.get("cache_partition") for r in loads]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
