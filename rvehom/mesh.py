"""Periodic unit-cell meshes in DOLFINx: read any contract-following .msh (2D or 3D) and check it.

The tag contract, 2D: physical surfaces 1 ``ceramic``, 2 ``polymer``; physical curves 11
left, 12 right, 13 bottom, 14 top; linear triangles. 3D: physical volumes 1, 2; physical
surfaces 11 x-, 12 x+, 13 y-, 14 y+, 15 z-, 16 z+; linear tetrahedra. Opposite sides
periodic (node sets equal under translation by the cell lengths). Units are metres.

``inspect_msh`` (rvehom.mshcheck, re-exported here) checks a file with gmsh + numpy alone
(rank 0); ``load`` runs the same checks, distributes the mesh with ``dolfinx.io.gmsh.model_to_mesh`` and cross-checks the
distributed mesh (global cell count, area per tag) against the file.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import geometry, geometry3d, meshcache
from .errors import InputError, MeshCheckError
# tags, thresholds and inspect_msh are re-exported: callers use rvehom.mesh for all of them
from .mshcheck import (AREA_TOL_REL, BOTTOM, CERAMIC, LEFT, MIN_ANGLE_DEG,  # noqa: F401
                       PERIODIC_TOL_REL, PHASE_TAGS, POLYMER, RIGHT, SIDE_TAGS, SIDE_TAGS_3D, TOP,
                       ZHIGH, ZLOW, cell_measure, gmsh_close, gmsh_session, inspect_model,
                       inspect_msh, measure_per_tag, open_model, periodic_mismatch, tet_geometry,
                       triangle_geometry, vf_problem)

# the names these helpers had here before rvehom.mshcheck (rvehom.refine imports them)
_periodic_mismatch, _triangle_geometry = periodic_mismatch, triangle_geometry

if TYPE_CHECKING:  # pragma: no cover
    import dolfinx


@dataclass
class RVEMesh:
    """A distributed periodic unit-cell mesh with its phase and side tags (SI units)."""

    mesh: "dolfinx.mesh.Mesh"
    cell_tags: "dolfinx.mesh.MeshTags"     # 1 ceramic, 2 polymer
    facet_tags: "dolfinx.mesh.MeshTags"    # 11 left, 12 right, 13 bottom, 14 top (, 15 z-, 16 z+)
    path: str | None
    sha256: str | None
    x0: tuple                              # low corner of the cell (m), 2 or 3 entries
    lengths: tuple                         # cell sizes (a, b[, c]) (m)
    report: dict = field(default_factory=dict)  # nodes, cells, vf, periodic_mismatch, ...

    @property
    def dim(self) -> int:
        """Geometric dimension of the cell (2 or 3)."""
        return len(self.lengths)

    @property
    def area(self) -> float:
        """Cell area a*b (m^2; the base area of a 3D cell)."""
        return self.lengths[0] * self.lengths[1]

    @property
    def volume(self) -> float:
        """Cell measure: area a*b (2D, m^2) or volume a*b*c (3D, m^3)."""
        return float(np.prod(self.lengths))

    @property
    def vf(self) -> float:
        """Measured ceramic area (2D) or volume (3D) fraction (-)."""
        return float(self.report["vf"])


# ----------------------------------------------------------------------------------------
# DOLFINx loading
# ----------------------------------------------------------------------------------------

def _local_measures(mesh) -> np.ndarray:
    """Areas (m^2, triangles) or volumes (m^3, tetrahedra) of the locally owned P1 cells."""
    tdim = mesh.topology.dim
    n = mesh.topology.index_map(tdim).size_local
    dm = mesh.geometry.dofmaps[0][:n]
    x = mesh.geometry.x[:, :tdim]
    s = triangle_geometry(x, dm)[0] if tdim == 2 else tet_geometry(x, dm)[0]
    return np.abs(s)


def distributed_summary(rve_mesh, cell_tags, facet_tags, comm) -> dict:
    """Global cell count, measure (area/volume) per tag and facet count per tag of a distributed mesh."""
    from mpi4py import MPI
    tdim = rve_mesh.topology.dim
    n_own = rve_mesh.topology.index_map(tdim).size_local
    meas = _local_measures(rve_mesh)
    idx, val = cell_tags.indices, cell_tags.values
    own = idx < n_own
    out = {"ranks": comm.size,
           "cells_global": rve_mesh.topology.index_map(tdim).size_global,
           "vertices_global": rve_mesh.topology.index_map(0).size_global}
    key = "area_per_tag" if tdim == 2 else "volume_per_tag"
    out[key] = {int(t): comm.allreduce(float(meas[idx[own & (val == t)]].sum()), op=MPI.SUM)
                for t in PHASE_TAGS}
    out["cells_per_tag"] = {int(t): comm.allreduce(int((own & (val == t)).sum()), op=MPI.SUM)
                            for t in PHASE_TAGS}
    if facet_tags is not None:
        n_fown = rve_mesh.topology.index_map(tdim - 1).size_local
        fi, fv = facet_tags.indices, facet_tags.values
        fo = fi < n_fown
        out["facets_per_tag"] = {int(t): comm.allreduce(int((fo & (fv == t)).sum()), op=MPI.SUM)
                                 for t in (SIDE_TAGS if tdim == 2 else SIDE_TAGS_3D)}
    return out


def load(path, comm=None, check: bool = True, periodic_tol_rel: float = PERIODIC_TOL_REL,
         min_angle_deg: float = MIN_ANGLE_DEG, require_phases: bool = True,
         expected_vf: float | None = None, vf_tol_rel: float = 0.005,
         cache: bool | None = None) -> RVEMesh:
    """Read a contract-following .msh on rank 0, check it, and distribute it over comm.

    Checks (2D / 3D): tags 1, 2 and 11-14 / 11-16 present (and nothing else), linear
    triangles / tetrahedra, every boundary edge / face tagged and on its side, opposite side
    nodes equal under translation (worst mismatch <= periodic_tol_rel x cell length), no
    inverted or zero-measure cells, cells tile the bounding rectangle / box, min angle
    (3D: dihedral) >= min_angle_deg, measured VF (vs expected_vf if given). Every rank
    raises the same MeshCheckError when a check fails (and ``check``).

    cache: keep / use a binary copy next to the file, keyed by its SHA-256 (rvehom.meshcache:
    the same mesh, checks and partition without gmsh, the checks or the partitioner); None:
    for 3D files of >= meshcache.CACHE_MIN_CELLS cells; False: never (not even read).
    ``report["cache"]`` says what happened (hit, written, off, ...).
    """
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)
    from dolfinx.io import gmsh as dgmsh
    from mpi4py import MPI

    from .provenance import file_sha256

    comm = MPI.COMM_WORLD if comm is None else comm
    path = Path(path)
    root = 0
    report, err, mine, prev = None, None, False, None
    cached, arrays, sha = None, None, None
    key = meshcache.check_key(periodic_tol_rel, min_angle_deg, require_phases)
    if comm.rank == root:
        try:
            sha = file_sha256(path) if path.exists() else None
            cached = meshcache.read(path, sha, key) if (sha and cache is not False) else None
            if cached is not None:
                report, problems = dict(cached["report"]), list(cached["problems"])
                report["cache"] = "hit"
            else:
                mine, prev = gmsh_session()
                open_model(path)
                report, problems = inspect_model(path, periodic_tol_rel, min_angle_deg,
                                                  require_phases)
                report["sha256"] = sha
                want = cache is True or (cache is None and report["dim"] == 3
                                         and report["cells"] >= meshcache.CACHE_MIN_CELLS)
                report["cache"] = "off"
                if want and not report["fatal"]:
                    import gmsh
                    arrays = meshcache.extract(gmsh.model)
                    report["cache"] = "not cacheable (mixed element types)" if arrays is None else \
                        meshcache.write(path, sha, key, arrays, dict(report), list(problems))
            problems = problems + vf_problem(report, expected_vf, vf_tol_rel)
            report["problems"] = problems
            if (check and problems) or report["fatal"]:
                err = "; ".join(problems)
        except MeshCheckError as e:
            err = e.problem
        except Exception as e:  # noqa: BLE001 - hand any reader failure to every rank
            err = f"{type(e).__name__}: {e}"
        if err is not None:
            gmsh_close(mine, prev)
    err, report = comm.bcast((err, report), root=root)
    if err is not None:
        raise MeshCheckError(path, err)

    # the stored partition for this many ranks (cache hit), or the default one, recorded
    use_cache = report["cache"] in ("hit", "written")
    part = None
    if use_cache and comm.size > 1:
        stored = meshcache.read_partition(path, sha, comm.size, report["cells"]) if comm.rank == root else None
        have = comm.bcast(stored is not None, root=root)
        part = meshcache.Partitioner(stored if have and comm.rank == root else
                                     ((np.zeros(0, np.int32), np.zeros(1, np.int32)) if have else None))
        report["cache_partition"] = "stored" if have else "computed"
    try:
        if report["cache"] == "hit":
            msh, ct, ft = meshcache.build_mesh(comm, root, cached, report["dim"], part)
        else:
            import gmsh
            kw = {} if part is None else {"partitioner": part}
            data = dgmsh.model_to_mesh(gmsh.model if comm.rank == root else None, comm, root,
                                       gdim=report["dim"], **kw)
            msh, ct, ft = data.mesh, data.cell_tags, data.facet_tags
    finally:
        if comm.rank == root and report["cache"] != "hit":
            gmsh_close(mine, prev)
    if part is not None and part.recorded is not None:
        rec = comm.gather(part.recorded, root=root)
        if comm.rank == root and all(len(r[0]) == 0 for r in rec[1:]):  # all input cells on root
            meshcache.write_partition(path, sha, comm.size, *rec[root])
    ct.name, ft.name = "phase", "sides"
    dist = distributed_summary(msh, ct, ft, comm)
    report["distributed"] = dist
    bad = []
    if dist["cells_global"] != report["cells"]:
        bad.append(f"distributed mesh has {dist['cells_global']} cells, file {report['cells']}")
    dist_meas = measure_per_tag(dict(dist, dim=report["dim"]))
    unit = f"m^{report['dim']}"
    for t, a in measure_per_tag(report).items():
        if abs(dist_meas[int(t)] - a) > 1e-10 * cell_measure(report):
            bad.append(f"tag {t}: distributed measure {dist_meas[int(t)]:.12g} {unit} vs "
                       f"file {a:.12g} {unit}")
    if bad:
        raise MeshCheckError(path, "; ".join(bad))
    return RVEMesh(mesh=msh, cell_tags=ct, facet_tags=ft, path=str(path),
                   sha256=report["sha256"], x0=tuple(report["x0"]),
                   lengths=tuple(report["lengths"]), report=report)


# ----------------------------------------------------------------------------------------
# build-and-load with a cache
# ----------------------------------------------------------------------------------------

def cache_dir() -> Path:
    """Directory for meshes built on demand: $RVEHOM_MESH_CACHE or out/mesh_cache."""
    return Path(os.environ.get("RVEHOM_MESH_CACHE", "out/mesh_cache"))


def cache_key(config: str, vf: float, dim: int = 2, **geometry_kw) -> str:
    """A short hash of everything that defines a generated mesh (config, vf, dim, options)."""
    from . import __version__
    spec = {"config": config, "vf": float(vf), "kw": geometry_kw,
            "geometry_version": geometry.GEOMETRY_VERSION, "rvehom": __version__}
    if dim == 3:  # 2D keys stay as they were (existing caches remain valid)
        spec.update(dim=3, geometry3d_version=geometry3d.GEOMETRY3D_VERSION)
    blob = json.dumps(spec, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _portable_error(e: Exception) -> tuple:
    """An exception as a picklable tuple (our errors have non-standard constructors)."""
    if isinstance(e, InputError):
        return ("input", e.name, e.value, e.allowed, str(e))
    if isinstance(e, MeshCheckError):
        return ("mesh", e.path, e.problem)
    return ("other", f"{type(e).__name__}: {e}")


def _rebuild_error(t: tuple) -> Exception:
    """Inverse of _portable_error (the InputError message is rebuilt from its parts)."""
    if t[0] == "input":
        err = InputError(*t[1:4])
        err.args = (t[4],)  # keep the original message (with its hint)
        return err
    if t[0] == "mesh":
        return MeshCheckError(*t[1:])
    return RuntimeError(t[1])


def from_config(config: str, vf: float, comm=None, cache: str | os.PathLike | None = None,
                check: bool = True, dim: int = 2, **geometry_kw) -> RVEMesh:
    """Build a configuration's 2D (geometry.build) or 3D (geometry3d.build3d) mesh on rank 0
    into the cache (unless present), then load it."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    if dim not in (2, 3):
        raise InputError("dim", dim, "2 or 3")
    if dim == 3:
        geometry3d.check_config_3d(config)
    elif config not in geometry.CONFIGS:
        raise InputError("config", config, "one of " + ", ".join(geometry.CONFIGS))
    folder = Path(cache) if cache is not None else cache_dir()
    tag = "" if dim == 2 else "3d_"
    name = f"{config}_{tag}{round(100 * float(vf), 3):g}_{cache_key(config, vf, dim, **geometry_kw)}.msh"
    path = folder / name
    err = None
    build = geometry.build if dim == 2 else geometry3d.build3d
    vf_tol = 0.005 if dim == 2 else geometry3d.VF_TOL_REL_3D[config]
    if comm.rank == 0 and not path.exists():
        try:
            build(config, vf, path, **geometry_kw)
        except Exception as e:  # noqa: BLE001 - hand the failure to every rank
            err = _portable_error(e)
    err = comm.bcast(err, root=0)
    if err is not None:
        raise _rebuild_error(err)
    comm.barrier()
    rve = load(path, comm, check=check, expected_vf=float(vf), vf_tol_rel=vf_tol)
    rve.report["config"] = config
    rve.report["vf_requested"] = float(vf)
    rve.report["geometry_kw"] = dict(geometry_kw)
    return rve
