"""Periodic unit-cell meshes in DOLFINx: read any contract-following .msh and check it.

The tag contract: physical surfaces 1 ``ceramic``, 2 ``polymer``;
physical curves 11 left, 12 right, 13 bottom, 14 top; linear triangles; opposite edges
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

from . import geometry
from .errors import InputError, MeshCheckError
# tags, thresholds and inspect_msh are re-exported: callers use rvehom.mesh for all of them
from .mshcheck import (AREA_TOL_REL, BOTTOM, CERAMIC, LEFT, MIN_ANGLE_DEG,  # noqa: F401
                       PERIODIC_TOL_REL, PHASE_TAGS, POLYMER, RIGHT, SIDE_TAGS, TOP, gmsh_close,
                       gmsh_session, inspect_model, inspect_msh, open_model, triangle_geometry,
                       vf_problem)

if TYPE_CHECKING:  # pragma: no cover
    import dolfinx


@dataclass
class RVEMesh:
    """A distributed periodic unit-cell mesh with its phase and side tags (SI units)."""

    mesh: "dolfinx.mesh.Mesh"
    cell_tags: "dolfinx.mesh.MeshTags"     # 1 ceramic, 2 polymer
    facet_tags: "dolfinx.mesh.MeshTags"    # 11 left, 12 right, 13 bottom, 14 top
    path: str | None
    sha256: str | None
    x0: tuple[float, float]                # lower-left corner of the cell (m)
    lengths: tuple[float, float]           # (a, b) cell sizes (m)
    report: dict = field(default_factory=dict)  # nodes, cells, vf, periodic_mismatch, ...

    @property
    def area(self) -> float:
        """Cell area a*b (m^2)."""
        return self.lengths[0] * self.lengths[1]

    @property
    def vf(self) -> float:
        """Measured ceramic area fraction (-)."""
        return float(self.report["vf"])


# ----------------------------------------------------------------------------------------
# DOLFINx loading
# ----------------------------------------------------------------------------------------

def _local_areas(mesh) -> np.ndarray:
    """Areas (m^2) of the locally owned cells of a P1 triangle mesh."""
    n = mesh.topology.index_map(mesh.topology.dim).size_local
    dm = mesh.geometry.dofmaps[0][:n]
    x = mesh.geometry.x[:, :2]
    s, _, _ = triangle_geometry(x, dm)
    return np.abs(s)


def distributed_summary(rve_mesh, cell_tags, facet_tags, comm) -> dict:
    """Global cell count, area per tag and facet count per tag of a distributed mesh."""
    from mpi4py import MPI
    tdim = rve_mesh.topology.dim
    n_own = rve_mesh.topology.index_map(tdim).size_local
    area = _local_areas(rve_mesh)
    idx, val = cell_tags.indices, cell_tags.values
    own = idx < n_own
    out = {"ranks": comm.size,
           "cells_global": rve_mesh.topology.index_map(tdim).size_global,
           "vertices_global": rve_mesh.topology.index_map(0).size_global}
    out["area_per_tag"] = {int(t): comm.allreduce(float(area[idx[own & (val == t)]].sum()),
                                                  op=MPI.SUM) for t in PHASE_TAGS}
    out["cells_per_tag"] = {int(t): comm.allreduce(int((own & (val == t)).sum()), op=MPI.SUM)
                            for t in PHASE_TAGS}
    if facet_tags is not None:
        n_fown = rve_mesh.topology.index_map(tdim - 1).size_local
        fi, fv = facet_tags.indices, facet_tags.values
        fo = fi < n_fown
        out["facets_per_tag"] = {int(t): comm.allreduce(int((fo & (fv == t)).sum()), op=MPI.SUM)
                                 for t in SIDE_TAGS}
    return out


def load(path, comm=None, check: bool = True, periodic_tol_rel: float = PERIODIC_TOL_REL,
         min_angle_deg: float = MIN_ANGLE_DEG, require_phases: bool = True,
         expected_vf: float | None = None, vf_tol_rel: float = 0.005) -> RVEMesh:
    """Read a contract-following .msh on rank 0, check it, and distribute it over comm.

    Checks: tags 1, 2, 11-14 present (and nothing else), linear triangles, every boundary
    edge tagged and on its side, opposite side nodes equal under translation (worst
    mismatch <= periodic_tol_rel x cell length), no inverted/zero-area cells, cells tile
    the bounding rectangle, min angle >= min_angle_deg, measured VF (vs expected_vf if
    given). Every rank raises the same MeshCheckError when a check fails (and ``check``).
    """
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)
    from dolfinx.io import gmsh as dgmsh
    from mpi4py import MPI

    from .provenance import file_sha256

    comm = MPI.COMM_WORLD if comm is None else comm
    path = Path(path)
    root = 0
    report, err, mine, prev = None, None, False, None
    if comm.rank == root:
        try:
            mine, prev = gmsh_session()
            open_model(path)
            report, problems = inspect_model(path, periodic_tol_rel, min_angle_deg,
                                              require_phases)
            problems += vf_problem(report, expected_vf, vf_tol_rel)
            report["problems"] = problems
            report["sha256"] = file_sha256(path)
            fatal = [p for p in problems if "not contiguous" in p or "physical curve tag" in p
                     or "only linear" in p or "no physical surface" in p]
            if (check and problems) or fatal:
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

    try:
        import gmsh
        data = dgmsh.model_to_mesh(gmsh.model if comm.rank == root else None, comm, root, gdim=2)
    finally:
        if comm.rank == root:
            gmsh_close(mine, prev)
    msh, ct, ft = data.mesh, data.cell_tags, data.facet_tags
    ct.name, ft.name = "phase", "sides"
    dist = distributed_summary(msh, ct, ft, comm)
    report["distributed"] = dist
    bad = []
    if dist["cells_global"] != report["cells"]:
        bad.append(f"distributed mesh has {dist['cells_global']} cells, file {report['cells']}")
    for t, a in report["area_per_tag"].items():
        if abs(dist["area_per_tag"][int(t)] - a) > 1e-10 * report["area"]:
            bad.append(f"tag {t}: distributed area {dist['area_per_tag'][int(t)]:.12g} m^2 vs "
                       f"file {a:.12g} m^2")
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


def cache_key(config: str, vf: float, **geometry_kw) -> str:
    """A short hash of everything that defines a generated mesh (config, vf, options)."""
    from . import __version__
    blob = json.dumps({"config": config, "vf": float(vf), "kw": geometry_kw,
                       "geometry_version": geometry.GEOMETRY_VERSION, "rvehom": __version__},
                      sort_keys=True, default=str)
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
                check: bool = True, **geometry_kw) -> RVEMesh:
    """Build a configuration's mesh on rank 0 into the cache (unless present), then load it."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    if config not in geometry.CONFIGS:
        raise InputError("config", config, "one of " + ", ".join(geometry.CONFIGS))
    folder = Path(cache) if cache is not None else cache_dir()
    name = f"{config}_{round(100 * float(vf), 3):g}_{cache_key(config, vf, **geometry_kw)}.msh"
    path = folder / name
    err = None
    if comm.rank == 0 and not path.exists():
        try:
            geometry.build(config, vf, path, **geometry_kw)
        except Exception as e:  # noqa: BLE001 - hand the failure to every rank
            err = _portable_error(e)
    err = comm.bcast(err, root=0)
    if err is not None:
        raise _rebuild_error(err)
    comm.barrier()
    rve = load(path, comm, check=check, expected_vf=float(vf))
    rve.report["config"] = config
    rve.report["vf_requested"] = float(vf)
    rve.report["geometry_kw"] = dict(geometry_kw)
    return rve
