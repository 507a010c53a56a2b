"""MPI check script: field files written on N ranks read back (rank 0) equal the in-memory fields.

Usage: mpirun -n N python tests/mpi_fields.py MESH OUTDIR result.json

Elastic (periodic, every load case) and a short strength run: the in-memory values are gathered
on rank 0 with their node coordinates / cell midpoints and matched to the file's by position.
"""

import json
import sys
from pathlib import Path

import numpy as np

import dolfinx_solver  # noqa: F401
import dolfinx
from mpi4py import MPI

from rvehom import mesh as rmesh
from rvehom.elastic import homogenise
from rvehom.fields import elastic_frames, read_fields, write_elastic_fields
from rvehom.materials import MaterialSet
from rvehom.strength import StrengthParams, run_strength


def gather(comm, X, V):
    """(positions, values) of every rank on rank 0 (None elsewhere)."""
    xs, vs = comm.gather(np.asarray(X)), comm.gather(np.asarray(V))
    return (np.concatenate(xs), np.concatenate(vs)) if comm.rank == 0 else (None, None)


def order(X):
    """Row order of positions, rounded to 1e-12 of the cell (robust to the last bits)."""
    key = np.round(X / np.abs(X).max() * 1e12).astype(np.int64)
    return np.lexsort(key.T[::-1])


def match_err(Xm, Vm, Xf, Vf):
    """max |V_memory - V_file| after matching the rows by position; position mismatch too."""
    a, b = order(Xm), order(Xf)
    if len(a) != len(b):
        return np.inf, np.inf
    return float(np.abs(Vm[a] - Vf[b]).max()), float(np.abs(Xm[a] - Xf[b]).max())


def nodal(u):
    """Owned node coordinates and values of a P1 vector Function (gdim components)."""
    V = u.function_space
    n = V.dofmap.index_map.size_local
    d = V.mesh.geometry.dim
    return V.tabulate_dof_coordinates()[:n, :d], u.x.array.reshape(-1, d)[:n]


def cellwise(f, msh):
    """Owned cell midpoints and the DG0 values (rows) of f."""
    tdim = msh.topology.dim
    n = msh.topology.index_map(tdim).size_local
    cells = np.arange(n, dtype=np.int32)
    bs = f.function_space.dofmap.index_map_bs
    dofs = f.function_space.dofmap.list[cells, 0]
    return dolfinx.mesh.compute_midpoints(msh, tdim, cells)[:, :msh.geometry.dim], \
        f.x.array.reshape(-1, bs)[dofs]


def corner_values(X, U, cells_nodes):
    """Per cell its vertices' values (sorted by vertex position), flattened: a cell-wise view of a
    nodal field that holds on a split (fractured) mesh, whose duplicated nodes share positions."""
    P = X[cells_nodes]                                     # (n, k, gdim)
    key = np.round(P / np.abs(X).max() * 1e9)
    out = np.empty((len(cells_nodes), cells_nodes.shape[1] * U.shape[1]))
    for c in range(len(cells_nodes)):
        o = np.lexsort(key[c].T[::-1])
        out[c] = U[cells_nodes[c][o]].ravel()
    return out


def file_midpoints(d, gdim):
    g = d["geometry"][:, :gdim]
    return g[d["topology"]].mean(axis=1)


def main(mesh_path, out_dir, out_json):
    comm = MPI.COMM_WORLD
    out_dir = Path(out_dir)
    rve = rmesh.load(mesh_path, comm=comm)
    mats = MaterialSet()
    res = {"ranks": comm.size, "elastic": [], "strength": {}}
    r = homogenise(rve, mats, keep_fields=True)
    idx = write_elastic_fields(rve, mats, r, out_dir / "elastic")
    frames = elastic_frames(rve, mats, r.fields)
    gdim = rve.mesh.geometry.dim
    for j, (entry, funcs) in enumerate(zip(idx["files"], frames)):
        u, eps, sig, phase = funcs
        gu = gather(comm, *nodal(u))
        ge, gs, gp = (gather(comm, *cellwise(f, rve.mesh)) for f in (eps, sig, phase))
        if comm.rank == 0:
            d = read_fields(out_dir / "elastic" / entry["file"])
            fr = d["frames"][0]
            mid = file_midpoints(d, gdim)
            g = d["geometry"][:, :gdim]
            # the file's volume-averaged stress is the column of C* (an independent check)
            p = g[d["topology"]]
            area = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                                - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
            S = fr["stress"].reshape(-1, 3, 3)
            avg = [float((S[:, i, k] * area).sum() / area.sum()) for i, k in ((0, 0), (1, 1), (0, 1))]
            res["elastic"].append({
                "case": entry["case"], "times": d["times"],
                "u": match_err(*gu, g, fr["u"][:, :gdim]), "strain": match_err(*ge, mid, fr["strain"]),
                "stress": match_err(*gs, mid, fr["stress"]), "phase": match_err(*gp, mid, fr["phase"]),
                "avg_stress": avg, "C_column": [float(v) for v in r.C[:, j]],
                "n_nodes": len(g), "n_cells": len(mid)})
    # a short strength run, no refinement: the last frame against the model's final state
    params = StrengthParams(rate=1000.0, strain_end=1.2e-3, n_output=4, refine=False,
                            fields=str(out_dir / "strength"))
    sr = run_strength(rve, mats, params, out_dir / "curve.csv")
    m = sr.model
    t_last = sr.hist.rows[-1]["t"]
    n_own = m.ops.n_nodes_owned
    X = m.V.tabulate_dof_coordinates()[:n_own, :gdim]
    U = (m.full_displacement() - (m.t - t_last) * m.full_velocity())[:n_own]
    gu = gather(comm, X, U)
    mids = dolfinx.mesh.compute_midpoints(m.mesh, m.dim, m.cells)[:, :gdim]
    ge = gather(comm, mids, m.eps.T.copy())
    gs = gather(comm, mids, m.sig.T.copy())
    gd = gather(comm, mids, m.damage_field()[:, None].copy())
    if comm.rank == 0:
        info = sr.result["fields"]
        d = read_fields(out_dir / "strength" / info["files"][-1]["file"])
        fr = d["frames"][-1]
        mid = file_midpoints(d, gdim)
        E = fr["strain"].reshape(-1, 3, 3)
        S = fr["stress"].reshape(-1, 3, 3)
        res["strength"] = {
            "times": d["times"], "row_times": [row["t"] for row in sr.hist.rows], "files": len(info["files"]),
            "u": match_err(*gu, d["geometry"][:, :gdim], fr["u"][:, :gdim]),
            "strain": match_err(ge[0], ge[1], mid, np.column_stack([E[:, 0, 0], E[:, 1, 1], 2 * E[:, 0, 1]])),
            "stress": match_err(gs[0], gs[1], mid, np.column_stack([S[:, 0, 0], S[:, 1, 1], S[:, 0, 1]])),
            "damage": match_err(*gd, mid, fr["damage"]),
            "scale": {"u": float(np.abs(gu[1]).max()), "strain": float(np.abs(ge[1]).max()),
                      "stress": float(np.abs(gs[1]).max()), "damage": float(np.abs(gd[1]).max())}}
    # a fractured run: one file per mesh stage; the last one holds the split mesh
    from rvehom.crack.hook import FractureParams
    params = StrengthParams(rate=1000.0, strain_end=1.3e-3, n_output=4, refine=False,
                            fields=str(out_dir / "fracture"), fracture=FractureParams())
    sr = run_strength(rve, mats, params, out_dir / "curve_fracture.csv")
    m = sr.model
    t_last = sr.hist.rows[-1]["t"]
    U = m.full_displacement() - (m.t - t_last) * m.full_velocity()       # local nodes, V dof order
    X = m.V.tabulate_dof_coordinates()[:, :gdim]
    corners = corner_values(X, U, m.V.dofmap.list[m.cells])
    mids = dolfinx.mesh.compute_midpoints(m.mesh, m.dim, m.cells)[:, :gdim]
    gc = gather(comm, mids, corners)
    gd = gather(comm, mids, m.damage_field()[:, None].copy())
    gs = gather(comm, mids, m.sig.T.copy())
    opened = sr.hist.rows[-1].get("opened_facets", 0)
    if comm.rank == 0:
        info = sr.result["fields"]
        d = read_fields(out_dir / "fracture" / info["files"][-1]["file"])
        fr = d["frames"][-1]
        g = d["geometry"][:, :gdim]
        mid = file_midpoints(d, gdim)
        S = fr["stress"].reshape(-1, 3, 3)
        res["fracture"] = {
            "files": len(info["files"]), "opened_facets": opened, "n_nodes_file": len(g),
            "last_time": d["times"][-1], "row_time": t_last,
            "u_corners": match_err(gc[0], gc[1], mid, corner_values(g, fr["u"][:, :gdim], d["topology"])),
            "damage": match_err(*gd, mid, fr["damage"]),
            "stress": match_err(gs[0], gs[1], mid, np.column_stack([S[:, 0, 0], S[:, 1, 1], S[:, 0, 1]])),
            "scale": {"u": float(np.abs(gc[1]).max()), "stress": float(np.abs(gs[1]).max())}}
        Path(out_json).write_text(json.dumps(res))


if __name__ == "__main__":
    main(*sys.argv[1:4])
