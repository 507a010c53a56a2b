"""Crack-band-safe refinement of any contract-following periodic 2D cell (DOLFINx Plaza). SI units.

A brittle cell (a phase with f_t, or with f_c for the compressive law) whose crack-band
width h = law_h(area) is at or above the snap-back size h_max / (1 + snap_margin)
(h_max = 2 M G_f / f_t^2, M = lambda + 2 mu) gets its strength lowered by the cell law,
so that the peak stress follows the mesh instead of f_t. `refine_for_crack_band` splits
those cells until none is left (docs/refine.md):

* marking: the cell law itself (`rvehom.laws.from_materials` on the cells, h enlarged
  by H_GUARD) says which cells snap back; all three edges of each are marked, so a marked
  triangle becomes four of a quarter of its area (h halves per round);
* refinement: `dolfinx.mesh.refine` (Plaza: the longest-edge closure keeps the mesh
  conforming and the angles bounded) with the parent-cell and parent-facet maps; the phase
  tags 1/2 and side tags 11-14 go to the children with `dolfinx.mesh.transfer_meshtag`;
* periodicity: the closure may split boundary edges that were not marked, so every split
  boundary edge is compared with its periodic image; an image that was not split is marked
  and the round is refined again from the same parent, until the split boundary edges are
  the same on opposite sides; new nodes are edge midpoints, so image pairs stay exact;
* MPI: the owned cells are gathered on rank 0 in their input order, refined there (serial)
  and the result is distributed again by DOLFINx's partitioner (GhostMode.none, as
  `rvehom.mesh.load` makes it). The result does not depend on the partition by construction,
  inputs with ghost cells are accepted (DOLFINx's tag transfer refuses them) and the refined
  mesh is balanced again (parallel refinement keeps children on their parent's rank);
  `mesh_digest`, an order-free hash of every cell's coordinates and tag, shows it: the same
  on 1 and 2 ranks;
* verification (`verify`): PeriodicMap pairs every right/top node with an image, the side
  nodes match both ways (worst mismatch reported), every boundary facet carries its side's tag.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from collections.abc import Callable

import numpy as np

import dolfinx_solver  # noqa: F401  (must precede dolfinx / petsc4py)
import dolfinx
from mpi4py import MPI
from scipy.spatial import cKDTree

from .errors import InputError, MeshCheckError, check_range
from .laws import band_width, from_materials, local_strength
from .materials import MaterialSet
from .mesh import (BOTTOM, LEFT, PHASE_TAGS, RIGHT, SIDE_TAGS, TOP, RVEMesh, _periodic_mismatch,
                   _portable_error, _rebuild_error, _triangle_geometry, distributed_summary)
from .periodic import PeriodicMap

#: default largest number of refinement rounds (h halves per round: a factor 1024)
DEFAULT_MAX_ROUNDS = 10
#: relative enlargement of h when marking: a cell this close below the limit is refined too, so
#: that area round-off (cross product here, quadrature in the solvers) cannot leave a snap-back cell
H_GUARD = 1e-9
#: midpoint / image matching tolerance, as a fraction of the shortest boundary facet
MATCH_TOL_REL = 1e-6
#: a node is on a side line within this fraction of the largest cell length
ON_SIDE_TOL_REL = 1e-9
#: band_limit "auto" with uniform rounds: this fraction of the smallest snap-back size h_max of
#: the brittle phases (0.141 mm for the paper's ceramic, 0.74 l_ch); uniform rounds take a
#: quasi-uniform mesh one whole level below it (widest band 0.074-0.081 mm on the generated 95 %
#: cells, whose static peaks then agree within 0.85 %: docs/static.md "Objectivity")
AUTO_BAND_FRACTION = 1.0 / 3.0
#: band_limit "auto" with local rounds: this fraction (0.070 mm): local rounds stop each cell just
#: below the target, so the target is halved to reach the same resolution (the committed graded
#: 95 % cell: 154.8 MPa at 1/3, 144.1 MPa at 1/6, the generated meshes 146.5-147.7 MPa)
AUTO_BAND_FRACTION_LOCAL = 1.0 / 6.0
#: refinement modes of refine_for_crack_band ("auto": uniform with band_limit "auto" on a
#: quasi-uniform mesh, else local)
REFINE_MODES = ("auto", "local", "uniform")
#: "auto" mode: a mesh is quasi-uniform when its widest band width is at most this many times the
#: median (all cells, both phases; generated meshes 1.14-1.24, the graded committed cells 6-11.5)
UNIFORM_MAX_SPREAD = 2.0
#: (image side, its master side, axis of the shift) for the two periodic directions
PAIRS = ((RIGHT, LEFT, 0), (TOP, BOTTOM, 1))


@dataclass
class RefineReport:
    """What refine_for_crack_band did (SI units): cells per phase, band widths, rounds, checks."""

    snap_margin: float
    law_h: str                        # name of the band-width function area -> h
    rounds: int                       # refinement rounds done
    max_rounds: int
    cells_before: dict                # phase name -> cells, and "total"
    cells_after: dict
    h_max: dict                       # brittle phase -> snap-back size (m), min of tension and compression
    h_limit: dict                     # brittle phase -> h_max / (1 + snap_margin), m
    band_width_max_before: dict       # brittle phase -> largest band width law_h(area), m
    band_width_max_after: dict
    n_snapback_before: int            # brittle cells whose strength the law would lower
    n_snapback_after: int
    vf_before: float                  # ceramic area fraction, -
    vf_after: float
    min_angle_before_deg: float
    min_angle_after_deg: float
    mismatch_after: float             # worst distance of a side node to its image, both ways, m
    periodic_map_mismatch: float      # the same seen by PeriodicMap (tabulated dof coordinates), m
    marked_per_round: list            # too-wide cells marked in each round
    refines_per_round: list           # Plaza calls per round until the split boundary edges matched
    image_edges_per_round: list       # boundary edges marked for periodicity only, per round
    cells_per_rank_after: list
    band_limit: float | None          # the band-width target (m) of every phase, None: snap-back only
    band_limit_rule: str | None       # "given" (m), "auto" (auto_band_limit: by the rounds), None
    mode: str                         # "local" (marked cells split) or "uniform" (every cell, per round)
    band_spread: float                # widest / median band width over all cells before, -
    digest: str                       # partition-independent hash of the cells (mesh_digest)
    time_s: float                     # wall time of the whole call (max over ranks), s
    ranks: int

    @property
    def refined(self) -> bool:
        """True when the mesh was changed."""
        return self.rounds > 0

    def to_dict(self) -> dict:
        """Plain dict for result files (JSON)."""
        return {**asdict(self), "refined": self.refined}


# ----------------------------------------------------------------------------------------
# cells: tags, areas, the law's verdict
# ----------------------------------------------------------------------------------------

def _by_tag(materials) -> dict:
    """{tag: Material} from a MaterialSet or from such a dict."""
    if isinstance(materials, MaterialSet):
        return materials.by_tag()
    if isinstance(materials, dict):
        return dict(materials)
    raise InputError("materials", type(materials).__name__, "a MaterialSet or a {tag: Material} dict")


def _phase_name(tag: int) -> str:
    """Name of a phase tag ('ceramic', 'polymer', else the number)."""
    return PHASE_TAGS.get(int(tag), str(int(tag)))


def _owned_cell_tags(msh, ct) -> np.ndarray:
    """Phase tag of every owned cell (0 where untagged)."""
    imap = msh.topology.index_map(msh.topology.dim)
    tags = np.zeros(imap.size_local + imap.num_ghosts, np.int32)
    tags[ct.indices] = ct.values
    return tags[: imap.size_local]


def _owned_geometry(msh):
    """Signed areas (m^2), angles (deg) and edge lengths (m) of the owned cells."""
    n = msh.topology.index_map(msh.topology.dim).size_local
    return _triangle_geometry(msh.geometry.x[:, :2], msh.geometry.dofmaps[0][:n])


@dataclass
class _Cells:
    """The law's view of the owned cells of one mesh: tags, areas (m^2), band widths (m), verdict."""

    tag: np.ndarray
    area: np.ndarray
    h: np.ndarray
    wide: np.ndarray          # bool: the law would lower this cell's strength (snap-back)
    h_max: np.ndarray         # per cell snap-back size (m), inf for elastic phases
    min_angle: float          # over all ranks, deg


def _cells(msh, ct, by_tag, snap_margin, law_h, box=None, band_limit=None) -> _Cells:
    """Tags, areas, band widths and the snap-back verdict of the cell law on the owned cells
    (box: (x0, lengths) of the periodic cell, for a phase with a per-tile f_t); band_limit (m):
    a brittle cell whose band width is at or above it is marked too."""
    signed, ang, _ = _owned_geometry(msh)
    area = np.abs(signed)
    tag = _owned_cell_tags(msh, ct)
    h = np.asarray(law_h(area), dtype=float)
    field = {}
    if any(getattr(m, "f_t_weibull_m", None) is not None for m in by_tag.values()):   # per-tile f_t
        n = msh.topology.index_map(msh.topology.dim).size_local
        xy = msh.geometry.x[np.asarray(msh.geometry.dofmaps[0])[:n], :2]
        field["f_t"] = local_strength(by_tag, tag, xy, box[1], box[0], msh.comm)[0]
    law = from_materials(by_tag, tag, area, snap_margin=snap_margin, h=h * (1.0 + H_GUARD), warn=False, **field)
    wide = np.asarray(law.tensile.snapback, bool) | np.asarray(law.compressive.snapback_c, bool)
    h_max = np.minimum(law.tensile.h_max, law.compressive.h_max_c)
    if band_limit is not None:
        wide |= h >= band_limit          # every phase: the polymer's elements set the corner stress too
    amin = msh.comm.allreduce(float(ang.min()) if ang.size else np.inf, op=MPI.MIN)
    return _Cells(tag, area, h, wide, h_max, amin)


def band_spread(h) -> float:
    """Widest over median band width (m / m) of cells h (both phases)."""
    h = np.asarray(h, float)
    return float(h.max() / np.median(h)) if h.size else 1.0


def _band_spread(comm, h: np.ndarray) -> float:
    """band_spread of the cells of all ranks."""
    return band_spread(np.concatenate(comm.allgather(np.asarray(h, float))) if comm.size > 1 else h)


def uniform_rounds(mode: str, auto: bool, spread: float) -> bool:
    """Whether the rounds split every cell: mode "uniform", or "auto" with band_limit "auto" on a
    quasi-uniform mesh (band_spread <= UNIFORM_MAX_SPREAD)."""
    return mode == "uniform" or (mode == "auto" and auto and spread <= UNIFORM_MAX_SPREAD)


def _brittle_tags(by_tag) -> list[int]:
    """Tags of the phases that can crack (f_t) or crush (f_c)."""
    return sorted(t for t, m in by_tag.items() if m.f_t is not None or m.f_c is not None)


def _phase_widths(comm, cells: _Cells, by_tag, snap_margin) -> tuple[dict, dict, dict]:
    """Per brittle phase over all ranks: largest band width, snap-back size, limit (m)."""
    hb, hm, lim = {}, {}, {}
    for t in _brittle_tags(by_tag):
        sel = cells.tag == t
        name = _phase_name(t)
        hb[name] = comm.allreduce(float(cells.h[sel].max()) if sel.any() else 0.0, op=MPI.MAX)
        hm[name] = comm.allreduce(float(cells.h_max[sel].min()) if sel.any() else np.inf, op=MPI.MIN)
        lim[name] = hm[name] / (1.0 + snap_margin)
    return hb, hm, lim


def _cell_counts(msh, ct) -> dict:
    """Cells per phase name and in total, over all ranks."""
    tag = _owned_cell_tags(msh, ct)
    out = {_phase_name(t): msh.comm.allreduce(int(np.count_nonzero(tag == t))) for t in PHASE_TAGS}
    out["total"] = msh.topology.index_map(msh.topology.dim).size_global
    return out


def _vf(msh, cells: _Cells) -> float:
    """Ceramic area fraction over all ranks."""
    comm = msh.comm
    total = comm.allreduce(float(cells.area.sum()))
    return comm.allreduce(float(cells.area[cells.tag == 1].sum())) / total


# ----------------------------------------------------------------------------------------
# boundary facets, their periodic images, and one periodic Plaza round
# ----------------------------------------------------------------------------------------

@dataclass
class _Boundary:
    """Boundary facets (tags 11-14) of all ranks in rank order, paired with their images."""

    mid: np.ndarray           # (nb, 2) midpoints, m
    tag: np.ndarray           # (nb,) side tags
    image: np.ndarray         # (nb,) entry of the periodic image facet
    start: int                # this rank's first entry
    local: np.ndarray         # this rank's local facet (edge) indices, entries start.. in order
    tol: float                # matching tolerance, m


def _side_facets(msh, ft) -> tuple[np.ndarray, np.ndarray]:
    """Owned facets tagged 11-14 and their tags."""
    n_own = msh.topology.index_map(msh.topology.dim - 1).size_local
    sel = np.isin(ft.values, list(SIDE_TAGS)) & (ft.indices < n_own)
    return ft.indices[sel].astype(np.int32), ft.values[sel].astype(np.int32)


def _boundary(msh, ft, lengths, path) -> _Boundary:
    """Gather the side facets of every rank and pair each with its periodic image."""
    comm = msh.comm
    fac, tag = _side_facets(msh, ft)
    mid = dolfinx.mesh.compute_midpoints(msh, 1, fac)[:, :2] if fac.size else np.zeros((0, 2))
    g = dolfinx.mesh.entities_to_geometry(msh, 1, fac) if fac.size else np.zeros((0, 2), np.int32)
    x = msh.geometry.x[:, :2]
    flen = np.linalg.norm(x[g[:, 0]] - x[g[:, 1]], axis=1)
    tol = MATCH_TOL_REL * comm.allreduce(float(flen.min()) if flen.size else np.inf, op=MPI.MIN)
    counts = comm.allgather(int(fac.size))
    all_mid = np.concatenate(comm.allgather(mid))
    all_tag = np.concatenate(comm.allgather(tag))
    image = np.full(all_tag.size, -1, np.int64)
    for slave, master, ax in PAIRS:
        i_s, i_m = np.flatnonzero(all_tag == slave), np.flatnonzero(all_tag == master)
        shift = np.zeros(2)
        shift[ax] = lengths[ax]
        if i_s.size != i_m.size or i_s.size == 0:
            raise MeshCheckError(path, f"{SIDE_TAGS[slave]} side has {i_s.size} boundary facets, "
                                       f"{SIDE_TAGS[master]} side {i_m.size}: not periodic")
        d, j = cKDTree(all_mid[i_m]).query(all_mid[i_s] - shift)
        if d.max() > tol or np.unique(j).size != j.size:
            raise MeshCheckError(path, f"{SIDE_TAGS[slave]}/{SIDE_TAGS[master]} facets do not pair "
                                       f"under translation (worst {d.max():.3e} m, tolerance {tol:.1e} m)")
        image[i_s], image[i_m[j]] = i_m[j], i_s
    return _Boundary(all_mid, all_tag, image, sum(counts[: comm.rank]), fac, tol)


def _split(new_msh, bnd: _Boundary, x0, lengths) -> np.ndarray:
    """Which boundary facets of the parent were split: a refined node at the midpoint (all ranks)."""
    x = new_msh.geometry.x[:, :2]
    tol = ON_SIDE_TOL_REL * float(np.max(lengths))
    lo, hi = np.asarray(x0), np.asarray(x0) + np.asarray(lengths)
    on = ((np.abs(x - lo) < tol) | (np.abs(x - hi) < tol)).any(axis=1)
    pts = np.concatenate(new_msh.comm.allgather(x[on]))
    d, _ = cKDTree(pts).query(bnd.mid)
    return d <= bnd.tol


def _refine_round(msh, ct, ft, wide_cells, bnd: _Boundary, x0, lengths):
    """Plaza refinement of the marked cells, repeated with the missing periodic images marked
    until the split boundary facets match: (mesh, cell tags, facet tags, refine calls, images)."""
    tdim = msh.topology.dim
    msh.topology.create_entities(1)
    msh.topology.create_connectivity(tdim, 1)
    edges = dolfinx.mesh.compute_incident_entities(msh.topology, wide_cells, tdim, 1)
    lo, hi = bnd.start, bnd.start + bnd.local.size
    opt = dolfinx.mesh.RefinementOption.parent_cell_and_facet
    added = 0
    for calls in range(1, bnd.tag.size + 2):   # each pass marks >= 1 more edge: bounded  # noqa: B007 (the count is returned)
        new, parent_cell, parent_facet = dolfinx.mesh.refine(msh, edges, partitioner=None, option=opt)
        split = _split(new, bnd, x0, lengths)
        lone = np.flatnonzero(split & ~split[bnd.image])      # the same on every rank (gathered)
        if lone.size == 0:
            break
        want = bnd.image[lone]
        mine = want[(want >= lo) & (want < hi)] - lo
        edges = np.union1d(edges, bnd.local[mine]).astype(np.int32)
        added += int(lone.size)
    new.topology.create_connectivity(tdim - 1, tdim)
    ct1 = dolfinx.mesh.transfer_meshtag(ct, new, parent_cell)
    ft1 = dolfinx.mesh.transfer_meshtag(ft, new, parent_cell, parent_facet)
    ct1.name, ft1.name = ct.name, ft.name
    return new, ct1, ft1, calls, added


# ----------------------------------------------------------------------------------------
# rank 0 and back: the same serial mesh from any partition
# ----------------------------------------------------------------------------------------

@dataclass
class _Arrays:
    """A tagged triangle mesh as plain arrays (rank 0): nodes (m), cells and side facets as node rows."""

    x: np.ndarray             # (n_nodes, 2)
    cells: np.ndarray         # (n_cells, 3) rows of x
    cell_tag: np.ndarray
    facets: np.ndarray        # (n_facets, 2) rows of x
    facet_tag: np.ndarray


def _tags_from_nodes(msh, dim: int, nodes: np.ndarray, values: np.ndarray):
    """MeshTags of entities given by their nodes' input indices (any rank may hold any of them)."""
    ent, val = dolfinx.io.distribute_entity_data(msh, dim, np.asarray(nodes, np.int64),
                                                 np.asarray(values, np.int32))
    msh.topology.create_connectivity(dim, msh.topology.dim)
    return dolfinx.mesh.meshtags_from_entities(msh, dim, dolfinx.graph.adjacencylist(ent),
                                               val.astype(np.int32, copy=False))


def _gather(rve) -> _Arrays | None:
    """The owned cells of every rank on rank 0, in input order, nodes renumbered by input index.

    Each cell's nodes are rotated (orientation kept) to start at its smallest input index, so
    the arrays do not depend on how the mesh was partitioned. None on other ranks.
    """
    msh, comm = rve.mesh, rve.mesh.comm
    n = msh.topology.index_map(msh.topology.dim).size_local
    dm = msh.geometry.dofmaps[0][:n]
    gid = np.asarray(msh.geometry.input_global_indices, np.int64)
    used = np.unique(dm)
    fac, ftag = _side_facets(msh, rve.facet_tags)
    fnod = gid[dolfinx.mesh.entities_to_geometry(msh, 1, fac)] if fac.size else np.zeros((0, 2), np.int64)
    mine = (np.asarray(msh.topology.original_cell_index[:n], np.int64), gid[dm],
            _owned_cell_tags(msh, rve.cell_tags), gid[used], msh.geometry.x[used, :2], fnod, ftag)
    parts = comm.gather(mine, root=0)
    if comm.rank != 0:
        return None
    oci, cells, ctag, ids, xs, fn, ft = (np.concatenate(a) for a in zip(*parts))
    order = np.argsort(oci, kind="stable")
    ids, first = np.unique(ids, return_index=True)
    cells = np.searchsorted(ids, cells[order])
    k = np.argmin(cells, axis=1)
    cells = np.take_along_axis(cells, (k[:, None] + np.arange(3)) % 3, axis=1)
    fn = np.sort(np.searchsorted(ids, fn), axis=1)
    forder = np.lexsort((fn[:, 1], fn[:, 0]))
    return _Arrays(xs[first], cells, ctag[order], fn[forder], ft[forder])


def _build(comm, arrays: _Arrays | None, coord_element):
    """A distributed mesh with its phase and side tags from rank-0 arrays (GhostMode.none)."""
    import ufl
    a = arrays if comm.rank == 0 else _Arrays(np.zeros((0, 2)), np.zeros((0, 3), np.int64),
                                              np.zeros(0, np.int32), np.zeros((0, 2), np.int64),
                                              np.zeros(0, np.int32))
    msh = dolfinx.mesh.create_mesh(comm, a.cells, ufl.Mesh(coord_element), a.x)
    ct = _tags_from_nodes(msh, msh.topology.dim, a.cells, a.cell_tag)
    ft = _tags_from_nodes(msh, msh.topology.dim - 1, a.facets, a.facet_tag)
    ct.name, ft.name = "phase", "sides"
    return msh, ct, ft


def _arrays(msh, ct, ft) -> _Arrays:
    """Plain arrays of a serial tagged mesh (the inverse of _build on one rank)."""
    n = msh.topology.index_map(msh.topology.dim).size_local
    tag = _owned_cell_tags(msh, ct)
    fac, ftag = _side_facets(msh, ft)
    return _Arrays(msh.geometry.x[:, :2].copy(), msh.geometry.dofmaps[0][:n].astype(np.int64), tag,
                   dolfinx.mesh.entities_to_geometry(msh, 1, fac).astype(np.int64), ftag)


def _refine_serial(arrays: _Arrays, coord_element, by_tag, snap_margin, law_h, max_rounds, x0, L,
                   path, lim, band_limit=None, uniform=False) -> tuple[_Arrays, dict]:
    """The rounds on one process: mark, refine with periodic closure, until no cell snaps back
    (uniform: a round splits every cell once any cell is marked)."""
    msh, ct, ft = _build(MPI.COMM_SELF, arrays, coord_element)
    cells = _cells(msh, ct, by_tag, snap_margin, law_h, (x0, L), band_limit)
    log = {"marked": [], "calls": [], "images": []}
    while cells.wide.any():
        if len(log["marked"]) >= max_rounds:
            raise _too_many_rounds(max_rounds, len(log["marked"]), MPI.COMM_SELF, cells, lim)
        bnd = _boundary(msh, ft, L, path)
        log["marked"].append(int(np.count_nonzero(cells.wide)))
        marked = np.arange(cells.wide.size, dtype=np.int32) if uniform else np.flatnonzero(cells.wide).astype(np.int32)
        msh, ct, ft, c, a = _refine_round(msh, ct, ft, marked, bnd, x0, L)
        log["calls"].append(c)
        log["images"].append(a)
        cells = _cells(msh, ct, by_tag, snap_margin, law_h, (x0, L), band_limit)
    return _arrays(msh, ct, ft), log


def _on_rank0(comm, fn, *args):
    """fn(*args) on rank 0; its result there (None elsewhere); its error raised on every rank."""
    res, err = None, None
    if comm.rank == 0:
        try:
            res = fn(*args)
        except Exception as e:  # noqa: BLE001 - every rank must raise it, not only rank 0
            err = _portable_error(e)
    err = comm.bcast(err, root=0)
    if err is not None:
        raise _rebuild_error(err)
    return res


# ----------------------------------------------------------------------------------------
# checks of a distributed cell: periodicity, side tags, digest
# ----------------------------------------------------------------------------------------

def _side_nodes(msh, ft) -> dict:
    """Coordinates (m) of the nodes of the facets of each side tag, gathered, without repeats."""
    fac, tag = _side_facets(msh, ft)
    g = dolfinx.mesh.entities_to_geometry(msh, 1, fac) if fac.size else np.zeros((0, 2), np.int32)
    x = msh.geometry.x[:, :2]
    out = {}
    for t in SIDE_TAGS:
        p = x[np.unique(g[tag == t])] if fac.size else np.zeros((0, 2))
        allp = np.concatenate(msh.comm.allgather(p))
        out[t] = np.unique(allp, axis=0) if allp.size else np.zeros((0, 2))
    return out


def _side_problems(msh, ft, nodes: dict, x0, lengths) -> list[str]:
    """Problems of the side tags: a tagged node off its side, an untagged boundary facet."""
    tol = ON_SIDE_TOL_REL * float(np.max(lengths))
    line = {LEFT: (0, x0[0]), RIGHT: (0, x0[0] + lengths[0]),
            BOTTOM: (1, x0[1]), TOP: (1, x0[1] + lengths[1])}
    problems = []
    for t, (ax, v) in line.items():
        off = np.abs(nodes[t][:, ax] - v)
        if off.size == 0 or off.max() > tol:
            problems.append(f"side tag {t} ({SIDE_TAGS[t]}): "
                            + ("no facets" if off.size == 0 else f"nodes {off.max():.3e} m off the side"))
    n_own = msh.topology.index_map(msh.topology.dim - 1).size_local
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    ext = dolfinx.mesh.exterior_facet_indices(msh.topology)
    n_ext = msh.comm.allreduce(int(np.count_nonzero(ext < n_own)))
    n_tag = msh.comm.allreduce(int(_side_facets(msh, ft)[0].size))
    if n_ext != n_tag:
        problems.append(f"{n_ext} boundary facets but {n_tag} carry a side tag 11-14")
    return problems


def verify(rve) -> dict:
    """Check a distributed cell's periodicity and side tags; worst mismatch (m) and counts.

    PeriodicMap pairs every right/top node with its image (it raises MeshCheckError when one
    has none; its distances come from tabulated dof coordinates, a few 1e-18 m of round-off
    on a 20 mm cell even when the nodes match exactly); the side nodes' geometry coordinates
    are matched both ways ("mismatch", 0.0 when exact); every boundary facet must carry the
    tag of its side. Raises MeshCheckError naming the problems. Collective.
    """
    msh, ft = rve.mesh, rve.facet_tags
    path = getattr(rve, "path", None) or "<refined mesh>"
    x0, L = np.asarray(rve.x0, float), np.asarray(rve.lengths, float)
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (2,)))
    pm = PeriodicMap(V, rve)
    pm_mismatch = float(pm.max_mismatch)
    pm.P.destroy()
    nodes = _side_nodes(msh, ft)
    problems = _side_problems(msh, ft, nodes, x0, L)
    sides = {}
    for slave, master, ax in PAIRS:
        shift = np.zeros(2)
        shift[ax] = L[ax]
        ps, pmast = nodes[slave], nodes[master]
        worst = _periodic_mismatch(ps, pmast, shift)[0]
        sides[f"{SIDE_TAGS[slave]}-{SIDE_TAGS[master]}"] = float(worst)
        if ps.shape[0] != pmast.shape[0]:
            problems.append(f"{SIDE_TAGS[slave]} side has {ps.shape[0]} nodes, {SIDE_TAGS[master]} "
                            f"side {pmast.shape[0]}: not periodic")
    if problems:
        raise MeshCheckError(path, "; ".join(problems))
    return {"mismatch": max(sides.values()), "periodic_map_mismatch": pm_mismatch,
            "mismatch_sides": sides, "side_nodes": {SIDE_TAGS[t]: int(v.shape[0]) for t, v in nodes.items()},
            "periodic_pairs": int(pm.n_slaves_global)}


def _mix64(h: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


def mesh_digest(msh, ct) -> str:
    """Order-free hash of the cells (exact vertex coordinates and phase tag): partition-independent.

    Each owned triangle's vertices are sorted (x, then y), its six coordinates and its tag are
    hashed; the hashes are summed modulo 2^64 over all ranks, with the cell count.
    """
    n = msh.topology.index_map(msh.topology.dim).size_local
    p = msh.geometry.x[msh.geometry.dofmaps[0][:n]][:, :, :2] + 0.0     # + 0.0: -0.0 -> 0.0
    order = np.lexsort((p[:, :, 1], p[:, :, 0]), axis=1)
    p = np.take_along_axis(p, order[:, :, None], axis=1).reshape(n, 6)
    words = np.ascontiguousarray(p).view(np.uint64)
    with np.errstate(over="ignore"):
        h = _mix64(_owned_cell_tags(msh, ct).astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15))
        for k in range(6):
            h = _mix64(h ^ words[:, k])
    total = msh.comm.allreduce(int(np.sum(h, dtype=np.uint64)) if n else 0) % (1 << 64)
    cells = msh.topology.index_map(msh.topology.dim).size_global
    return f"{cells}:{total:016x}"


# ----------------------------------------------------------------------------------------
# the refined RVEMesh's report
# ----------------------------------------------------------------------------------------

def _geometry_report(msh, tag: np.ndarray) -> dict:
    """Angles (deg), edge lengths and smallest area (m, m^2) of the owned cells, over all ranks."""
    comm = msh.comm
    signed, ang, elen = _owned_geometry(msh)

    def red(a, op, empty):
        return comm.allreduce(float(op(a)) if a.size else empty, op=MPI.MIN if op is np.min else MPI.MAX)

    return {"min_angle_deg": red(ang, np.min, np.inf), "max_angle_deg": red(ang, np.max, -np.inf),
            "edge_min": red(elen, np.min, np.inf), "edge_max": red(elen, np.max, -np.inf),
            "edge_max_per_tag": {int(t): red(elen[tag == t], np.max, -np.inf) for t in PHASE_TAGS},
            "min_cell_area": red(np.abs(signed), np.min, np.inf)}


def _refined_mesh_report(old: dict, msh, ct, ft, lengths, check: dict, rep: RefineReport) -> dict:
    """The source mesh's report with every mesh-dependent entry measured again on the refined mesh."""
    dist = distributed_summary(msh, ct, ft, msh.comm)
    area = float(sum(dist["area_per_tag"].values()))
    r = dict(old)
    r.update({
        "nodes": dist["vertices_global"], "cells": dist["cells_global"],
        "cells_per_tag": dist["cells_per_tag"], "area_per_tag": dist["area_per_tag"], "area": area,
        "vf": dist["area_per_tag"].get(1, 0.0) / area,
        "periodic_mismatch": check["mismatch"],
        "periodic_mismatch_rel": check["mismatch"] / float(np.max(lengths)),
        "periodic_mismatch_sides": check["mismatch_sides"], "side_nodes": check["side_nodes"],
        **_geometry_report(msh, _owned_cell_tags(msh, ct)), "distributed": dist,
        "refine": rep.to_dict(),
    })
    if "vf_expected" in r:
        r["vf_rel_error"] = abs(r["vf"] - r["vf_expected"]) / r["vf_expected"]
    return r


# ----------------------------------------------------------------------------------------
# the entry point
# ----------------------------------------------------------------------------------------

def _check_inputs(snap_margin, max_rounds, law_h) -> None:
    """InputError for a bad margin, round count or band-width function."""
    check_range("snap_margin", snap_margin, 0.0, None, lo_open=True)
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, (int, np.integer)) or max_rounds < 0:
        raise InputError("max_rounds", max_rounds, "an integer >= 0")
    if not callable(law_h):
        raise InputError("law_h", law_h, "a function: cell areas (m^2) -> band widths (m)")


def _too_many_rounds(max_rounds, rounds, comm, cells: _Cells, lim: dict) -> InputError:
    """The error for cells still too wide after max_rounds rounds."""
    n = comm.allreduce(int(np.count_nonzero(cells.wide)))
    widest = comm.allreduce(float(cells.h[cells.wide].max()) if cells.wide.any() else 0.0, op=MPI.MAX)
    limits = ", ".join(f"{k} {v:.4g} m" for k, v in lim.items())
    return InputError("max_rounds", max_rounds, f"more rounds: after {rounds} round(s) {n} brittle cell(s) "
                      f"are still at or above the snap-back limit h_max/(1+margin) ({limits}); widest "
                      f"band width {widest:.4g} m")


def refine_for_crack_band(rve, materials, snap_margin: float = 0.05,
                          max_rounds: int = DEFAULT_MAX_ROUNDS,
                          law_h: Callable[[np.ndarray], np.ndarray] = band_width,
                          band_limit: float | None = None, mode: str = "auto") -> tuple[RVEMesh, RefineReport]:
    """Refine the brittle cells of a periodic cell until none snaps back; (RVEMesh, RefineReport).

    rve: an RVEMesh (or a look-alike with mesh, cell_tags, facet_tags, x0, lengths);
    materials: MaterialSet or {tag: Material}; snap_margin: the cell law's margin (-);
    law_h: band width (m) from cell area (m^2), the law's (rvehom.laws.band_width) by default;
    band_limit (m, or "auto" = AUTO_BAND_FRACTION (uniform rounds) or AUTO_BAND_FRACTION_LOCAL
    (local rounds) x the smallest snap-back size of the brittle phases): also split every cell, of any phase, whose band width is at or above it (a finer
    target than the snap-back size: docs/static.md "Objectivity" measures the peak converged
    once h <= 0.74 l_ch, l_ch = E G_f / f_t^2, in both phases: refining only the brittle phase
    leaves coarse polymer elements at the tile corners and lowers the peak by 10 %);
    mode: "local" splits the marked cells only (with the closure Plaza needs), "uniform" splits
    every cell of the mesh in each round that has a marked cell (each triangle into four by Plaza's
    rule: no transition between split and unsplit cells), "auto" (default) is uniform with
    band_limit "auto" on a quasi-uniform mesh (widest band width <= UNIFORM_MAX_SPREAD x the
    median) and local otherwise: a local split of the few cells of a generated mesh just above
    the target moved the corner-crack peak by 2.7 %, uniform rounds keep such a mesh uniform;
    a graded mesh refined uniformly multiplies its cells by 4 per round down to its finest
    cells (the committed 95 % cell: 2492 -> 638k cells), locally it becomes more uniform
    (docs/refine.md "Modes"). A mesh with no cell to refine comes back as it is (rounds 0). Raises InputError when cells
    are still too wide after max_rounds rounds, MeshCheckError when the result fails `verify`.
    Collective over rve.mesh.comm; the refined cells do not depend on the partition.
    """
    _check_inputs(snap_margin, max_rounds, law_h)
    auto = check_band_limit("--refine-h", band_limit) == "auto"
    check_refine_mode("refinement mode", mode)
    by_tag = _by_tag(materials)
    t0 = time.perf_counter()
    msh, ct, ft = rve.mesh, rve.cell_tags, rve.facet_tags
    comm = msh.comm
    path = getattr(rve, "path", None) or "<in-memory mesh>"
    x0, L = np.asarray(rve.x0, float), np.asarray(rve.lengths, float)
    first = cells = _cells(msh, ct, by_tag, snap_margin, law_h, (x0, L), None if auto else band_limit)
    cells_before = _cell_counts(msh, ct)
    spread = _band_spread(comm, first.h)
    uniform = uniform_rounds(mode, auto, spread)
    hb0, hmax, lim = _phase_widths(comm, first, by_tag, snap_margin)
    if auto:
        band_limit = auto_band_limit(hmax, uniform)
        if band_limit is not None:
            first = cells = _cells(msh, ct, by_tag, snap_margin, law_h, (x0, L), band_limit)
    if band_limit is not None:
        lim = {k: min(v, band_limit) for k, v in lim.items()}
    n_wide0 = comm.allreduce(int(np.count_nonzero(first.wide)))
    log = {"marked": [], "calls": [], "images": []}
    out = rve
    if n_wide0 > 0:
        element = msh.ufl_domain().ufl_coordinate_element()
        res = _on_rank0(comm, _refine_serial, _gather(rve), element, by_tag, snap_margin, law_h,
                        max_rounds, x0, L, path, lim, band_limit, uniform)
        arrays, log = res if comm.rank == 0 else (None, None)
        log = comm.bcast(log, root=0)
        msh, ct, ft = _build(comm, arrays, element)
        cells = _cells(msh, ct, by_tag, snap_margin, law_h, (x0, L), band_limit)
        out = RVEMesh(mesh=msh, cell_tags=ct, facet_tags=ft, path=getattr(rve, "path", None),
                      sha256=getattr(rve, "sha256", None), x0=tuple(x0), lengths=tuple(L), report={})
    check = verify(out)
    rep = RefineReport(
        snap_margin=float(snap_margin), law_h=getattr(law_h, "__name__", repr(law_h)),
        rounds=len(log["marked"]), max_rounds=int(max_rounds), cells_before=cells_before,
        cells_after=_cell_counts(msh, ct), h_max=hmax, h_limit=lim, band_width_max_before=hb0,
        band_width_max_after=_phase_widths(comm, cells, by_tag, snap_margin)[0],
        n_snapback_before=n_wide0, n_snapback_after=comm.allreduce(int(np.count_nonzero(cells.wide))),
        vf_before=_vf(rve.mesh, first), vf_after=_vf(msh, cells),
        min_angle_before_deg=first.min_angle, min_angle_after_deg=cells.min_angle,
        mismatch_after=check["mismatch"], periodic_map_mismatch=check["periodic_map_mismatch"],
        marked_per_round=log["marked"], refines_per_round=log["calls"], image_edges_per_round=log["images"],
        cells_per_rank_after=comm.allgather(msh.topology.index_map(msh.topology.dim).size_local),
        band_limit=band_limit, band_limit_rule="auto" if auto else ("given" if band_limit is not None else None),
        mode="uniform" if uniform else "local", band_spread=spread,
        digest=mesh_digest(msh, ct), time_s=comm.allreduce(time.perf_counter() - t0, op=MPI.MAX),
        ranks=comm.size)
    if rep.refined:
        out.report = _refined_mesh_report(getattr(rve, "report", {}) or {}, msh, ct, ft, L, check, rep)
    return out, rep


def check_band_limit(name: str, value):
    """A band-width target: None, "auto" or a length in (0, 1] m; returns it (InputError otherwise)."""
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() == "auto":
            return "auto"
        raise InputError(name, value, 'a length in m in (0, 1], or "auto"')
    return check_range(name, value, 0.0, 1.0, lo_open=True)


def check_refine_mode(name: str, value) -> str:
    """A refinement mode: one of REFINE_MODES; returns it (InputError otherwise)."""
    if value not in REFINE_MODES:
        raise InputError(name, value, " or ".join(REFINE_MODES))
    return value


def auto_band_limit(h_max: dict, uniform: bool = True) -> float | None:
    """The "auto" band-width target (m) from the brittle phases' snap-back sizes (m), for uniform
    or local rounds; None when no phase is brittle (nothing to regularise)."""
    finite = [v for v in h_max.values() if np.isfinite(v)]
    frac = AUTO_BAND_FRACTION if uniform else AUTO_BAND_FRACTION_LOCAL
    return frac * min(finite) if finite else None


def refine_if_needed(rve, materials, params):
    """(the cell to run on, the refinement block of a strength result) for strength parameters
    (rvehom.strength.StrengthParams: refine, refine_h, explicit.snap_margin): brittle cells at or
    above the crack-band snap-back size (and at or above refine_h, when given) are split first
    unless params.refine is False; a 3D cell is not refined."""
    if not params.refine:
        return rve, {"enabled": False, "note": "--no-refine: cells above the snap-back size keep a reduced strength"}
    if rve.mesh.topology.dim == 3:
        return rve, {"enabled": False, "note": "3D: no refinement (rvehom.refine is 2D); use a fine mesh"}
    refine_h = getattr(params, "refine_h", None)
    out, rep = refine_for_crack_band(rve, materials, snap_margin=params.explicit.snap_margin, band_limit=refine_h,
                                     mode=getattr(params, "refine_mode", "auto"))
    block = {"enabled": True, "refine_h": refine_h, **rep.to_dict()}
    if refine_h is None:
        target = auto_band_limit(rep.h_max)
        widest = max(rep.band_width_max_after.values(), default=0.0)
        if target is not None and widest >= target:
            block["note"] = (f"brittle band widths up to {widest:.3g} m, above the 'auto' target {target:.3g} m "
                             f"(a third of the snap-back size): a peak that starts at a tile corner can be "
                             f"several per cent mesh-dependent there (+6 to +9 % measured on the 95 % "
                             f"rectangular cell); --refine-h auto brought three generated meshes within 0.85 % "
                             f"(measured; 4x to 25x the cells; the graded committed mesh 2.5 % below them; docs/refine.md)")
    return out, block
