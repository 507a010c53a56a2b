"""A binary copy of a checked .msh next to it, keyed by the file's SHA-256, for fast re-reads.

Reading a large 3D .msh costs about as much as its elastic solve: at 1.65M tetrahedra (1.03M
P1 dofs) on 2 ranks gmsh's reader took 4-6 s, the file checks (rvehom.mshcheck) 19-33 s and
DOLFINx's distribution (model_to_mesh) 36-60 s, most of it the dual graph built on the rank
that holds every cell and the SCOTCH partition (bench/RESULTS.md "3D elastic", "Mesh reading";
docs/3d.md). `rvehom.mesh.load` therefore keeps, next to ``cell.msh``:

- ``cell.msh.<sha16>.npz``: the node coordinates, the cells and facets with their tags exactly
  as ``dolfinx.io.gmsh.model_to_mesh`` extracts them, and the check report (written with the
  check thresholds it used: other thresholds are a miss);
- ``cell.msh.<sha16>.part<R>.npz``: the cell partition DOLFINx computed for R ranks (read only
  with its copy: another DOLFINx version is a miss of the copy, which is then rewritten).

A cached read builds the mesh with ``dolfinx.mesh.create_mesh`` from the same arrays on rank
0 and, when the partition for this number of ranks is stored, hands it to DOLFINx instead of
recomputing it (the default partitioner is deterministic: the partition is the one it would
compute). The distributed mesh is therefore the same as the .msh path's (tested: same
geometry, cell order, tags and C*). The cache is keyed by the file's hash (the file is hashed
on every read), so an edited .msh is a miss; a stale copy of an older version is deleted
when the new one is written. Nothing is written when the folder is not writable (the report
says so).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

#: bump when the stored arrays or report change meaning
CACHE_VERSION = 1
#: automatic caching (``load(cache=None)``): 3D files with at least this many cells (smaller
#: files read in a few seconds; the committed test meshes stay without a copy next to them)
CACHE_MIN_CELLS = 200_000


def cache_file(path: Path, sha: str) -> Path:
    """The cached copy of ``path`` whose content hashes to ``sha``."""
    return path.parent / f"{path.name}.{sha[:16]}.npz"


def partition_file(path: Path, sha: str, ranks: int) -> Path:
    """The stored cell partition of ``path`` for ``ranks`` ranks."""
    return path.parent / f"{path.name}.{sha[:16]}.part{ranks}.npz"


def check_key(periodic_tol_rel: float, min_angle_deg: float, require_phases: bool) -> str:
    """The check thresholds a cached report was made with, and the DOLFINx version (whose
    partitioner made the stored partitions), as JSON."""
    import dolfinx
    return json.dumps({"version": CACHE_VERSION, "dolfinx": dolfinx.__version__,
                       "periodic_tol_rel": float(periodic_tol_rel),
                       "min_angle_deg": float(min_angle_deg), "require_phases": bool(require_phases)},
                      sort_keys=True)


def read(path: Path, sha: str, key: str) -> dict | None:
    """The cached arrays and report of ``path`` (rank 0), or None (missing, other thresholds,
    other hash, unreadable)."""
    f = cache_file(path, sha)
    if not f.exists():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("sha256") != sha or meta.get("key") != key:
                return None
            out = {k: z[k] for k in ("x", "cells", "cell_values", "facets", "facet_values")}
    except Exception:  # noqa: BLE001 - a damaged copy is a miss, the .msh is read instead
        return None
    out.update(meta)
    out["report"] = _int_keys(meta["report"])
    return out


def _int_keys(o):
    """JSON turned the report's integer keys (tags) into strings: turn them back."""
    if isinstance(o, dict):
        return {(int(k) if isinstance(k, str) and k.lstrip("-").isdigit() else k): _int_keys(v)
                for k, v in o.items()}
    if isinstance(o, list):
        return [_int_keys(v) for v in o]
    return o


def extract(model) -> dict | None:
    """The arrays model_to_mesh would use from the current gmsh model, or None when the model
    has more than one cell or facet type (not cacheable)."""
    from dolfinx.io import gmsh as dgmsh
    x = dgmsh.extract_geometry(model)
    topologies, _ = dgmsh.extract_topology_and_markers(model)
    by_dim: dict[int, list] = {}
    for etype, t in topologies.items():
        dim = model.mesh.getElementProperties(etype)[1]
        by_dim.setdefault(dim, []).append((etype, t))
    tdim = max(by_dim)
    if len(by_dim[tdim]) != 1 or len(by_dim.get(tdim - 1, [])) != 1 or len(by_dim) != 2:
        return None
    (cell_type, c), = by_dim[tdim]
    (_, f), = by_dim[tdim - 1]
    return {"x": x, "cells": np.asarray(c["topology"], dtype=np.int64),
            "cell_values": np.asarray(c["cell_data"], dtype=np.int32),
            "facets": np.asarray(f["topology"], dtype=np.int64),
            "facet_values": np.asarray(f["cell_data"], dtype=np.int32), "gmsh_cell_type": int(cell_type)}


def _atomic_savez(target: Path, **arrays) -> None:
    """np.savez to a temporary name in the same folder, then rename (no half-written copy)."""
    tmp = target.parent / f".{target.name}.{os.getpid()}.tmp.npz"
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write(path: Path, sha: str, key: str, arrays: dict, report: dict, problems: list) -> str:
    """Store the copy (rank 0); delete copies of other versions of the file and every stored
    partition (made for the copy being replaced). Returns what was
    done (for the report): 'written' or 'not written: <reason>'."""
    meta = {"sha256": sha, "key": key, "report": report, "problems": problems,
            "gmsh_cell_type": arrays["gmsh_cell_type"]}
    try:
        _atomic_savez(cache_file(path, sha), meta=np.array(json.dumps(meta)),
                      **{k: arrays[k] for k in ("x", "cells", "cell_values", "facets", "facet_values")})
        keep = cache_file(path, sha).name
        for old in path.parent.glob(f"{path.name}.*.npz"):  # older versions, their partitions
            if old.name != keep:
                old.unlink(missing_ok=True)
    except Exception as e:  # noqa: BLE001 - only a speed-up: never fail a load
        return f"not written: {type(e).__name__}: {e}"
    return "written"


def read_partition(path: Path, sha: str, ranks: int, n_cells: int):
    """(destinations, offsets) of the stored partition for ``ranks`` ranks, or None."""
    f = partition_file(path, sha, ranks)
    if not f.exists():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            dest, offs = z["dest"].astype(np.int32), z["offsets"].astype(np.int32)
    except Exception:  # noqa: BLE001 - recomputed instead
        return None
    if len(offs) != n_cells + 1 or (len(dest) and (dest.min() < 0 or dest.max() >= ranks)):
        return None
    return dest, offs


def write_partition(path: Path, sha: str, ranks: int, dest: np.ndarray, offsets: np.ndarray) -> None:
    """Store a partition (rank 0); a folder that is not writable is ignored."""
    try:
        _atomic_savez(partition_file(path, sha, ranks), dest=np.asarray(dest, np.int32),
                      offsets=np.asarray(offsets, np.int32))
    except Exception:  # noqa: BLE001 - only a speed-up: never fail a load (or hang the other ranks)
        pass


class Partitioner:
    """DOLFINx's default cell partitioner (GhostMode.none), recording what it returns; or, given
    a stored partition, returning that on the input rank (and nothing elsewhere) without
    building the dual graph."""

    def __init__(self, stored=None):
        import dolfinx
        self.stored = stored
        self.default = None if stored is not None else dolfinx.mesh.create_cell_partitioner(
            dolfinx.mesh.GhostMode.none, 2)
        self.recorded = None

    def __call__(self, comm, nparts, cell_types, cells):
        from dolfinx.cpp.graph import AdjacencyList_int32
        if self.stored is not None:
            n_local = sum(len(c) for c in cells)
            if n_local == 0:
                return AdjacencyList_int32(np.zeros(0, np.int32), np.zeros(1, np.int32))
            return AdjacencyList_int32(*self.stored)
        r = self.default(comm, nparts, cell_types, cells)
        self.recorded = (np.array(r.array, dtype=np.int32), np.array(r.offsets, dtype=np.int32))
        return r


def build_mesh(comm, root: int, arrays: dict | None, gdim: int, partitioner=None):
    """(mesh, cell tags, facet tags) from cached arrays on ``root`` (None elsewhere), as
    dolfinx.io.gmsh.model_to_mesh builds them from the gmsh model (same calls, same order)."""
    import dolfinx
    from dolfinx import cpp as _cpp
    from dolfinx.graph import adjacencylist
    from dolfinx.io import gmsh as dgmsh
    from dolfinx.io.utils import distribute_entity_data

    gtype = comm.bcast(int(arrays["gmsh_cell_type"]) if comm.rank == root else None, root=root)
    ufl_domain = dgmsh.ufl_mesh(gtype, gdim, dtype=dolfinx.default_real_type)
    num_nodes = ufl_domain.ufl_coordinate_element().basix_element.dim
    tdim = ufl_domain.ufl_cell().topological_dimension
    if comm.rank == root:
        perm = dgmsh.cell_perm_array(_cpp.mesh.to_type(str(ufl_domain.ufl_cell())), num_nodes)
        cells = arrays["cells"][:, perm].copy().flatten().reshape(-1, num_nodes)
        x = arrays["x"]
        cv, fc, fv = arrays["cell_values"], arrays["facets"], arrays["facet_values"]
    else:
        cells = np.empty((0, num_nodes), dtype=np.int64)
        x = np.empty([0, gdim], dtype=dolfinx.default_real_type)
        cv = np.empty((0,), dtype=np.int32)
        fc, fv = np.empty((0, tdim), dtype=np.int64), np.empty((0,), dtype=np.int32)
    mesh = dolfinx.mesh.create_mesh(comm, cells, ufl_domain, x[:, :gdim].astype(dolfinx.default_real_type, copy=False),
                                    partitioner, max_facet_to_cell_links=2)
    tags = []
    for dim, ent, val in ((tdim, arrays["cells"] if comm.rank == root else cells, cv), (tdim - 1, fc, fv)):
        local_e, local_v = distribute_entity_data(mesh, dim, np.asarray(ent, dtype=np.int64), np.asarray(val, np.int32))
        mesh.topology.create_connectivity(dim, tdim)
        et = dolfinx.mesh.meshtags_from_entities(mesh, dim, adjacencylist(local_e), local_v.astype(np.int32, copy=False))
        tags.append(et)
    return mesh, tags[0], tags[1]
