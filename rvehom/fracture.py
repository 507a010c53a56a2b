"""Discrete inter-element fracture: failed facets, node duplication, exact state transfer.

Written by hand for rvehom: no well-kept library inserts inter-element cracks into a
DOLFINx mesh (Akantu's cohesive insertion works on its own mesh type only), so the
topology update below is ours. It is pure numpy/scipy on (cells (n, 3) int, coords
(m, 2)) arrays; it runs only at insertion events (a few per run), so plain Python
sets and loops over the few *affected* nodes are used there; everything per cell or per
facet (facet extraction, scoring, adjacency) is vectorised. Nothing here runs inside a
time step.

Method (the paper's section 3.3, Fig 2c "along element boundary"):
1. facets = edges of the triangles; a facet on the periodic boundary is identified with
   its periodic image (the two cells on either side of the periodic boundary are
   neighbours across it, and the pair opens together);
2. for each failed cell, the facet to open is the cell edge whose normal is closest to
   the major principal (crack-opening) direction, preferring an edge that continues an
   existing crack (shares a node with an opened facet);
3. around every node (periodic class of nodes) touching opened facets, the incident
   cells are grouped by connectivity through *unopened* facets; each group gets its own
   copy of the node (the first group keeps the original). A crack tip therefore stays
   closed until the crack reaches another crack, a boundary or wraps periodically;
4. the result keeps the cell order; `parent` maps new node -> old node so nodal state
   (u, v, mass) transfers exactly, and cell state (damage, tags) is unchanged.

Periodicity after duplication: pairing periodic nodes by coordinates breaks once two
copies share a coordinate, so the topology carries node *classes* (a class = the set of
nodes that are one point of the periodic medium: 1 interior, 2 edge, 4 corner nodes);
duplication splits a class by group. `Topology.node_class` is the contract the periodic
rebuild uses (see `class_masters` and `class_periodic_map`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .errors import InputError

#: edge k of a triangle joins local vertices EDGE_LOCAL[k]
EDGE_LOCAL = np.array([[0, 1], [1, 2], [2, 0]])


# --------------------------------------------------------------------------- topology


@dataclass
class Topology:
    """Facets of a P1 triangle mesh with periodic identification (pure arrays, SI)."""

    cells: np.ndarray          # (nc, 3) int64 node indices
    coords: np.ndarray         # (nn, 2) float64, m
    facets: np.ndarray         # (nf, 2) int64 sorted node pairs
    cell_facets: np.ndarray    # (nc, 3) facet of local edge k (nodes EDGE_LOCAL[k])
    facet_cells: np.ndarray    # (nf, 2) the cells on either side, -1 on the boundary
    partner: np.ndarray        # (nf,) periodic image facet, -1 if none (interior/unpaired)
    node_class: np.ndarray     # (nn,) periodic class id (smallest node index of the class)
    x0: tuple | None = None    # lower-left corner of the periodic cell, m
    lengths: tuple | None = None  # (a, b) periodic lengths, m (None: not periodic)

    @property
    def n_facets(self) -> int:
        """Number of facets (a periodic pair counts twice)."""
        return len(self.facets)

    def neighbour(self, f: np.ndarray) -> np.ndarray:
        """(k, 2) cells on either side of facets f, across the periodic boundary too."""
        f = np.asarray(f)
        fc = self.facet_cells[f].copy()
        p = self.partner[f]
        bnd = (fc[:, 1] < 0) & (p >= 0)
        fc[bnd, 1] = self.facet_cells[p[bnd], 0]
        return fc

    def facet_shift(self, f: np.ndarray) -> np.ndarray:
        """(k, 2) lattice vector from facet f to its partner (0 if none), m."""
        f = np.asarray(f)
        out = np.zeros((len(f), 2))
        p = self.partner[f]
        ok = p >= 0
        if ok.any():
            c1 = self.coords[self.facets[f[ok]]].mean(axis=1)
            c2 = self.coords[self.facets[p[ok]]].mean(axis=1)
            out[ok] = _round_to_lattice(c2 - c1, self.lengths)
        return out


def _round_to_lattice(d: np.ndarray, lengths) -> np.ndarray:
    """Round displacement vectors d (k, 2) to the nearest periodic lattice vector, m."""
    if lengths is None:
        return np.zeros_like(d)
    L = np.asarray(lengths, dtype=float)
    return np.round(d / L) * L


def check_mesh_arrays(cells, coords):
    """Validate (cells (n,3) int, coords (m,2)) and return them as int64/float64 arrays."""
    cells = np.asarray(cells)
    coords = np.asarray(coords, dtype=float)
    if cells.ndim != 2 or cells.shape[1] != 3:
        raise InputError("cells shape", cells.shape, "(n, 3) triangle node indices")
    if coords.ndim != 2 or coords.shape[1] < 2:
        raise InputError("coords shape", coords.shape, "(m, 2) node coordinates")
    if cells.size and (cells.min() < 0 or cells.max() >= len(coords)):
        raise InputError("cell node index", (int(cells.min()), int(cells.max())),
                         f"in [0, {len(coords) - 1}]")
    return cells.astype(np.int64), coords[:, :2].copy()


def periodic_node_classes(coords, x0, lengths, tol=None) -> np.ndarray:
    """Class id per node: nodes that are one point of the periodic medium share it (min index)."""
    coords = np.asarray(coords, dtype=float)
    n = len(coords)
    cls = np.arange(n)
    if lengths is None:
        return cls
    x0 = np.asarray(x0, dtype=float)
    L = np.asarray(lengths, dtype=float)
    if tol is None:
        tol = 1e-8 * float(L.max())
    parent = np.arange(n)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for d in (0, 1):
        lo = np.flatnonzero(np.abs(coords[:, d] - x0[d]) < tol)
        hi = np.flatnonzero(np.abs(coords[:, d] - x0[d] - L[d]) < tol)
        if len(lo) != len(hi):
            raise InputError(f"periodic boundary nodes (direction {d})", (len(lo), len(hi)),
                             "the same number on opposite sides")
        if len(lo) == 0:
            continue
        shifted = coords[hi].copy()
        shifted[:, d] -= L[d]
        dist, j = cKDTree(coords[lo]).query(shifted)
        if dist.max() > tol:
            raise InputError(f"periodic node mismatch (direction {d}), m", float(dist.max()),
                             f"<= {tol:g}")
        for a, b in zip(lo[j], hi):
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)]) if n else cls
    # class id = smallest node index in the class
    mins = np.full(n, n, dtype=np.int64)
    np.minimum.at(mins, roots, np.arange(n))
    return mins[roots]


def build_topology(cells, coords, x0=None, lengths=None, node_class=None, tol=None) -> Topology:
    """Facets, cell-facet and facet-cell adjacency and periodic facet pairs of a triangle mesh.

    lengths=None: no periodicity. node_class: precomputed classes (e.g. after duplication),
    else computed from coordinates.
    """
    cells, coords = check_mesh_arrays(cells, coords)
    nc = len(cells)
    e = cells[:, EDGE_LOCAL]                      # (nc, 3, 2)
    e = np.sort(e.reshape(-1, 2), axis=1)
    facets, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cell_facets = inv.reshape(nc, 3)
    nf = len(facets)
    owner = np.repeat(np.arange(nc), 3)
    counts = np.bincount(inv, minlength=nf)
    if counts.max(initial=0) > 2:
        raise InputError("facet multiplicity", int(counts.max()), "<= 2 (a manifold mesh)")
    order = np.argsort(inv, kind="stable")
    first = np.zeros(nf + 1, dtype=np.int64)
    first[1:] = np.cumsum(counts)
    facet_cells = np.full((nf, 2), -1, dtype=np.int64)
    facet_cells[:, 0] = owner[order[first[:-1]]]
    two = counts == 2
    facet_cells[two, 1] = owner[order[first[:-1][two] + 1]]

    if node_class is None:
        node_class = periodic_node_classes(coords, x0, lengths, tol)
    node_class = np.asarray(node_class, dtype=np.int64)
    partner = np.full(nf, -1, dtype=np.int64)
    if lengths is not None:
        bnd = np.flatnonzero(~two)
        key = np.sort(node_class[facets[bnd]], axis=1)
        # a boundary facet whose two nodes are each periodic images of another facet's nodes
        periodic_nodes = np.bincount(node_class, minlength=len(coords))[node_class[facets[bnd]]] > 1
        cand = bnd[periodic_nodes.all(axis=1)]
        key = key[periodic_nodes.all(axis=1)]
        if len(cand):
            uk, kinv, kcnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
            kinv = kinv.reshape(-1)
            o = np.argsort(kinv, kind="stable")
            start = np.zeros(len(uk) + 1, dtype=np.int64)
            start[1:] = np.cumsum(kcnt)
            pairs = kcnt == 2
            fa = cand[o[start[:-1][pairs]]]
            fb = cand[o[start[:-1][pairs] + 1]]
            partner[fa] = fb
            partner[fb] = fa
    return Topology(cells, coords, facets, cell_facets, facet_cells, partner, node_class,
                    None if x0 is None else tuple(map(float, x0)),
                    None if lengths is None else tuple(map(float, lengths)))


def node_cells_csr(cells: np.ndarray, n_nodes: int) -> sp.csr_matrix:
    """Node -> incident cells as a CSR pattern (row = node, indices = cells)."""
    nc = len(cells)
    data = np.ones(cells.size, dtype=np.int8)
    m = sp.csr_matrix((data, (cells.reshape(-1), np.repeat(np.arange(nc), 3))),
                      shape=(n_nodes, nc))
    m.sort_indices()
    return m


# --------------------------------------------------------------------------- facet choice


def edge_normals(cells, coords) -> np.ndarray:
    """(nc, 3, 2) unit normals of each cell's edges (EDGE_LOCAL order), reference config."""
    p = coords[cells]                              # (nc, 3, 2)
    t = p[:, EDGE_LOCAL[:, 1]] - p[:, EDGE_LOCAL[:, 0]]
    n = np.stack([t[..., 1], -t[..., 0]], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def choose_facets(topo: Topology, failed_cells, directions, opened=None,
                  continue_cos: float = 0.8, shadow_cos: float = 0.9,
                  return_shadowed: bool = False):
    """Facet to open per failed cell (-1: none), given major principal directions (k, 2).

    Score of an edge = |n . d| (n its normal, d the crack-opening direction). The batch
    grows cracks front by front, deterministically (no dependence on rank or cell order):
    1. extension first: among the remaining cells, the edges that share a node (periodic
       class) with an opened facet and score >= continue_cos; the best one (ties: lowest
       cell index) opens, and the search repeats, so a crack runs through a failed band;
    2. when nothing extends, a new crack starts at the best-scoring remaining cell that is
       not *shadowed*: a cell is shadowed when an opened facet aligned with its direction
       (|n_f . d| >= shadow_cos) already touches it (one crack per crack band, not one per
       failed cell).
    Boundary edges without a periodic image and opened edges are never chosen. Shadowed
    cells get -1 (with return_shadowed, their mask is returned too: they may extend a crack
    at a later event).
    """
    failed_cells = np.asarray(failed_cells, dtype=np.int64)
    d = np.asarray(directions, dtype=float).reshape(-1, 2)
    if len(d) != len(failed_cells):
        raise InputError("directions length", len(d), f"{len(failed_cells)} (one per failed cell)")
    k = len(failed_cells)
    out = np.full(k, -1, dtype=np.int64)
    shadowed = np.zeros(k, dtype=bool)
    if k == 0:
        return (out, shadowed) if return_shadowed else out
    n = edge_normals(topo.cells[failed_cells], topo.coords)
    dn = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    score = np.abs(np.einsum("ckj,cj->ck", n, dn))          # (k, 3)
    cf = topo.cell_facets[failed_cells]                      # (k, 3)
    openable = (topo.facet_cells[cf, 1] >= 0) | (topo.partner[cf] >= 0)
    score[~openable] = -1.0
    is_open = np.zeros(topo.n_facets, dtype=bool)
    if opened is not None and len(opened):
        is_open[np.asarray(opened, dtype=np.int64)] = True
        is_open[topo.partner[is_open & (topo.partner >= 0)]] = True
    cls = topo.node_class
    nn = len(topo.coords)
    crack_class = np.zeros(nn, dtype=bool)
    crack_class[cls[topo.facets[is_open].reshape(-1)]] = True
    # unit normals of the opened facets, by node class (for the shadow test)
    X = topo.coords

    def facet_normal(f):
        t = X[topo.facets[f, 1]] - X[topo.facets[f, 0]]
        return np.array([t[1], -t[0]]) / np.linalg.norm(t)

    class_normals: dict[int, list] = {}
    for f in np.flatnonzero(is_open):
        nf = facet_normal(f)
        for c in cls[topo.facets[f]]:
            class_normals.setdefault(int(c), []).append(nf)
    edge_cls = cls[topo.facets[cf]]                          # (k, 3, 2)
    cell_cls = cls[topo.cells[failed_cells]]                 # (k, 3)
    remaining = np.ones(k, dtype=bool)

    def open_facet(i, e):
        f = int(cf[i, e])
        out[i] = f
        remaining[i] = False
        for ff in (f, int(topo.partner[f])):
            if ff >= 0:
                is_open[ff] = True
        nf = facet_normal(f)
        for c in cls[topo.facets[f]]:
            crack_class[c] = True
            class_normals.setdefault(int(c), []).append(nf)

    while remaining.any():                                   # few cells per insertion event
        s = np.where(is_open[cf], -1.0, score)
        s[~remaining] = -1.0
        touches = crack_class[edge_cls].any(axis=2)          # (k, 3) edge shares a crack node
        ext = np.where(touches & (s >= continue_cos), s, -1.0)
        if ext.max() >= 0:
            i, e = np.unravel_index(np.argmax(ext), ext.shape)   # first max: lowest cell row
            open_facet(i, e)
            continue
        # no extension possible: start a new crack at the best unshadowed cell
        cand = np.flatnonzero(remaining & (s.max(axis=1) >= 0))
        if len(cand) == 0:
            break
        best = cand[np.lexsort((failed_cells[cand], -s[cand].max(axis=1)))]
        started = False
        for i in best:
            shade = False
            for c in cell_cls[i]:
                for nf in class_normals.get(int(c), ()):
                    if abs(float(nf @ dn[i])) >= shadow_cos:
                        shade = True
                        break
                if shade:
                    break
            if shade:
                shadowed[i] = True
                remaining[i] = False
                continue
            open_facet(i, int(np.argmax(s[i])))
            started = True
            break
        if not started:
            break
    return (out, shadowed) if return_shadowed else out


# --------------------------------------------------------------------------- duplication


@dataclass
class Split:
    """Result of a node duplication: the new mesh arrays and the maps to transfer state."""

    cells: np.ndarray          # (nc, 3) new cells, same order as before
    coords: np.ndarray         # (nn_new, 2) m
    parent: np.ndarray         # (nn_new,) old node of each new node (identity for the first nn_old)
    node_class: np.ndarray     # (nn_new,) periodic class of each new node
    opened: np.ndarray         # (k,) opened facets (old facet ids; periodic pairs: one of each)
    pairs: "FacePairs"         # node pairs of the faces of each opened facet, for contact
    n_new_nodes: int = 0

    def transfer(self, nodal: np.ndarray) -> np.ndarray:
        """Nodal state (nn_old, ...) on the new nodes: exact copy via parent."""
        return np.asarray(nodal)[self.parent]


@dataclass
class FacePairs:
    """Both faces of each opened facet: side-1/side-2 nodes of its two ends, SI."""

    a1: np.ndarray             # (k,) node of end a on side 1 (cell c1)
    b1: np.ndarray             # (k,) node of end b on side 1
    a2: np.ndarray             # (k,) the same ends on side 2 (cell c2)
    b2: np.ndarray
    c1: np.ndarray             # (k,) cell on side 1
    c2: np.ndarray             # (k,) cell on side 2
    shift: np.ndarray          # (k, 2) reference lattice vector X(side 2) - X(side 1), m
    length: np.ndarray         # (k,) reference facet length, m
    normal: np.ndarray         # (k, 2) reference unit normal, outward from c1
    facet: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # facet ids

    def __len__(self) -> int:
        return len(self.a1)

    @staticmethod
    def empty() -> "FacePairs":
        """No pairs."""
        z = np.zeros(0, dtype=np.int64)
        return FacePairs(z, z, z, z, z, z, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), z)


def canonical_opened(topo: Topology, opened) -> np.ndarray:
    """Opened facet ids, one per periodic pair (the smaller id), sorted and unique."""
    f = np.unique(np.asarray(opened, dtype=np.int64))
    p = topo.partner[f]
    f = np.where((p >= 0) & (p < f), p, f)
    return np.unique(f)


def duplicate_nodes(topo: Topology, opened) -> Split:
    """Duplicate nodes along the opened facets of the ORIGINAL topology (cumulative set).

    Always call with the full set of opened facets of the original (uncracked) mesh: the
    split is then a pure function of that set (rank and history independent).
    """
    opened = canonical_opened(topo, opened)
    nn = len(topo.coords)
    is_open = np.zeros(topo.n_facets, dtype=bool)
    is_open[opened] = True
    has_p = topo.partner >= 0
    is_open[topo.partner[is_open & has_p]] = True

    cls = topo.node_class
    # class -> member nodes
    corder = np.argsort(cls, kind="stable")
    ucls, cstart = np.unique(cls[corder], return_index=True)
    cstart = np.append(cstart, nn)
    cls_pos = {int(c): i for i, c in enumerate(ucls)} if len(opened) else {}
    n2c = node_cells_csr(topo.cells, nn)
    # node -> facets (CSR)
    nf = topo.n_facets
    n2f = sp.csr_matrix((np.ones(2 * nf, np.int8), (topo.facets.reshape(-1), np.repeat(np.arange(nf), 2))),
                        shape=(nn, nf))
    n2f.sort_indices()

    new_cells = topo.cells.copy()
    new_coords = [topo.coords]
    parent = [np.arange(nn)]
    keys: dict[int, tuple[int, int]] = {}         # node -> (old class, group) for split classes
    next_node = nn
    affected = np.unique(cls[topo.facets[opened].reshape(-1)]) if len(opened) else np.zeros(0, int)
    for k in affected:                            # only the nodes along the cracks
        members = corder[cstart[cls_pos[int(k)]]:cstart[cls_pos[int(k)] + 1]]
        groups = _cell_groups(topo, members, n2c, n2f, is_open)
        if len(groups) < 2:
            continue
        for m in np.sort(members):
            touching = [gi for gi, g in enumerate(groups) if (topo.cells[g] == m).any()]
            for gi in touching:
                if gi == touching[0]:
                    node = int(m)                 # the first group touching m keeps it
                else:
                    node = next_node
                    next_node += 1
                    new_coords.append(topo.coords[m][None, :])
                    parent.append(np.array([m]))
                    g = groups[gi]
                    rows = new_cells[g]
                    rows[topo.cells[g] == m] = node
                    new_cells[g] = rows
                keys[node] = (int(k), gi)

    coords = np.concatenate(new_coords, axis=0)
    parent = np.concatenate(parent)
    node_class = np.concatenate([cls, np.zeros(next_node - nn, dtype=np.int64)])
    by_key: dict = {}
    for node in sorted(keys):
        by_key.setdefault(keys[node], []).append(node)
    for nodes in by_key.values():
        node_class[nodes] = min(nodes)
    pairs = face_pairs(topo, opened, new_cells, coords)
    return Split(new_cells, coords, parent, node_class, opened, pairs, next_node - nn)


def _cell_groups(topo: Topology, members, n2c, n2f, is_open) -> list[np.ndarray]:
    """Cells around one periodic node class, grouped by connection through unopened facets."""
    inc = np.unique(np.concatenate([n2c.indices[n2c.indptr[m]:n2c.indptr[m + 1]] for m in members]))
    pos = {int(c): i for i, c in enumerate(inc)}
    uf = list(range(len(inc)))

    def find(i):
        while uf[i] != i:
            uf[i] = uf[uf[i]]
            i = uf[i]
        return i

    facs = np.unique(np.concatenate([n2f.indices[n2f.indptr[m]:n2f.indptr[m + 1]] for m in members]))
    for f in facs:
        if is_open[f]:
            continue
        c1, c2 = topo.facet_cells[f]
        if c2 < 0:
            p = topo.partner[f]
            if p < 0:
                continue
            c2 = topo.facet_cells[p, 0]   # neighbour across the periodic boundary
        if int(c1) in pos and int(c2) in pos:
            r1, r2 = find(pos[int(c1)]), find(pos[int(c2)])
            if r1 != r2:
                uf[max(r1, r2)] = min(r1, r2)
    roots = np.array([find(i) for i in range(len(inc))])
    return [inc[roots == r] for r in np.unique(roots)]   # ordered by their smallest cell


def face_pairs(topo: Topology, opened, new_cells, new_coords) -> FacePairs:
    """Node pairs of both faces of each opened facet, from the split cells (same cell order)."""
    opened = np.asarray(opened, dtype=np.int64)
    if len(opened) == 0:
        return FacePairs.empty()
    fc = topo.neighbour(opened)
    c1, c2 = fc[:, 0], fc[:, 1]
    a, b = topo.facets[opened, 0], topo.facets[opened, 1]
    # local position of old nodes a, b in c1; for c2 use the partner facet's nodes if periodic
    p = topo.partner[opened]
    per = (topo.facet_cells[opened, 1] < 0) & (p >= 0)
    a2_old, b2_old = a.copy(), b.copy()
    if per.any():
        # partner facet nodes matched to a, b by class
        pa, pb = topo.facets[p[per], 0], topo.facets[p[per], 1]
        swap = topo.node_class[pa] != topo.node_class[a[per]]
        a2_old[per] = np.where(swap, pb, pa)
        b2_old[per] = np.where(swap, pa, pb)
    a1 = _local_node(topo.cells[c1], new_cells[c1], a)
    b1 = _local_node(topo.cells[c1], new_cells[c1], b)
    a2 = _local_node(topo.cells[c2], new_cells[c2], a2_old)
    b2 = _local_node(topo.cells[c2], new_cells[c2], b2_old)
    X = topo.coords
    shift = np.zeros((len(opened), 2))
    shift[per] = _round_to_lattice(X[a2_old[per]] - X[a[per]], topo.lengths)
    t = X[b] - X[a]
    length = np.linalg.norm(t, axis=1)
    n = np.stack([t[:, 1], -t[:, 0]], axis=1) / length[:, None]
    third = X[topo.cells[c1]].mean(axis=1)
    flip = np.einsum("kj,kj->k", n, X[a] - third) < 0      # make n outward from c1
    n[flip] *= -1
    return FacePairs(a1, b1, a2, b2, c1, c2, shift, length, n, opened)


def _local_node(old_rows, new_rows, old_node):
    """The new node standing where old_node is in each cell row."""
    hit = old_rows == old_node[:, None]
    if not hit.any(axis=1).all():
        raise RuntimeError("facet node not found in its cell (topology inconsistent)")
    return new_rows[np.arange(len(old_node)), np.argmax(hit, axis=1)]


# --------------------------------------------------------------------------- checks


def cell_areas(cells, coords) -> np.ndarray:
    """Signed-positive areas of P1 triangles, m^2."""
    p = coords[cells]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def lumped_mass(cells, coords, rho_cell) -> np.ndarray:
    """Row-sum lumped P1 mass per node (kg per m thickness): rho * area / 3 to each vertex."""
    m = np.zeros(len(coords))
    np.add.at(m, cells.reshape(-1), np.repeat(rho_cell * cell_areas(cells, coords) / 3.0, 3))
    return m


# =========================================================================== DOLFINx layer
# The topology above works on global arrays. On a distributed DOLFINx mesh the driver
# gathers the (small) global cell/node arrays to every rank (allgather: each rank then runs
# the same deterministic split), builds the new mesh from rank 0's copy with
# dolfinx.mesh.create_mesh (DOLFINx's partitioner redistributes it), and moves state by
# global ids: cells by original_cell_index, nodes by geometry.input_global_indices.


def _dolfinx():
    """Import dolfinx after dolfinx_solver (the wheel needs it first)."""
    import dolfinx_solver  # noqa: F401
    import dolfinx
    return dolfinx


def _allgather_concat(comm, a: np.ndarray) -> np.ndarray:
    """Concatenate the arrays of all ranks (rank order) on every rank."""
    parts = comm.allgather(np.ascontiguousarray(a))
    return np.concatenate(parts, axis=0) if parts else a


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
    all_cid = _allgather_concat(comm, cid)
    all_cells_inp = _allgather_concat(comm, inp[gdm])
    all_tags = _allgather_concat(comm, tag[:n_own])
    all_inp = _allgather_concat(comm, inp)
    all_x = _allgather_concat(comm, x)
    input_ids, first = np.unique(all_inp, return_index=True)
    coords = all_x[first]
    nc = len(all_cid)
    cells = np.empty((nc, 3), dtype=np.int64)
    cells[all_cid] = np.searchsorted(input_ids, all_cells_inp)
    tags = np.empty(nc, dtype=np.int32)
    tags[all_cid] = all_tags
    return GlobalMesh(cells, coords, tags, input_ids)


def rebuild_mesh(comm, cells, coords, tags, x0, lengths, like=None, path=None, sha256=None):
    """A new distributed RVEMesh from global arrays (rank 0's copy is used), same cell order.

    Cell tags come from `tags` through original_cell_index; facet tags 11-14 are the
    exterior facets on the cell's sides (crack faces inside the cell get none).
    """
    dolfinx = _dolfinx()
    from dolfinx import mesh as dmesh
    tdim = 2
    if comm.rank == 0:
        c = np.asarray(cells, dtype=np.int64)
        x = np.asarray(coords, dtype=np.float64)[:, :2]
    else:
        c = np.zeros((0, 3), dtype=np.int64)
        x = np.zeros((0, 2), dtype=np.float64)
    import basix.ufl
    import ufl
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
    tol = 1e-9 * float(L.max())
    fac, val = [], []
    for tag, (ax, v) in {11: (0, x0[0]), 12: (0, x0[0] + L[0]), 13: (1, x0[1]), 14: (1, x0[1] + L[1])}.items():
        f = dmesh.locate_entities_boundary(msh, tdim - 1, lambda p, ax=ax, v=v: np.abs(p[ax] - v) < tol)
        fac.append(f)
        val.append(np.full(len(f), tag, np.int32))
    fac, val = np.concatenate(fac), np.concatenate(val)
    order = np.argsort(fac, kind="stable")
    ft = dmesh.meshtags(msh, tdim - 1, fac[order].astype(np.int32), val[order])
    ft.name = "sides"
    try:
        from .mesh import RVEMesh
    except ImportError:                             # pragma: no cover
        from .periodic import BoxRVE as RVEMesh
    return RVEMesh(mesh=msh, cell_tags=ct, facet_tags=ft, path=path, sha256=sha256,
                   x0=tuple(map(float, x0)), lengths=tuple(map(float, L)),
                   report={"cells": int(comm.allreduce(msh.topology.index_map(tdim).size_local)),
                           "cracked": True})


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
    v = np.asarray(values_local)[:n_owned]
    ids = _allgather_concat(comm, np.asarray(ids_local)[:n_owned])
    vals = _allgather_concat(comm, v)
    out = np.zeros((n_global,) + v.shape[1:], dtype=v.dtype)
    out[ids] = vals
    return out


def gather_cellwise(comm, values_owned: np.ndarray, cell_ids_owned: np.ndarray, n_global: int) -> np.ndarray:
    """Global (n_cells, ...) array, row = original cell index, from owned cell values."""
    v = np.asarray(values_owned)
    ids = _allgather_concat(comm, np.asarray(cell_ids_owned))
    vals = _allgather_concat(comm, v)
    out = np.zeros((n_global,) + v.shape[1:], dtype=v.dtype)
    out[ids] = vals
    return out


# --------------------------------------------------------------------------- periodicity


def class_masters(node_class: np.ndarray, coords: np.ndarray, x0, lengths, tol=None) -> np.ndarray:
    """Master node per node: in each class, the member off the right/top sides (lowest id).

    This replaces coordinate pairing once copies share coordinates: two copies of a split
    periodic point are different classes even at the same place.
    """
    coords = np.asarray(coords, float)
    x0 = np.asarray(x0, float)
    L = np.asarray(lengths, float)
    if tol is None:
        tol = 1e-8 * float(L.max())
    slave_like = (np.abs(coords[:, 0] - x0[0] - L[0]) < tol).astype(int) + \
                 (np.abs(coords[:, 1] - x0[1] - L[1]) < tol).astype(int)
    n = len(coords)
    order = np.lexsort((np.arange(n), slave_like, node_class))
    cls_sorted = node_class[order]
    first = np.r_[True, cls_sorted[1:] != cls_sorted[:-1]]
    master_sorted = order[np.maximum.accumulate(np.where(first, np.arange(n), 0))]
    master = np.empty(n, dtype=np.int64)
    master[order] = master_sorted
    return master


def class_periodic_map(V, rve, node_ids_local: np.ndarray, master_global: np.ndarray):
    """The PeriodicMap pairing nodes by class (master_global: fracture node id -> master id,
    see class_masters) instead of by coordinates, through PeriodicMap.from_masters."""
    from .periodic import PeriodicMap
    comm = V.mesh.comm
    imap = V.dofmap.index_map
    n_owned = imap.size_local
    n_loc = n_owned + imap.num_ghosts
    glob = imap.local_to_global(np.arange(n_loc, dtype=np.int32)).astype(np.int64)
    ids = np.asarray(node_ids_local[:n_loc], dtype=np.int64)
    # V-global index of every fracture node id (owned nodes answer)
    glob_of_id = np.full(len(master_global), -1, dtype=np.int64)
    glob_of_id[_allgather_concat(comm, ids[:n_owned])] = _allgather_concat(comm, glob[:n_owned])
    return PeriodicMap.from_masters(V, rve, glob_of_id[np.asarray(master_global, dtype=np.int64)[ids]])


# =========================================================================== explicit hook


@dataclass
class RemeshData:
    """Same fields as rvehom.explicit.Remesh (used when explicit.py is not importable)."""

    rve: object
    node_parent: np.ndarray
    cell_parent: np.ndarray
    periodic_factory: object = None


@dataclass(frozen=True)
class FractureParams:
    """Options of the discrete fracture pass."""

    every: int = 10                 # check for failed cells every k explicit steps
    residual: float = 1e-3          # a cell has failed when f(kappa) <= residual * f_t
    continue_cos: float = 0.8       # an edge extends a crack when |n.d| >= this
    shadow_cos: float = 0.9         # an aligned crack touching a cell shadows it (no new crack)
    max_per_event: int = 0          # cap of facets opened per event (0: no cap)
    output_every: int = 0           # write the crack line mesh every k steps (0: at events only)
    contact: "object" = None        # rvehom.contact.ContactParams (None: defaults)

    def __post_init__(self):
        from .errors import check_range
        check_range("fracture every", self.every, 1, 10 ** 7)
        check_range("fracture residual", self.residual, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("fracture continue_cos", self.continue_cos, 0.0, 1.0)
        check_range("fracture shadow_cos", self.shadow_cos, 0.0, 1.0)
        check_range("fracture max_per_event", self.max_per_event, 0, 10 ** 9)
        check_range("fracture output_every", self.output_every, 0, 10 ** 9)
        if self.contact is None:
            from .contact import ContactParams
            object.__setattr__(self, "contact", ContactParams())


class FractureHook:
    """`model.add_callback` hook: opens failed facets, returns an explicit.Remesh.

    Also owns the contact contributor (`self.contact`, for `model.add_force`), the crack
    outputs (line mesh series, picture) and the event log with timings.
    """

    def __init__(self, rve, materials, bc: str = "periodic", params: FractureParams | None = None,
                 out_dir=None):
        self.params = params or FractureParams()
        self.bc = bc
        self.periodic = bc == "periodic"
        comm = rve.mesh.comm
        self.comm = comm
        self.rve0 = rve
        self.x0, self.lengths = tuple(rve.x0), tuple(rve.lengths)
        self.g = gather_mesh(rve.mesh, rve.cell_tags)
        self.topo = build_topology(self.g.cells, self.g.coords, self.x0,
                                   self.lengths if self.periodic else None)
        by_tag = materials.by_tag() if hasattr(materials, "by_tag") else dict(materials)
        self.E_cell = np.array([by_tag[int(t)].E for t in self.g.tags], dtype=float)
        self.h_cell = np.sqrt(2.0 * cell_areas(self.g.cells, self.g.coords))
        self.area = float(cell_areas(self.g.cells, self.g.coords).sum())
        self.opened = np.zeros(0, dtype=np.int64)
        self.split: Split | None = None
        self.cells_cur = self.g.cells
        self.coords_cur = self.g.coords
        self.class_cur = self.topo.node_class
        self.mesh_cur = rve.mesh
        self.rve_cur = rve
        self.processed = np.zeros(len(self.g.cells), dtype=bool)
        self.events: list[dict] = []
        self.out_dir = out_dir
        self._series: list[tuple[float, str]] = []
        from .contact import CrackContact
        self.contact = CrackContact(self, self.params.contact)

    # ------------------------------------------------------------------ numbering
    @property
    def n_opened(self) -> int:
        """Number of opened facets (a periodic pair counts once)."""
        return int(len(self.opened))

    def _geom_ids(self, mesh) -> np.ndarray:
        """Global node id (fracture numbering) of each local geometry node of mesh."""
        return node_ids(mesh, self.g.input_ids if mesh is self.rve0.mesh else None)

    def local_node_ids(self, model) -> np.ndarray:
        """Global node id of each local node (owned + ghost) of model.V."""
        return dof_node_ids(model.V, self._geom_ids(model.V.mesh))

    def _local_cell_ids(self, model) -> np.ndarray:
        """Original cell index of each row of the model's cell arrays (owned cells)."""
        oci = np.asarray(model.mesh.topology.original_cell_index, dtype=np.int64)
        return oci[np.asarray(model.cells)]

    # ------------------------------------------------------------------ callback
    def __call__(self, model):
        """Open the facets of newly failed cells; a Remesh, or None when nothing opens."""
        comm = self.comm
        failed = np.asarray(model.failed_cells(self.params.residual), dtype=bool)
        if getattr(self, "_rows_V", None) is not model.V:     # cached per function space
            self._rows, self._rows_V = self._local_cell_ids(model), model.V
        rows = self._rows
        new = failed & ~self.processed[rows]
        n_new = int(np.count_nonzero(new))
        if (comm.allreduce(n_new) if comm.size > 1 else n_new) == 0:
            self._maybe_output(model)
            return None
        t0 = _time()
        ang = np.asarray(model.crack_angles())[new]
        cid = _allgather_concat(comm, rows[new])
        ang = _allgather_concat(comm, ang)
        o = np.argsort(cid, kind="stable")
        cid, ang = cid[o], ang[o]
        ang = np.where(np.isfinite(ang), ang, 0.0)
        self.processed[cid] = True
        d = np.c_[np.cos(ang), np.sin(ang)]
        f, shadowed = choose_facets(self.topo, cid, d, self.opened, self.params.continue_cos,
                                    self.params.shadow_cos, return_shadowed=True)
        # shadowed cells count as cracked: the discrete crack beside them represents their
        # band (re-examining them later with their rotated direction would chop the band)
        f = f[f >= 0]
        if self.params.max_per_event:
            f = f[: self.params.max_per_event]
        f = np.setdiff1d(canonical_opened(self.topo, f), self.opened)
        if len(f) == 0:
            self._maybe_output(model)
            return None
        opened = np.union1d(self.opened, f)
        split = duplicate_nodes(self.topo, opened)
        t1 = _time()
        new_rve = rebuild_mesh(comm, split.cells, split.coords, self.g.tags, self.x0, self.lengths,
                               path=getattr(self.rve0, "path", None), sha256=getattr(self.rve0, "sha256", None))
        t2 = _time()
        remesh = self._remesh(model, split, new_rve)
        t3 = _time()
        self.events.append({"t": float(model.t), "step": int(model.nstep), "new_facets": int(len(f)),
                            "opened_facets": int(len(opened)), "new_nodes": int(split.n_new_nodes),
                            "nodes": int(len(split.coords)), "time_topology": t1 - t0,
                            "time_create_mesh": t2 - t1, "time_maps": t3 - t2})
        self.opened, self.split = opened, split
        self.cells_cur, self.coords_cur, self.class_cur = split.cells, split.coords, split.node_class
        self.mesh_cur, self.rve_cur = new_rve.mesh, new_rve
        return remesh

    def _remesh(self, model, split: Split, new_rve):
        """The explicit.Remesh for the new mesh: node and cell parents, periodic factory."""
        dolfinx = _dolfinx()
        comm = self.comm
        try:
            from .explicit import Remesh
        except ImportError:                       # explicit.py absent: same fields, ours
            Remesh = RemeshData
        # old numbering: fracture id -> old V global node index
        Vold = model.V
        imap = Vold.dofmap.index_map
        n_own = imap.size_local
        ids_old = self.local_node_ids(model)
        glob_old = imap.local_to_global(np.arange(n_own, dtype=np.int32)).astype(np.int64)
        id2glob = np.full(len(self.coords_cur), -1, dtype=np.int64)
        id2glob[_allgather_concat(comm, ids_old[:n_own])] = _allgather_concat(comm, glob_old)
        # new fracture id -> previous fracture id (the groups only ever refine)
        prev = np.empty(len(split.coords), dtype=np.int64)
        prev[split.cells.ravel()] = self.cells_cur.ravel()
        Vnew = dolfinx.fem.functionspace(new_rve.mesh, ("Lagrange", 1, (2,)))
        ids_new = dof_node_ids(Vnew, node_ids(new_rve.mesh))
        node_parent = id2glob[prev[ids_new]]
        # cells: original index -> old global cell index
        tdim = model.mesh.topology.dim
        cim = model.mesh.topology.index_map(tdim)
        nco = cim.size_local
        oci_old = np.asarray(model.mesh.topology.original_cell_index, dtype=np.int64)[:nco]
        o2g = np.full(len(split.cells), -1, dtype=np.int64)
        o2g[_allgather_concat(comm, oci_old)] = _allgather_concat(
            comm, cim.local_range[0] + np.arange(nco, dtype=np.int64))
        ncn = new_rve.mesh.topology.index_map(tdim).size_local
        cell_parent = o2g[np.asarray(new_rve.mesh.topology.original_cell_index, dtype=np.int64)[:ncn]]
        factory = None
        if self.periodic:
            master = class_masters(split.node_class, split.coords, self.x0, self.lengths)

            def factory(V, rve, master=master):
                return class_periodic_map(V, rve, dof_node_ids(V, node_ids(rve.mesh)), master)
        import dataclasses
        names = {f.name for f in dataclasses.fields(Remesh)}
        key = "periodic_factory" if "periodic_factory" in names else "periodic_pairs"
        return Remesh(rve=new_rve, node_parent=node_parent, cell_parent=cell_parent, **{key: factory})

    # ------------------------------------------------------------------ outputs
    def global_displacement(self, model) -> np.ndarray:
        """Total displacement (n_nodes, 2) in the fracture numbering, on every rank, m."""
        ids = self.local_node_ids(model)
        n_own = model.V.dofmap.index_map.size_local
        return gather_nodal(self.comm, np.asarray(model.full_displacement()), ids, n_own,
                            len(self.coords_cur))

    def global_cell_values(self, model, values) -> np.ndarray:
        """Per-cell values of the model's rows, gathered by original cell index."""
        return gather_cellwise(self.comm, np.asarray(values), self._local_cell_ids(model),
                               len(self.g.cells))

    def crack_segments(self, u=None) -> np.ndarray:
        """(k, 2, 2) current end points of the opened facets (side 1), m."""
        if self.split is None or len(self.split.pairs) == 0:
            return np.zeros((0, 2, 2))
        p = self.split.pairs
        X = self.coords_cur if u is None else self.coords_cur + u
        return np.stack([X[p.a1], X[p.b1]], axis=1)

    def _maybe_output(self, model, force=False):
        """Write the crack line mesh when an output step (or an event) is due."""
        k = self.params.output_every
        if self.out_dir is None or not (force or (k and model.nstep % k == 0)):
            return
        self.write_cracks(model)

    def write_cracks(self, model, path=None) -> str | None:
        """Opened facets as a VTK line mesh (meshio .vtu) + a .pvd time series; rank 0 writes."""
        import os
        u = self.global_displacement(model)
        seg = self.crack_segments(u)
        if self.comm.rank != 0:
            return None
        import meshio
        d = self.out_dir or "."
        os.makedirs(d, exist_ok=True)
        name = path or os.path.join(d, f"cracks_{len(self._series):04d}.vtu")
        pts = np.zeros((2 * len(seg), 3))
        pts[:, :2] = seg.reshape(-1, 2)
        lines = np.arange(2 * len(seg)).reshape(-1, 2)
        meshio.write(name, meshio.Mesh(pts, [("line", lines)] if len(seg) else [("line", np.zeros((0, 2), int))]))
        self._series.append((float(model.t), os.path.basename(name)))
        pvd = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "<Collection>"]
        pvd += [f'<DataSet timestep="{t:.9g}" file="{f}"/>' for t, f in self._series]
        pvd += ["</Collection>", "</VTKFile>"]
        from .provenance import atomic_write_text
        atomic_write_text(os.path.join(d, "cracks.pvd"), "\n".join(pvd) + "\n")
        return name

    def picture(self, model, path, scale: float | None = None, title: str | None = None) -> str | None:
        """Off-screen PNG of the deformed cracked cell over its damage field (paper Fig 4)."""
        u = self.global_displacement(model)
        omega = self.global_cell_values(model, model.damage_field())
        if self.comm.rank != 0:
            return None
        return render_crack_picture(path, self.cells_cur, self.coords_cur, u, omega,
                                    self.crack_nodes(), scale=scale, title=title)

    def crack_nodes(self) -> np.ndarray:
        """(k, 2, 2) node ids [[a1, b1], [a2, b2]] of both faces of each opened facet."""
        if self.split is None or len(self.split.pairs) == 0:
            return np.zeros((0, 2, 2), dtype=np.int64)
        p = self.split.pairs
        return np.stack([np.c_[p.a1, p.b1], np.c_[p.a2, p.b2]], axis=1)

    def summary(self) -> dict:
        """Counts and timings for the result JSON."""
        ev = self.events
        return {"opened_facets": self.n_opened, "events": len(ev),
                "nodes_added": int(len(self.coords_cur) - len(self.g.coords)),
                "time_topology": float(sum(e["time_topology"] for e in ev)),
                "time_create_mesh": float(sum(e["time_create_mesh"] for e in ev)),
                "time_maps": float(sum(e["time_maps"] for e in ev)),
                "event_log": ev, "params": {k: (v if not hasattr(v, "__dataclass_fields__") else
                                                 dict(v.__dict__)) for k, v in self.params.__dict__.items()}}


def _time() -> float:
    """Wall clock, s."""
    import time
    return time.perf_counter()


def render_crack_picture(path, cells, coords, u, omega, crack_nodes, scale=None, title=None) -> str:
    """pyvista off-screen PNG: deformed mesh (u x scale) coloured by damage, crack faces in black."""
    import pyvista as pv
    pv.OFF_SCREEN = True
    L = float(np.ptp(coords, axis=0).max())
    umax = float(np.abs(u).max()) if len(u) else 0.0
    if scale is None:
        scale = 0.05 * L / umax if umax > 0 else 1.0
    pts = np.zeros((len(coords), 3))
    pts[:, :2] = coords + scale * u
    grid = pv.UnstructuredGrid(np.c_[np.full(len(cells), 3), cells].ravel(),
                               np.full(len(cells), pv.CellType.TRIANGLE, dtype=np.uint8), pts)
    grid.cell_data["damage"] = np.asarray(omega, float)
    pl = pv.Plotter(off_screen=True, window_size=(900, 900))
    pl.add_mesh(grid, scalars="damage", cmap="viridis", clim=(0.0, 1.0), show_edges=False,
                scalar_bar_args={"title": "damage omega"})
    cn = np.asarray(crack_nodes).reshape(-1, 2)
    if len(cn):
        lines = pv.PolyData(pts[cn.ravel()])
        lines.lines = np.c_[np.full(len(cn), 2), np.arange(2 * len(cn)).reshape(-1, 2)].ravel()
        pl.add_mesh(lines, color="black", line_width=2)
    pl.add_text(title or f"deformed x{scale:.3g}; damage; crack faces black", font_size=10)
    pl.view_xy()
    pl.screenshot(str(path))
    pl.close()
    return str(path)


def make_fracture_hook(params: FractureParams, model, rve, materials, bc: str = "periodic",
                       out_dir=None) -> FractureHook:
    """Attach the fracture callback and the contact force to an ExplicitRVE.

    Call before model.run(...); afterwards `finish_fracture(hook, model, picture, result)`.
    """
    hook = FractureHook(rve, materials, bc, params, out_dir=out_dir)
    model.add_callback(hook, every=params.every)
    model.add_force(hook.contact)
    return hook


def finish_fracture(hook: FractureHook | None, model, picture: str | None = None,
                    result: dict | None = None) -> dict:
    """After the run: picture, last crack line mesh; returns the JSON block `fracture` (also put
    into result when given). Without a hook only the damage picture is drawn (if asked)."""
    if hook is None:
        if picture:
            damage_picture(model, picture)
        return {}
    if hook.out_dir is not None:
        hook.write_cracks(model)
    if picture:
        hook.picture(model, picture)
    out = hook.summary()
    out["contact"] = hook.contact.energy(model)
    if result is not None:
        result["fracture"] = out
    return out


def damage_picture(model, path) -> str | None:
    """Picture of the deformed (uncracked) cell over its damage, for runs without --fracture."""
    mesh = model.mesh
    g = gather_mesh(mesh, None)
    comm = mesh.comm
    ids = dof_node_ids(model.V, np.searchsorted(g.input_ids, np.asarray(mesh.geometry.input_global_indices)))
    n_own = model.V.dofmap.index_map.size_local
    u = gather_nodal(comm, np.asarray(model.full_displacement()), ids, n_own, len(g.coords))
    oci = np.asarray(mesh.topology.original_cell_index, dtype=np.int64)[np.asarray(model.cells)]
    omega = gather_cellwise(comm, np.asarray(model.damage_field()), oci, len(g.cells))
    if comm.rank != 0:
        return None
    return render_crack_picture(path, g.cells, g.coords, u, omega, np.zeros((0, 2, 2), int))
