"""The DOLFINx/MPI side of discrete fracture: global arrays of a distributed mesh and back.

`crack.topology` works on global arrays. On a distributed DOLFINx mesh the hook gathers
the (small) global cell/node arrays to every rank (allgather: each rank then runs the same
deterministic split), builds the new mesh from rank 0's copy with
`dolfinx.mesh.create_mesh` (DOLFINx's partitioner redistributes it), and moves state by
global ids: cells by `topology.original_cell_index`, nodes by
`geometry.input_global_indices`. Runs at insertion events and for outputs only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import basix.ufl
import dolfinx
import ufl
from dolfinx import mesh as dmesh

from ..errors import InputError
from ..mesh import RVEMesh
from ..periodic import PeriodicMap

#: facet tags of the cell's sides: tag -> (axis, which side: 0 lower, 1 upper)
SIDE_TAGS = {11: (0, 0), 12: (0, 1), 13: (1, 0), 14: (1, 1)}


def allgather_concat(comm, a: np.ndarray) -> np.ndarray:
    """Concatenate the arrays of all ranks (rank order) on every rank."""
    parts = comm.allgather(np.ascontiguousarray(a))
    return np.concatenate(parts, axis=0) if parts else a


def global_lookup(comm, n: int, keys_owned: np.ndarray, values_owned: np.ndarray) -> np.ndarray:
    """(n,) int64 table on every rank: table[key] = value from each rank's owned pairs, -1 elsewhere."""
    table = np.full(n, -1, dtype=np.int64)
    table[allgather_concat(comm, np.asarray(keys_owned, dtype=np.int64))] = \
        allgather_concat(comm, np.asarray(values_owned, dtype=np.int64))
    return table


@dataclass
class GlobalMesh:
    """Replicated global arrays of a distributed P1 mesh in a fixed (rank independent) order."""

    cells: np.ndarray          # (nc, 3) global node ids, row = original cell index
    coords: np.ndarray         # (nn, 2) m, row = global node id
    tags: np.ndarray           # (nc,) phase tag per cell
    input_ids: np.ndarray      # (nn,) the mesh's input node index of each global node id


def owned_cell_ids(mesh) -> np.ndarray:
    """Original (input) index of each owned cell of mesh."""
    n = mesh.topology.index_map(mesh.topology.dim).size_local
    return np.asarray(mesh.topology.original_cell_index[:n], dtype=np.int64)


def node_ids(mesh, input_ids: np.ndarray | None = None) -> np.ndarray:
    """Global node id of every local geometry node (owned + ghost).

    input_ids: sorted input indices defining the global numbering (None: the input
    indices themselves, as for a mesh built by rebuild_mesh).
    """
    inp = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    if input_ids is None:
        return inp
    return np.searchsorted(input_ids, inp)


def gather_mesh(mesh, cell_tags) -> GlobalMesh:
    """The global cells/coords/tags of a distributed mesh, on every rank."""
    comm = mesh.comm
    tdim = mesh.topology.dim
    n_own = mesh.topology.index_map(tdim).size_local
    gdm = mesh.geometry.dofmaps[0][:n_own]
    inp = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    x = mesh.geometry.x[:, :2]
    cid = owned_cell_ids(mesh)
    tag = np.zeros(len(mesh.topology.original_cell_index), dtype=np.int32)
    if cell_tags is not None:
        tag[cell_tags.indices] = cell_tags.values
    all_cid = allgather_concat(comm, cid)
    all_cells_inp = allgather_concat(comm, inp[gdm])
    all_tags = allgather_concat(comm, tag[:n_own])
    all_inp = allgather_concat(comm, inp)
    all_x = allgather_concat(comm, x)
    input_ids, first = np.unique(all_inp, return_index=True)
    coords = all_x[first]
    nc = len(all_cid)
    cells = np.empty((nc, 3), dtype=np.int64)
    cells[all_cid] = np.searchsorted(input_ids, all_cells_inp)
    tags = np.empty(nc, dtype=np.int32)
    tags[all_cid] = all_tags
    return GlobalMesh(cells, coords, tags, input_ids)


def _side_facet_tags(msh, x0, L) -> dmesh.MeshTags:
    """Facet tags 11-14 on the exterior facets lying on the cell's sides (by location)."""
    tdim = msh.topology.dim
    tol = 1e-9 * float(L.max())
    fac, val = [], []
    for tag, (ax, side) in SIDE_TAGS.items():
        v = x0[ax] + side * L[ax]
        f = dmesh.locate_entities_boundary(msh, tdim - 1, lambda p, ax=ax, v=v: np.abs(p[ax] - v) < tol)
        fac.append(f)
        val.append(np.full(len(f), tag, np.int32))
    fac, val = np.concatenate(fac), np.concatenate(val)
    order = np.argsort(fac, kind="stable")
    ft = dmesh.meshtags(msh, tdim - 1, fac[order].astype(np.int32), val[order])
    ft.name = "sides"
    return ft


def rebuild_mesh(comm, cells, coords, tags, x0, lengths, path=None, sha256=None) -> RVEMesh:
    """A new distributed RVEMesh from global arrays (rank 0's copy is used), same cell order.

    Cell tags come from `tags` through original_cell_index; facet tags 11-14 are the
    exterior facets on the cell's sides (crack faces inside the cell get none).
    """
    tdim = 2
    if comm.rank == 0:
        c = np.asarray(cells, dtype=np.int64)
        x = np.asarray(coords, dtype=np.float64)[:, :2]
    else:
        c = np.zeros((0, 3), dtype=np.int64)
        x = np.zeros((0, 2), dtype=np.float64)
    # a fresh ufl domain (sharing the old one would confuse forms between the two meshes)
    domain = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))
    msh = dmesh.create_mesh(comm, c, domain, x)
    ncl = msh.topology.index_map(tdim).size_local + msh.topology.index_map(tdim).num_ghosts
    oci = np.asarray(msh.topology.original_cell_index, dtype=np.int64)[:ncl]
    tags = np.asarray(tags)
    ct = dmesh.meshtags(msh, tdim, np.arange(ncl, dtype=np.int32), tags[oci].astype(np.int32))
    ct.name = "phase"
    msh.topology.create_connectivity(tdim - 1, tdim)
    x0 = np.asarray(x0, float)
    L = np.asarray(lengths, float)
    ft = _side_facet_tags(msh, x0, L)
    return RVEMesh(mesh=msh, cell_tags=ct, facet_tags=ft, path=path, sha256=sha256,
                   x0=tuple(map(float, x0)), lengths=tuple(map(float, L)),
                   report={"cells": int(comm.allreduce(msh.topology.index_map(tdim).size_local)),
                           "cracked": True})


def p1_space(mesh):
    """The P1 vector space the explicit model builds on mesh (same construction, same numbering)."""
    return dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))


def dof_node_ids(V, geom_node_ids: np.ndarray) -> np.ndarray:
    """Global node id of every local node (owned + ghost) of a P1 space V on its mesh."""
    mesh = V.mesh
    imap = V.dofmap.index_map
    n_loc = imap.size_local + imap.num_ghosts
    out = np.full(n_loc, -1, dtype=np.int64)
    dl = V.dofmap.list
    gl = mesh.geometry.dofmaps[0]
    if dl.shape != gl.shape:
        raise InputError("function space degree", dl.shape[1], "P1 (same nodes as the geometry)")
    out[dl.ravel()] = geom_node_ids[gl.ravel()]
    return out


def gather_nodal(comm, values_local: np.ndarray, ids_local: np.ndarray, n_owned: int, n_global: int) -> np.ndarray:
    """Global (n_global, ...) array from the owned rows of a local nodal array, on every rank."""
    return gather_cellwise(comm, np.asarray(values_local)[:n_owned], np.asarray(ids_local)[:n_owned], n_global)


def gather_cellwise(comm, values_owned: np.ndarray, cell_ids_owned: np.ndarray, n_global: int) -> np.ndarray:
    """Global (n_global, ...) array, row = global id (e.g. original cell index), from owned rows."""
    v = np.asarray(values_owned)
    ids = allgather_concat(comm, np.asarray(cell_ids_owned))
    vals = allgather_concat(comm, v)
    out = np.zeros((n_global,) + v.shape[1:], dtype=v.dtype)
    out[ids] = vals
    return out


def class_periodic_map(V, rve, node_ids_local: np.ndarray, master_global: np.ndarray) -> PeriodicMap:
    """The PeriodicMap pairing nodes by class (master_global: crack node id -> master id,
    see topology.class_masters) instead of by coordinates, through PeriodicMap.from_masters."""
    comm = V.mesh.comm
    imap = V.dofmap.index_map
    n_owned = imap.size_local
    n_loc = n_owned + imap.num_ghosts
    glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
    ids = np.asarray(node_ids_local[:n_loc], dtype=np.int64)
    # V-global index of every crack node id (owned nodes answer)
    glob_of_id = global_lookup(comm, len(master_global), ids[:n_owned], glob[:n_owned])
    return PeriodicMap.from_masters(V, rve, glob_of_id[np.asarray(master_global, dtype=np.int64)[ids]])
