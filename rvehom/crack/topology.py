"""Crack topology of a P1 triangle mesh: facets, periodic classes, facet choice, node duplication.

Pure numpy/scipy on (cells (n, 3) int, coords (m, 2) float, m) arrays: no DOLFINx, no MPI.
Written by hand for rvehom: no well-kept library inserts inter-element cracks into a
DOLFINx mesh (Akantu's cohesive insertion works on its own mesh type only). It runs only
at insertion events; the node duplication is vectorised over the whole cumulative crack
(it is redone from the original mesh at every event, and a run past the peak has an event
every few check intervals: 146 on a 15.6k-cell cell, the former per-node Python loops took
40 % of that run), the facet choice loops over the newly failed cells. Nothing here runs
inside a time step.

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
rebuild uses (see `class_masters` here and `crack.distributed.class_periodic_map`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from ..errors import InputError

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

    normals: dict[int, np.ndarray] = {}

    def facet_normal(f):
        """Unit normal of facet f (computed when a shadow test first needs it)."""
        nf = normals.get(f)
        if nf is None:
            t = X[topo.facets[f, 1]] - X[topo.facets[f, 0]]
            nf = normals[f] = np.array([t[1], -t[0]]) / np.linalg.norm(t)
        return nf

    class_facets: dict[int, list] = {}           # node class -> the opened facets touching it
    of = np.flatnonzero(is_open)
    for f, c in zip(np.repeat(of, 2).tolist(), cls[topo.facets[of]].reshape(-1).tolist()):
        class_facets.setdefault(c, []).append(f)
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
        for c in cls[topo.facets[f]]:
            crack_class[c] = True
            class_facets.setdefault(int(c), []).append(f)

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
                for ff in class_facets.get(int(c), ()):
                    if abs(float(facet_normal(ff) @ dn[i])) >= shadow_cos:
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


def open_failed_cells(topo: Topology, opened, processed, cells, angles, continue_cos: float = 0.8,
                      shadow_cos: float = 0.9, max_per_event: int = 0):
    """One insertion event (the fracture criterion and insertion shared by the RVE's FractureHook
    and the layer driver): newly failed `cells` (sorted original cell ids, not yet processed) with
    their crack normal `angles` (rad, NaN taken as 0) are marked in `processed` (in place; shadowed
    cells count as processed: the crack beside them represents their band); one facet per cell is
    chosen (choose_facets), capped at max_per_event (0: no cap), and the ORIGINAL mesh is re-split
    with the cumulative set. Returns (new facets, all opened facets, Split), or None when nothing
    new opens."""
    cells = np.asarray(cells, dtype=np.int64)
    ang = np.where(np.isfinite(angles), angles, 0.0)
    processed[cells] = True
    d = np.c_[np.cos(ang), np.sin(ang)]
    f, _ = choose_facets(topo, cells, d, opened, continue_cos, shadow_cos, return_shadowed=True)
    f = f[f >= 0]
    if max_per_event:
        f = f[:max_per_event]
    f = np.setdiff1d(canonical_opened(topo, f), opened)
    if len(f) == 0:
        return None
    opened = np.union1d(opened, f)
    return f, opened, duplicate_nodes(topo, opened)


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

    Around every periodic node class touching an opened facet, the incident cells are grouped
    by connection through unopened facets (the connected components of a graph whose vertices
    are the (class, cell) incidences; groups ordered by their smallest cell). A class with two
    or more groups is split: each of its nodes keeps its index in the first group that touches
    it and gets a new node in every further one; new nodes are numbered by (class, node, group).
    The new nodes of one (class, group) form a new class (id: their smallest node index).
    Vectorised over all classes (it runs at every insertion event on the whole cumulative set).
    """
    opened = canonical_opened(topo, opened)
    nn = len(topo.coords)
    cls = topo.node_class
    cells = topo.cells
    nc = len(cells)
    new_cells = cells.copy()
    if len(opened) == 0:
        return Split(new_cells, topo.coords.copy(), np.arange(nn), cls.copy(), opened, FacePairs.empty(), 0)
    is_open = np.zeros(topo.n_facets, dtype=bool)
    is_open[opened] = True
    has_p = topo.partner >= 0
    is_open[topo.partner[is_open & has_p]] = True
    affected = np.zeros(max(nn, int(cls.max()) + 1), dtype=bool)
    affected[cls[topo.facets[opened].reshape(-1)]] = True

    # vertices: the (class, cell) incidences of the affected classes, sorted by (class, cell)
    inc_m = cells.reshape(-1)
    inc_c = np.repeat(np.arange(nc, dtype=np.int64), 3)
    inc_k = cls[inc_m]
    sel = np.flatnonzero(affected[inc_k])
    vkey = np.unique(inc_k[sel] * nc + inc_c[sel])
    # edges: an unopened facet joins its two cells around the class of each of its ends
    f = np.flatnonzero(~is_open)
    c1, c2 = topo.facet_cells[f, 0], topo.facet_cells[f, 1].copy()
    p = topo.partner[f]
    across = (c2 < 0) & (p >= 0)
    c2[across] = topo.facet_cells[p[across], 0]    # neighbour across the periodic boundary
    keep = c2 >= 0
    f, c1, c2 = f[keep], c1[keep], c2[keep]
    ek = cls[topo.facets[f]]                        # (k, 2): the class of each end
    nv = len(vkey)

    def vertex(key):
        """Index of the (class, cell) vertices key in vkey (each must be an incidence)."""
        i = np.searchsorted(vkey, key)
        if len(key) and not np.array_equal(vkey[np.minimum(i, nv - 1)], key):
            raise RuntimeError("a facet's cell does not hold its node's class (topology inconsistent)")
        return i

    ea, eb = [], []
    for end in (0, 1):
        on = affected[ek[:, end]]
        k = ek[on, end]
        ea.append(vertex(k * nc + c1[on]))
        eb.append(vertex(k * nc + c2[on]))
    ea, eb = np.concatenate(ea), np.concatenate(eb)
    g = sp.csr_matrix((np.ones(len(ea), np.int8), (ea, eb)), shape=(nv, nv))
    _, label = csgraph.connected_components(g, directed=False)
    vk, vc = vkey // nc, vkey % nc
    # groups: per class, ordered by their smallest cell
    nl = int(label.max()) + 1
    lmin = np.full(nl, nc, dtype=np.int64)
    np.minimum.at(lmin, label, vc)
    lk = np.empty(nl, dtype=np.int64)
    lk[label] = vk
    lorder = np.lexsort((lmin, lk))
    first_of_class = np.ones(nl, dtype=bool)
    first_of_class[1:] = lk[lorder][1:] != lk[lorder][:-1]
    start = np.maximum.accumulate(np.where(first_of_class, np.arange(nl), 0))
    gi_of_label = np.empty(nl, dtype=np.int64)
    gi_of_label[lorder] = np.arange(nl) - start
    ngroups = np.zeros(len(affected), dtype=np.int64)
    np.maximum.at(ngroups, lk, gi_of_label + 1)
    split = ngroups >= 2

    # node copies: one per (node, group touching it) of a split class, numbered by (class, node, group)
    sel = sel[split[inc_k[sel]]]
    v_of = np.searchsorted(vkey, inc_k[sel] * nc + inc_c[sel])
    gi = gi_of_label[label[v_of]]
    m, k = inc_m[sel], inc_k[sel]
    G = int(ngroups.max()) + 1
    trip, tinv = np.unique((k * nn + m) * G + gi, return_inverse=True)
    tk, tm, tg = trip // G // nn, trip // G % nn, trip % G
    first = np.ones(len(trip), dtype=bool)          # sorted by (class, node, group): a node's first group
    first[1:] = (tk * nn + tm)[1:] != (tk * nn + tm)[:-1]
    node = tm.copy()
    n_new = int((~first).sum())
    node[~first] = nn + np.arange(n_new)
    rows = sel // 3
    new_cells[rows, sel % 3] = node[tinv]
    coords = np.concatenate([topo.coords, topo.coords[tm[~first]]], axis=0)
    parent = np.concatenate([np.arange(nn), tm[~first]])
    node_class = np.concatenate([cls, np.zeros(n_new, dtype=np.int64)])
    gkey = tk * G + tg                               # the new classes: one per (class, group)
    ug, ginv = np.unique(gkey, return_inverse=True)
    gmin = np.full(len(ug), nn + n_new, dtype=np.int64)
    np.minimum.at(gmin, ginv, node)
    node_class[node] = gmin[ginv]
    pairs = face_pairs(topo, opened, new_cells, coords)
    return Split(new_cells, coords, parent, node_class, opened, pairs, n_new)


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
