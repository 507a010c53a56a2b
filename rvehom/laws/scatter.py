"""Per-tile random tensile strength (Weibull scatter) of a periodic 2D cell. SI units.

A phase with `f_t_weibull_m` (rvehom.materials.Material) gets, on every *tile*, the strength
f_t x X with X Weibull of modulus m scaled to mean 1 (X = W / Gamma(1 + 1/m), W standard
Weibull), so that E[f_t x X] = f_t. A tile is a connected component of the phase's cells,
two cells connected when they share an edge; the cell is periodic, so nodes are identified
with their periodic images first and a tile cut by the cell's side is ONE tile.

The draw does not depend on the partition or the rank count: the cells are put in a
canonical order (by centroid), the tiles are sorted by their periodic centroid (circular
mean per axis, quantised to 1e-6 of the cell side) and tile k gets the k-th number of
numpy's Generator seeded with (strength_seed, phase tag). A mesh refined by rvehom.refine
has the same tiles (children fill their parents), hence the same values per tile.

    f_t, info = strength_field(by_tag, cell_tag, xy, lengths, x0)        # global arrays
    f_t_local, info = local_strength(by_tag, cell_tag, xy_local, lengths, x0, comm)   # MPI

`f_t` is the nominal tensile strength per cell (Pa, inf on phases without f_t), to hand to
rvehom.laws.from_materials(..., f_t=f_t); it is None when no phase scatters (then the law is
the uniform one, bit for bit).
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from ..errors import InputError

#: two nodes closer than this fraction of the cell side (after the periodic wrap) are one node
NODE_TOL_REL = 1e-8
#: tile centroids are quantised to this fraction of the cell side before they are sorted
CENTROID_QUANTUM_REL = 1e-6
#: per-tile values listed in the info block up to this many tiles
LIST_TILES_MAX = 100


def scatter_phases(by_tag: dict) -> dict:
    """{tag: Material} of the phases whose f_t scatters (f_t_weibull_m given)."""
    return {t: m for t, m in by_tag.items() if getattr(m, "f_t_weibull_m", None) is not None}


def weibull_factors(n: int, m: float, seed: int, stream: int = 0) -> np.ndarray:
    """n Weibull numbers of modulus m with mean 1 (W / Gamma(1 + 1/m)), from numpy's Generator
    seeded with (seed, stream): the k-th number is the same whatever n >= k."""
    rng = np.random.default_rng([int(seed), int(stream)])
    return rng.weibull(float(m), int(n)) / math.gamma(1.0 + 1.0 / float(m))


def _node_ids(P: np.ndarray, lengths, tol: float) -> np.ndarray:
    """Node id per point of P (k, 2), points equal up to tol after the periodic wrap sharing one."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree
    L = np.asarray(lengths, float)[:2]
    W = np.mod(P, L)
    W[W >= L] = 0.0                          # mod may round up to L
    W[W < 0] = 0.0
    pairs = cKDTree(W, boxsize=L).query_pairs(tol, output_type="ndarray")
    k = len(W)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else (np.zeros(0), (
        np.zeros(0, int), np.zeros(0, int))), shape=(k, k))
    return connected_components(g, directed=False)[1]


def _canonical_order(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order of the cells by centroid, centroids (n, 2)): the centroid is the mean of the
    sorted vertex coordinates, so the same bits whatever the vertex order of a cell."""
    c = np.sort(xy, axis=1).sum(axis=1) / xy.shape[1]
    return np.lexsort((c[:, 1], c[:, 0])), c


def tile_labels(xy, mask, lengths, x0=(0.0, 0.0)) -> tuple[np.ndarray, int]:
    """(tile index per cell (-1 where not mask), number of tiles) of the cells `mask` of a periodic
    2D cell; xy (n, 3, 2) the vertex positions (m). Tiles are numbered in their sorted order
    (periodic centroid, x then y), independent of the cell order given."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    xy = np.asarray(xy, float)[:, :, :2] - np.asarray(x0, float)[:2]
    mask = np.asarray(mask, bool)
    n = len(xy)
    lab = np.full(n, -1, np.int64)
    if not mask.any():
        return lab, 0
    L = np.asarray(lengths, float)[:2]
    order, cen = _canonical_order(xy)
    sel = order[mask[order]]                 # the phase's cells in canonical order
    X = xy[sel]
    nv = X.shape[1]
    ids = _node_ids(X.reshape(-1, 2), L, NODE_TOL_REL * float(L.max())).reshape(-1, nv)
    # cells sharing an edge (two periodic-identified nodes) are connected
    e = np.concatenate([np.sort(ids[:, [i, (i + 1) % nv]], axis=1) for i in range(nv)])
    owner = np.tile(np.arange(len(sel)), nv)
    key = e[:, 0] * (ids.max() + 1) + e[:, 1]
    srt = np.argsort(key, kind="stable")
    same = key[srt][1:] == key[srt][:-1]
    a, b = owner[srt][:-1][same], owner[srt][1:][same]
    k = len(sel)
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(k, k))
    nt, comp = connected_components(g, directed=False)
    # periodic centroid of each tile: circular mean per axis, area weighted, summed in canonical order
    v = X - X[:, :1]
    area = 0.5 * np.abs(v[:, 1, 0] * v[:, 2, 1] - v[:, 2, 0] * v[:, 1, 1]) if nv == 3 else np.ones(k)
    ang = 2 * np.pi * cen[sel] / L
    cent = np.empty((nt, 2))
    for ax in range(2):
        s = np.bincount(comp, area * np.sin(ang[:, ax]), nt)
        c = np.bincount(comp, area * np.cos(ang[:, ax]), nt)
        cent[:, ax] = np.mod(np.arctan2(s, c), 2 * np.pi) * L[ax] / (2 * np.pi)
    dq = CENTROID_QUANTUM_REL * L
    nq = np.round(L / dq).astype(np.int64)
    q = np.mod(np.round(cent / dq).astype(np.int64), nq)
    rank = np.empty(nt, np.int64)
    rank[np.lexsort((q[:, 1], q[:, 0]))] = np.arange(nt)
    lab[sel] = rank[comp]
    return lab, int(nt)


def strength_field(by_tag: dict, cell_tag, xy, lengths, x0=(0.0, 0.0)) -> tuple[np.ndarray | None, dict | None]:
    """(nominal f_t per cell (Pa; inf on phases without f_t), info per scattering phase) of every
    cell of the cell, given globally: cell_tag (n,), xy (n, 3, 2) vertex positions (m). (None, None)
    when no phase scatters. info: {phase name: m, seed, tiles, f_t min/mean/max over the tiles,
    the per-tile values (up to LIST_TILES_MAX tiles) and a digest of them}."""
    sc = scatter_phases(by_tag)
    if not sc:
        return None, None
    cell_tag = np.asarray(cell_tag)
    xy = np.asarray(xy, float)
    if xy.ndim != 3 or xy.shape[0] != cell_tag.size or xy.shape[2] < 2:
        raise InputError("strength field cells", xy.shape, f"({cell_tag.size}, vertices, 2) vertex positions")
    if xy.shape[1] != 3:
        raise InputError("f_t_weibull_m", [m.f_t_weibull_m for m in sc.values()], "a 2D triangle cell",
                         "the strength scatter is 2D only")
    ft = np.full(cell_tag.size, np.inf)
    for t, m in by_tag.items():
        if m.f_t is not None:
            ft[cell_tag == t] = m.f_t
    info = {}
    for t, m in sorted(sc.items()):
        lab, nt = tile_labels(xy, cell_tag == t, lengths, x0)
        vals = m.f_t * weibull_factors(nt, m.f_t_weibull_m, m.strength_seed, stream=t)
        sel = lab >= 0
        ft[sel] = vals[lab[sel]]
        info[m.name] = {
            "m": float(m.f_t_weibull_m), "seed": int(m.strength_seed), "tiles": nt, "f_t_nominal_Pa": m.f_t,
            "f_t_min_Pa": float(vals.min()) if nt else None, "f_t_mean_Pa": float(vals.mean()) if nt else None,
            "f_t_max_Pa": float(vals.max()) if nt else None,
            "tile_f_t_Pa": vals.tolist() if nt <= LIST_TILES_MAX else None,
            "digest": hashlib.sha256(np.ascontiguousarray(vals).tobytes()).hexdigest()[:16],
            "tiles_rule": "connected components of the phase's cells across the periodic sides, sorted by centroid",
            "distribution": "f_t x W / Gamma(1 + 1/m), W standard Weibull (mean 1)"}
    return ft, info


def local_strength(by_tag: dict, cell_tag, xy, lengths, x0, comm) -> tuple[np.ndarray | None, dict | None]:
    """strength_field over every rank's cells (collective: the cells are all-gathered), this rank's
    slice returned (same order as its cell_tag, xy)."""
    if not scatter_phases(by_tag):
        return None, None
    cell_tag = np.asarray(cell_tag)
    xy = np.asarray(xy, float)[:, :, :2]
    if comm is None or comm.size == 1:
        return strength_field(by_tag, cell_tag, xy, lengths, x0)
    parts = comm.allgather((cell_tag, xy))
    off = int(sum(len(p[0]) for p in parts[: comm.rank]))
    ft, info = strength_field(by_tag, np.concatenate([p[0] for p in parts]),
                              np.concatenate([p[1].reshape(-1, 3, 2) for p in parts]), lengths, x0)
    return ft[off: off + cell_tag.size].copy(), info
