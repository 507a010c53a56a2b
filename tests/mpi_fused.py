"""MPI check script for rvehom.fused: 500 steps of the two-phase, compressive-law cell on the
numpy path and with the compiled kernel's two force assemblies, on any rank count; the
differences and the deterministic assembly's per-cell fields (sorted by cell position) to npz.

Usage: mpirun -n N python tests/mpi_fused.py out.npz
"""

import sys

import numpy as np

import dolfinx_solver  # noqa: F401
import dolfinx
from mpi4py import MPI

from rvehom.explicit import ExplicitOptions, ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import ceramic, polymer
from rvehom.periodic import box_rve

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
    mid = dolfinx.mesh.compute_midpoints(det.mesh, 2, det.cells)[:, :2]
    key = np.rint(mid / L * 2 ** 30).astype(np.int64)
    nodes = np.asarray(det.V.dofmap.list)[det.cells]
    X = det.ops.X[nodes]
    order = np.lexsort((X[:, :, 1], X[:, :, 0]), axis=1)
    u = det.ops.full_from_red(det.u_r)[nodes]
    u = np.take_along_axis(u, order[:, :, None], axis=1).reshape(det.nc, 6)
    cols = {"key": key, "eps": det.eps.T, "sig": det.sig.T, "u_vertices": u,
            **{k: getattr(det.state, k)[:, None] for k in HISTORY}, "numpy_sig": ref.sig.T}
    gathered = {k: np.concatenate(comm.allgather(np.asarray(v))) for k, v in cols.items()}
    srt = np.lexsort((gathered["key"][:, 1], gathered["key"][:, 0]))
    for k, v in gathered.items():
        res[k if k in ("key", "numpy_sig") else f"det_{k}"] = v[srt]
    if comm.rank == 0:
        np.savez(out, **res)


if __name__ == "__main__":
    main(sys.argv[1])
