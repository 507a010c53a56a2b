"""MPI check script for rvehom.fused: 500 steps of the two-phase, compressive-law cell on the
numpy path and with the compiled kernel's two force assemblies, on any rank count; the
differences and the deterministic assembly's per-cell fields (sorted by cell position) to npz.

Usage: mpirun -n N python tests/mpi_fused.py out.npz
"""

import sys
from pathlib import Path

import numpy as np

import dolfinx_solver  # noqa: F401
import dolfinx
from mpi4py import MPI

from rvehom import mesh as meshmod
from rvehom.explicit import ExplicitOptions, ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import MaterialSet, ceramic, polymer
from rvehom.periodic import box_rve

ROOT = Path(__file__).resolve().parent.parent

L = 0.0204
HISTORY = ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc")


def rel(comm, a, b) -> float:
    """Global max |a - b| / max |b| over the ranks (NaN entries must coincide and are skipped)."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    ok = np.isfinite(b)
    if not np.array_equal(ok, np.isfinite(a)):
        return np.inf
    d = comm.allreduce(float(np.max(np.abs(a[ok] - b[ok]), initial=0.0)), op=MPI.MAX)
    s = comm.allreduce(float(np.max(np.abs(b[ok]), initial=0.0)), op=MPI.MAX)
    return 0.0 if s == 0 else d / s


def model(comm, kernel, assembly="deterministic"):
    """The two-phase cell of tests/test_fused.py (compressive law on, -60 deg, dt fixed)."""
    tile = lambda m: (np.abs(m[0] - L / 2) < 0.3 * L) & (np.abs(m[1] - L / 2) < 0.3 * L)  # noqa: E731
    rve = box_rve((12, 12), lengths=(L, L), comm=comm, ceramic=tile, diagonal="crossed")
    mats = {1: ceramic(G_f_given=400.0, f_c=1.2e9), 2: polymer()}
    return ExplicitRVE(rve, mats, StrainPath(-60.0, 6000.0),
                       ExplicitOptions(dt=2e-9, kernel=kernel, assembly=assembly))


def by_position(comm, m, cols: dict) -> dict:
    """Per-cell columns of model m from every rank, sorted by cell midpoint (key: its grid index)."""
    mid = dolfinx.mesh.compute_midpoints(m.mesh, 2, m.cells)[:, :2]
    cols = {"key": np.rint(mid / m.lengths * 2 ** 30).astype(np.int64), **cols}
    g = {k: np.concatenate(comm.allgather(np.asarray(v))) for k, v in cols.items()}
    srt = np.lexsort((g["key"][:, 1], g["key"][:, 0]))
    return {k: v[srt] for k, v in g.items()}


def main(out):
    comm = MPI.COMM_WORLD
    ref = model(comm, "numpy")
    ref.step(500)
    a = ref.state_dict()
    res = {}
    runs = {}
    for asm in ("scatter", "deterministic"):
        m = runs[asm] = model(comm, "compiled", asm)
        m.step(500)
        b = m.state_dict()
        for k in ("u_r", "v_r", "v_prev"):
            res[f"rel_{asm}_{k}"] = rel(comm, b[k], a[k])
        res[f"rel_{asm}_eps"] = rel(comm, m.eps, ref.eps)
        res[f"rel_{asm}_sig"] = rel(comm, m.sig, ref.sig)
        for k in HISTORY:
            res[f"rel_{asm}_{k}"] = rel(comm, b[f"law_{k}"], a[f"law_{k}"])
    res["damaged"] = comm.allreduce(int(np.count_nonzero(ref.state.omega > 0.5)))
    res["crushed"] = comm.allreduce(int(np.count_nonzero(ref.state.omega_c > 0.1)))
    # deterministic assembly: per-cell fields by cell position (u at the vertices, by position)
    det = runs["deterministic"]
    nodes = np.asarray(det.V.dofmap.list)[det.cells]
    X = det.mesh.geometry.x[np.asarray(det.mesh.geometry.dofmaps[0])[det.cells], :2]   # exact, any partition
    order = np.lexsort((X[:, :, 1], X[:, :, 0]), axis=1)
    u = det.ops.full_from_red(det.u_r)[nodes]
    u = np.take_along_axis(u, order[:, :, None], axis=1).reshape(det.nc, 6)
    cols = {"eps": det.eps.T, "sig": det.sig.T, "u_vertices": u,
            **{k: getattr(det.state, k)[:, None] for k in HISTORY}, "numpy_sig": ref.sig.T}
    for k, v in by_position(comm, det, cols).items():
        res[k if k in ("key", "numpy_sig") else f"det_{k}"] = v
    # a gmsh cell (two phases, unstructured, the rounded power-iteration dt): deterministic again
    g = ExplicitRVE(meshmod.load(ROOT / "meshes" / "rectangular_95.msh", comm=comm), MaterialSet(),
                    StrainPath(30.0, 3000.0), ExplicitOptions(kernel="compiled", assembly="deterministic"))
    g.step(400)
    res["gmsh_dt"] = g.dt
    res["gmsh_damaged"] = comm.allreduce(int(np.count_nonzero(g.state.omega > 0)))
    gcols = {"sig": g.sig.T, "eps": g.eps.T, **{k: getattr(g.state, k)[:, None] for k in HISTORY}}
    for k, v in by_position(comm, g, gcols).items():
        res[f"gmsh_{k}"] = v
    if comm.rank == 0:
        np.savez(out, **res)


if __name__ == "__main__":
    main(sys.argv[1])
