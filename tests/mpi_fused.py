"""MPI check script for rvehom.fused: 500 steps of the two-phase, compressive-law cell with the
numpy path and both fused variants on any rank count; differences and the deterministic
variant's per-cell fields (sorted by cell position) to an npz file.

Usage: mpirun -n N python tests/mpi_fused.py out.npz
"""

import sys

import numpy as np

import dolfinx_solver  # noqa: F401
import dolfinx
from mpi4py import MPI

from rvehom import fused
from rvehom.explicit import ExplicitOptions, ExplicitRVE
from rvehom.loading import StrainPath
from rvehom.materials import ceramic, polymer
from rvehom.periodic import box_rve

L = 0.0204
STATE = ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc")


def rel(comm, a, b) -> float:
    """Global max |a - b| / max |b| over the ranks (NaN entries must coincide and are skipped)."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    ok = np.isfinite(b)
    if not np.array_equal(ok, np.isfinite(a)):
        return np.inf
    d = comm.allreduce(float(np.max(np.abs(a[ok] - b[ok]), initial=0.0)), op=MPI.MAX)
    s = comm.allreduce(float(np.max(np.abs(b[ok]), initial=0.0)), op=MPI.MAX)
    return 0.0 if s == 0 else d / s


def main(out):
    comm = MPI.COMM_WORLD
    tile = lambda m: (np.abs(m[0] - L / 2) < 0.3 * L) & (np.abs(m[1] - L / 2) < 0.3 * L)  # noqa: E731
    rve = box_rve((12, 12), lengths=(L, L), comm=comm, ceramic=tile, diagonal="crossed")
    mats = {1: ceramic(G_f_given=400.0, f_c=1.2e9), 2: polymer()}
    model = ExplicitRVE(rve, mats, StrainPath(-60.0, 6000.0), ExplicitOptions(dt=2e-9))
    steppers = {v: fused.FusedExplicit(model, v) for v in fused.VARIANTS}
    model.step(500)
    res = {}
    a = model.state_dict()
    for v, fs in steppers.items():
        fs.step(500)
        b = fs.state_dict()
        e, s = fs.cell_fields()
        res[f"rel_{v}_u"] = rel(comm, b["u_r"], a["u_r"])
        res[f"rel_{v}_v"] = rel(comm, b["v_r"], a["v_r"])
        res[f"rel_{v}_eps"] = rel(comm, e, model.eps)
        res[f"rel_{v}_sig"] = rel(comm, s, model.sig)
        for k in STATE:
            res[f"rel_{v}_{k}"] = rel(comm, b[f"damage_{k}"], a[f"damage_{k}"])
    res["damaged"] = comm.allreduce(int(np.count_nonzero(a["damage_omega"] > 0.5)))
    res["crushed"] = comm.allreduce(int(np.count_nonzero(a["damage_omega_c"] > 0.1)))
    # deterministic variant: per-cell fields by cell position
    fd = steppers["deterministic"]
    c = fd.cells
    mid = dolfinx.mesh.compute_midpoints(model.mesh, 2, model.cells)[:, :2]
    key = np.rint(mid / L * 2 ** 30).astype(np.int64)
    e, s = fd.cell_fields()
    st = fd.state_dict()
    uv = fd._u.reshape(-1, 2)[c.nodes.reshape(-1, 3)[c.rows].astype(np.int64)].reshape(model.nc, 6)
    cols = {"key": key, "eps": e.T, "sig": s.T, "u_vertices": uv, **{k: st[f"damage_{k}"][:, None] for k in STATE},
            "numpy_sig": model.sig.T}
    gathered = {k: np.concatenate(comm.allgather(np.asarray(v))) for k, v in cols.items()}
    order = np.lexsort((gathered["key"][:, 1], gathered["key"][:, 0]))
    for k, v in gathered.items():
        res[k if k in ("key", "numpy_sig") else f"det_{k}"] = v[order]
    for j in range(3):
        res[f"det_eps{j}"], res[f"det_sig{j}"] = res["det_eps"][:, j], res["det_sig"][:, j]
    if comm.rank == 0:
        np.savez(out, **res)


if __name__ == "__main__":
    main(sys.argv[1])
