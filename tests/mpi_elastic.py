"""MPI driver for the elastic/periodic tests (run as `mpirun -n N python tests/mpi_elastic.py ...`).

Also holds two small test helpers imported by tests/test_periodic.py and test_elastic.py:
`gmsh_square` (an unstructured periodic cell with a centred rectangular tile, tags per the
mesh contract) and `load_msh` (a .msh -> RVEMesh-like object; rvehom.mesh.load when it is
available, else a local reader).

Usage: python tests/mpi_elastic.py MESH.msh OUT.json [--degree 1] [--bc periodic] [--solver direct]
Writes C, E*, nu* and (2D) a geometric periodicity check of the fluctuation on rank 0; a 3D
mesh (tetrahedra, read with --project-loader) gives the 6x6 C*, engineering constants and
symmetry class.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import dolfinx_solver  # noqa: F401,E402
import dolfinx  # noqa: E402
from mpi4py import MPI  # noqa: E402


def gmsh_square(path, side=0.0204, tile=0.8, h=None, tilt=0.0) -> str:
    """Write a periodic square cell (side m) with a centred tile of relative size `tile` (rank 0).

    tile=0 gives a single-material (polymer-free) cell; tilt (rad) rotates the tile.
    """
    if MPI.COMM_WORLD.rank == 0:
        import gmsh
        gmsh.initialize(["-noenv"])
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("sq")
        occ = gmsh.model.occ
        sq = occ.addRectangle(0, 0, 0, side, side)
        if tile > 0:
            t = tile * side
            r = occ.addRectangle((side - t) / 2, (side - t) / 2, 0, t, t)
            if tilt:
                occ.rotate([(2, r)], side / 2, side / 2, 0, 0, 0, 1, tilt)
            out, m = occ.fragment([(2, sq)], [(2, r)])
            occ.synchronize()
            tiles = [e[1] for e in m[1]]
            frame = [e[1] for e in m[0] if e[1] not in tiles]
        else:
            occ.synchronize()
            tiles, frame = [sq], []
        gmsh.model.addPhysicalGroup(2, tiles, 1, "ceramic")
        if frame:
            gmsh.model.addPhysicalGroup(2, frame, 2, "polymer")
        eps = 1e-9 * side
        edges = {}
        for dim, c in gmsh.model.getEntities(1):
            # gmsh pads bounding boxes by ~1e-7: classify by the centre of mass and the extent
            cx, cy, _ = occ.getCenterOfMass(dim, c)
            xmin, ymin, _, xmax, ymax, _ = gmsh.model.getBoundingBox(dim, c)
            vert, horiz = xmax - xmin < 1e-3 * side, ymax - ymin < 1e-3 * side
            for name, cond in (("left", vert and abs(cx) < eps), ("right", vert and abs(cx - side) < eps),
                               ("bottom", horiz and abs(cy) < eps), ("top", horiz and abs(cy - side) < eps)):
                if cond:
                    edges.setdefault(name, []).append(c)
        for name, tag in (("left", 11), ("right", 12), ("bottom", 13), ("top", 14)):
            gmsh.model.addPhysicalGroup(1, edges[name], tag, name)
        T = lambda dx, dy: [1, 0, 0, dx, 0, 1, 0, dy, 0, 0, 1, 0, 0, 0, 0, 1]
        gmsh.model.mesh.setPeriodic(1, edges["right"], edges["left"], T(side, 0))
        gmsh.model.mesh.setPeriodic(1, edges["top"], edges["bottom"], T(0, side))
        hh = h or side / 10
        gmsh.option.setNumber("Mesh.MeshSizeMax", hh)
        gmsh.option.setNumber("Mesh.MeshSizeMin", hh / 4)
        gmsh.model.mesh.generate(2)
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.write(str(path))
        gmsh.finalize()
    MPI.COMM_WORLD.barrier()
    return str(path)


class _LocalRVE:
    """RVEMesh fields for a mesh read here (fallback when rvehom.mesh is unavailable)."""

    def __init__(self, mesh, cell_tags, facet_tags, path):
        from rvehom.provenance import file_sha256
        self.mesh, self.cell_tags, self.facet_tags = mesh, cell_tags, facet_tags
        self.path, self.sha256 = str(path), file_sha256(path)
        x = mesh.geometry.x[:, :2]
        lo, hi = np.empty(2), np.empty(2)
        mesh.comm.Allreduce(x.min(axis=0).copy(), lo, op=MPI.MIN)
        mesh.comm.Allreduce(x.max(axis=0).copy(), hi, op=MPI.MAX)
        self.x0, self.lengths = tuple(lo), tuple(hi - lo)
        self.report = {}


def load_msh(path, comm=MPI.COMM_WORLD, project_loader=False):
    """RVEMesh-like object for a .msh following the tag contract.

    project_loader: use rvehom.mesh.load (with its checks) instead of the plain reader here.
    """
    if project_loader:
        from rvehom import mesh as rmesh
        return rmesh.load(path, comm=comm)
    md = dolfinx.io.gmsh.read_from_msh(str(path), comm, 0, gdim=2)
    return _LocalRVE(md.mesh, md.cell_tags, md.facet_tags, path)


def edge_periodicity_error(u, rve) -> float:
    """max |w(right) - w(left)|, |w(top) - w(bottom)| of the fluctuation w = u - <grad u> x (m), gathered on all ranks."""
    V = u.function_space
    n = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:n, :2]
    U = u.x.array[: 2 * n].reshape(-1, 2)
    comm = V.mesh.comm
    X = np.concatenate(comm.allgather(X))
    U = np.concatenate(comm.allgather(U))
    x0, (a, b) = np.asarray(rve.x0), rve.lengths
    tol = 1e-9 * max(a, b)
    err = 0.0
    for ax, L in ((0, a), (1, b)):
        lo = np.flatnonzero(np.abs(X[:, ax] - x0[ax]) < tol)
        hi = np.flatnonzero(np.abs(X[:, ax] - x0[ax] - L) < tol)
        o = 1 - ax
        lo = lo[np.argsort(X[lo, o])]
        hi = hi[np.argsort(X[hi, o])]
        if len(lo) != len(hi) or np.abs(X[lo, o] - X[hi, o]).max() > tol:
            return np.inf
        # the jump across the cell must be the same constant for every pair: u(hi)-u(lo) = E * L e_ax
        jump = U[hi] - U[lo]
        err = max(err, float(np.abs(jump - jump[0]).max()))
    return err


def main(argv=None) -> int:
    """Homogenise a mesh on the current communicator and write JSON on rank 0."""
    p = argparse.ArgumentParser()
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--degree", type=int, default=1)
    p.add_argument("--bc", default="periodic")
    p.add_argument("--solver", default="direct")
    p.add_argument("--project-loader", action="store_true")
    p.add_argument("--rtol", type=float, default=None)
    a = p.parse_args(argv)
    from rvehom.elastic import homogenise
    rve = load_msh(a.mesh, project_loader=a.project_loader)
    r = homogenise(rve, bc=a.bc, degree=a.degree, solver=a.solver, rtol=a.rtol, keep_fields=True)
    per_err = max(edge_periodicity_error(f, rve) for f in r.fields) \
        if a.bc == "periodic" and r.dim == 2 else None
    if MPI.COMM_WORLD.rank == 0:
        d = r.to_dict()
        d["edge_periodicity_error_m"] = per_err
        Path(a.out).write_text(json.dumps(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
