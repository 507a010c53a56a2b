"""Penalty contact between the two faces of every opened facet (vectorised numpy, SI units).

Written by hand for rvehom: the contact pairs come from our own node duplication
(`rvehom.crack.topology`), which no library knows about. Per-pair arithmetic is vectorised over
all pairs; nothing loops over nodes or pairs in Python inside a time step.

Model (node-to-node on the duplicated copies, lumped over each facet):
* every opened facet of reference length L contributes two node pairs (its two ends),
  side 1 (cell c1) node i and side 2 (cell c2) node j, each with weight w = L / 2 (m, per
  unit thickness);
* gap vector g = (u_j - u_i) - H s, where s is the reference lattice vector between the
  two copies (0 inside the cell, a period across the periodic boundary) and H the macro
  displacement gradient (only needed when u is the *total* displacement); the normal n is
  the current outward normal of the side-1 facet, g_n = g . n (> 0 open), g_t = g . t;
* normal penalty p = factor * E / h (Pa/m; E the larger modulus of the two cells, h the
  mean cell size), pair stiffness k_n = p w (N/m per m); force only under closure,
  f_n = max(k_n <-g_n> - c v_n, 0) with contact damping c = 2 zeta sqrt(k_n m_eff) acting
  only on closed pairs: an open crack carries no traction (no cohesion, no adhesion);
* tangential penalty k_t = ratio_t k_n with Coulomb friction: an elastic tangential spring
  s_t (history per pair) is returned to |k_t s_t| <= mu f_n (stick/slip);
* energies: stored = sum 1/2 k_n <-g_n>^2 + 1/2 k_t s_t^2 (J/m); dissipated = friction
  (mu f_n |slip|) + damping (work of the damping force on the leapfrog-centred increment
  (u_{n+1} - u_{n-1}) / 2), accumulated. The work of the contact forces is NOT counted
  here: it is the integrator's ledger (the explicit model's `energies["contact"]`, or the
  test integrator's), and `penalty_energy_gain(work, report)` = work - stored - dissipated
  is the energy the discrete penalty scheme creates (penalty contact can gain energy);
* stable step: the contact springs (all pairs taken closed) enter the explicit model's
  dt_crit power iteration on M^-1 (K + K_c) (`linear_stiffness`); their Gershgorin bound
  max_i 2 sum_p k_p / m_i (`omega2_bound`) goes into the reported element bound, and is added
  to omega_max^2 instead with the buffer-zone search; dt is recomputed when pairs appear.

Penetration: under a closing traction sigma the penetration is sigma / p = sigma h /
(factor E), i.e. sigma / (factor E) of the cell size (Munjiza); at the ceramic's f_t
(250 MPa, E 304 GPa) and the default factor 2 that is 4e-4 h.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import check_range
from .topology import FacePairs, Split, Topology


@dataclass(frozen=True)
class ContactParams:
    """Penalty contact parameters (dimensionless unless stated)."""

    penalty_factor: float = 2.0     # p = factor * E / h
    tangential_ratio: float = 0.5   # k_t / k_n
    friction: float = 0.3           # Coulomb coefficient mu
    damping: float = 0.1            # contact damping, fraction of critical per pair
    search: bool = False            # buffer-zone node-to-segment search for non-partner faces
    buffer: float = 0.5             # buffer-zone size for that search, in cell sizes h
    search_every: int = 20          # rebuild the candidate list at least every k steps
    oppose_cos: float = 0.5         # a node meets a segment only if n_node . n_seg < -oppose_cos
    max_contacts: int = 2           # node-segment contacts per node assumed by the dt bound
    segment_extension: float = 0.1  # a node projecting within this share beyond a segment end counts

    def __post_init__(self):
        check_range("contact penalty factor", self.penalty_factor, 0.0, 1e4, lo_open=True)
        check_range("contact tangential ratio", self.tangential_ratio, 0.0, 10.0)
        check_range("contact friction", self.friction, 0.0, 10.0)
        check_range("contact damping", self.damping, 0.0, 1.0)
        check_range("contact buffer", self.buffer, 0.0, 10.0, lo_open=True)
        check_range("contact search every", self.search_every, 1, 10 ** 7)
        check_range("contact oppose cos", self.oppose_cos, 0.0, 1.0)
        check_range("contact max contacts", self.max_contacts, 1, 100)
        check_range("contact segment extension", self.segment_extension, 0.0, 0.5)


class _EnergyAccounts:
    """Contact energy accounts shared by partner and search contact (J/m, per unit thickness)."""

    stored: float
    dissipated: float

    @property
    def energy(self) -> float:
        """Contact energy, J/m: stored penalty energy + friction/damping dissipation."""
        return self.stored + self.dissipated


class PenaltyContact(_EnergyAccounts):
    """Penalty contact on node pairs of opened facets; state = tangential springs + energies."""

    def __init__(self, pairs: FacePairs, coords, mass, E_cell, h_cell, params: ContactParams | None = None):
        """pairs: topology.FacePairs (node ids in the current numbering); coords (nn, 2) m;
        mass (nn,) lumped nodal mass, kg/m; E_cell, h_cell: per-cell modulus (Pa), size (m)."""
        self.params = params or ContactParams()
        P = self.params
        k = len(pairs)
        self.i = np.concatenate([pairs.a1, pairs.b1]).astype(np.int64)
        self.j = np.concatenate([pairs.a2, pairs.b2]).astype(np.int64)
        self.ia = np.concatenate([pairs.a1, pairs.a1]).astype(np.int64)   # side-1 facet ends
        self.ib = np.concatenate([pairs.b1, pairs.b1]).astype(np.int64)
        self.shift = np.concatenate([pairs.shift, pairs.shift]).reshape(-1, 2)
        w = np.concatenate([pairs.length, pairs.length]) / 2.0
        c1 = np.concatenate([pairs.c1, pairs.c1]).astype(np.int64)
        c2 = np.concatenate([pairs.c2, pairs.c2]).astype(np.int64)
        E_cell = np.asarray(E_cell, float)
        h_cell = np.asarray(h_cell, float)
        E = np.maximum(E_cell[c1], E_cell[c2]) if k else np.zeros(0)
        h = 0.5 * (h_cell[c1] + h_cell[c2]) if k else np.zeros(0)
        # the reference normal fixes the orientation sign of the current one
        X = np.asarray(coords, float)[:, :2]
        t0 = X[self.ib] - X[self.ia]
        n0 = np.concatenate([pairs.normal, pairs.normal]).reshape(-1, 2)
        self.sign = np.where(t0[:, 1] * n0[:, 0] - t0[:, 0] * n0[:, 1] >= 0, 1.0, -1.0)
        self.X = X
        self.live = self.i != self.j            # crack tips not split yet: inert pairs
        self.kn = P.penalty_factor * E / np.maximum(h, 1e-300) * w * self.live
        self.kt = P.tangential_ratio * self.kn
        mass = np.asarray(mass, float)
        self.mass = mass
        mi, mj = mass[self.i], mass[self.j]
        meff = mi * mj / np.maximum(mi + mj, 1e-300)
        self.c = 2.0 * P.damping * np.sqrt(self.kn * meff)
        self.n_nodes = len(X)
        self.st = np.zeros(len(self.i))          # elastic tangential spring, m
        self.gt_prev = None
        self.F = np.zeros((len(self.i), 2))      # last pair force on the side-2 node, N/m
        self.Fd = np.zeros((len(self.i), 2))     # damping part of it, N/m
        self.d_prev = None                       # relative displacement u_j - u_i at t_n, m
        self.d_prev2 = None                      # ... and at t_{n-1}, m
        self.stored = 0.0
        self.dissipated = 0.0
        self.n_closed = 0
        self.max_penetration = 0.0               # largest <-g_n> seen, m
        self.h = h
        self._idle = True                        # no force, no tangential spring (fast path)

    def __len__(self) -> int:
        return int(self.live.sum())

    # ------------------------------------------------------------------ kinematics
    def _normals(self, u):
        """Current unit normal (k, 2) outward from side 1, and tangent."""
        xa = self.X[self.ia] + u[self.ia]
        xb = self.X[self.ib] + u[self.ib]
        t = xb - xa
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
        n = self.sign[:, None] * np.stack([t[:, 1], -t[:, 0]], axis=1)
        return n, t

    def gaps(self, u, H=None):
        """Normal and tangential gaps (k,), m, and normals/tangents for displacement u (nn, 2)."""
        u = np.asarray(u, float).reshape(-1, 2)
        g = u[self.j] - u[self.i]
        if H is not None:
            g = g - self.shift @ np.asarray(H, float).T
        n, t = self._normals(u)
        return np.einsum("kd,kd->k", g, n), np.einsum("kd,kd->k", g, t), n, t

    # ------------------------------------------------------------------ forces
    def forces(self, u, v, dt, H=None, Hdot=None, kernel: str = "numpy") -> np.ndarray:
        """Contact forces (nn, 2), N/m, on the nodes for displacement u and velocity v (nn, 2).

        Advances the tangential springs and the energy counters by one step dt (s): call
        once per time step, with the displacement at which the internal forces are taken.
        kernel "compiled": the same arithmetic by rvehom.fused.pair_forces (numba).
        """
        u = np.asarray(u, float).reshape(-1, 2)
        v = np.asarray(v, float).reshape(-1, 2)
        if kernel == "compiled":
            return self._forces_compiled(u, v, H, Hdot)
        f = np.zeros((self.n_nodes, 2))
        if len(self.i) == 0:
            return f
        gn, gt, n, t = self.gaps(u, H)
        if self._idle and not np.any((gn < 0) & self.live):
            # fast path: nothing closed now nor at the last call (no force, no spring, no
            # pending damping account): only the kinematic history advances
            self.gn_last, self.gt_prev = gn, gt
            self.d_prev2, self.d_prev = self.d_prev, u[self.j] - u[self.i]
            self.stored, self.n_closed = 0.0, 0
            return f
        vr = v[self.j] - v[self.i]
        if Hdot is not None:
            vr = vr - self.shift @ np.asarray(Hdot, float).T
        vn = np.einsum("kd,kd->k", vr, n)
        pen = np.maximum(-gn, 0.0) * self.live
        closed = pen > 0
        self.gn_last = gn                        # normal gaps of the last call, m
        fn = np.where(closed, np.maximum(self.kn * pen - self.c * vn, 0.0), 0.0)   # compressive
        # tangential spring with Coulomb return
        dgt = np.zeros_like(gt) if self.gt_prev is None else gt - self.gt_prev
        self.gt_prev = gt
        st_trial = np.where(closed, self.st + dgt, 0.0)
        ft_trial = self.kt * st_trial
        lim = self.params.friction * fn
        slip = np.abs(ft_trial) > lim
        ft = np.where(slip, np.sign(ft_trial) * lim, ft_trial)
        st_new = np.where(self.kt > 0, ft / np.where(self.kt > 0, self.kt, 1.0), 0.0)
        d_fric = np.abs(ft) * np.abs(st_trial - st_new)
        # springs released on opening: their energy leaves the stored account as dissipation
        d_open = np.where(~closed, 0.5 * self.kt * self.st ** 2, 0.0)
        self.st = st_new
        Fd = np.where(closed, fn - self.kn * pen, 0.0)[:, None] * n   # damping part of the force
        # force on side-2 node j: push along +n (apart) and resist tangential sliding
        F = fn[:, None] * n - ft[:, None] * t
        np.add.at(f, self.j, F)
        np.add.at(f, self.i, -F)
        # damping dissipation (J per m thickness), leapfrog-consistent: the damping force taken
        # at t_n works on the centred increment (d_{n+1} - d_{n-1}) / 2, accounted one step late
        d = u[self.j] - u[self.i]
        if self.d_prev is not None and self.d_prev2 is not None:
            dd = 0.5 * (d - self.d_prev2)
            self.dissipated -= float(np.sum(self.Fd * dd))
        self.d_prev2, self.d_prev = self.d_prev, d
        self.F, self.Fd = F, Fd
        self.stored = float(np.sum(0.5 * self.kn * pen ** 2 + 0.5 * self.kt * self.st ** 2))
        self.dissipated += float(d_fric.sum() + d_open.sum())
        self.n_closed = int(closed.sum())
        if self.n_closed:
            self.max_penetration = max(self.max_penetration, float(pen.max()))
        self._idle = self.n_closed == 0            # then F = Fd = 0 and st = 0
        return f

    # ------------------------------------------------------------------ compiled form
    def kernel_state(self) -> tuple:
        """(arrays, acc): the pair arrays and per-pair history of rvehom.fused.pair_forces (pi,
        pj, ia, ib, shift, X, sign, live, kn, kt, c, mu, st, gt_prev, d_prev, d_prev2, F, Fd,
        gn_last; contiguous, advanced in place by the kernel) and its scalar state acc (fused.A_*).
        Call `kernel_store(acc)` after the kernel ran."""
        hist = 0 if self.d_prev is None else (1 if self.d_prev2 is None else 2)
        has_gt = self.gt_prev is not None
        acc = np.array([self.stored, self.dissipated, self.n_closed, self.max_penetration, float(self._idle),
                        hist, float(has_gt)])
        ks = getattr(self, "_kstate", None)
        if ks is not None and all(a is b for a, b in zip(ks[12:], (self.st, self.gt_prev, self.d_prev, self.d_prev2,
                                                                  self.F, self.Fd, self.gn_last))):
            return ks, acc                     # the kernel's own arrays (not replaced since)
        k = len(self.i)
        z1, z2 = (lambda: np.zeros(k)), (lambda: np.zeros((k, 2)))     # noqa: E731
        self.gt_prev = np.ascontiguousarray(self.gt_prev, float) if has_gt else z1()
        self.d_prev = np.ascontiguousarray(self.d_prev, float) if hist >= 1 else z2()
        self.d_prev2 = np.array(self.d_prev2, float) if hist == 2 else z2()   # never the same object as d_prev
        self.st = np.ascontiguousarray(self.st, float)
        self.F = np.ascontiguousarray(self.F, float)
        self.Fd = np.ascontiguousarray(self.Fd, float)
        if getattr(self, "gn_last", None) is None or len(self.gn_last) != k:
            self.gn_last = z1()
        if not hasattr(self, "_kconst"):
            c = np.ascontiguousarray
            self._kconst = (c(self.i, np.int64), c(self.j, np.int64), c(self.ia, np.int64), c(self.ib, np.int64),
                            c(self.shift, float), c(self.X, float), c(self.sign, float), c(self.live, bool),
                            c(self.kn, float), c(self.kt, float), c(self.c, float), float(self.params.friction))
        self._kstate = (*self._kconst, self.st, self.gt_prev, self.d_prev, self.d_prev2, self.F, self.Fd,
                        self.gn_last)
        return self._kstate, acc

    def kernel_store(self, acc) -> None:
        """The scalar state back from the kernel's acc (and which history arrays are valid)."""
        self.stored, self.dissipated = float(acc[0]), float(acc[1])
        self.n_closed, self.max_penetration, self._idle = int(acc[2]), float(acc[3]), bool(acc[4])
        hist = int(acc[5])
        if hist < 2 or not acc[6]:        # history not complete yet: the numpy path's None
            self._kstate = None
            if hist < 2:
                self.d_prev2 = None
            if hist < 1:
                self.d_prev = None
            if not acc[6]:
                self.gt_prev = None

    def _forces_compiled(self, u, v, H, Hdot) -> np.ndarray:
        """forces() by the compiled pair kernel."""
        from .. import fused
        f = np.zeros((self.n_nodes, 2))
        if len(self.i) == 0:
            return f
        H = np.zeros((2, 2)) if H is None else np.asarray(H, float)
        D = np.zeros((2, 2)) if Hdot is None else np.asarray(Hdot, float)
        arrays, acc = self.kernel_state()
        fused.pair_forces(np.ascontiguousarray(u), np.ascontiguousarray(v), H[0, 0], H[0, 1], H[1, 0], H[1, 1],
                          D[0, 0], D[0, 1], D[1, 0], D[1, 1], *arrays, acc, f)
        self.kernel_store(acc)
        return f

    # ------------------------------------------------------------------ time step
    def omega2_bound(self, mass) -> float:
        """Upper bound of the largest eigenvalue of M^-1 K_contact, 1/s^2 (Gershgorin)."""
        if len(self.i) == 0:
            return 0.0
        k = np.maximum(self.kn, self.kt)
        s = np.bincount(self.i, k, minlength=self.n_nodes) + np.bincount(self.j, k, minlength=self.n_nodes)
        mass = np.asarray(mass, float)
        ok = mass > 0
        return float(np.max(2.0 * s[ok] / mass[ok], initial=0.0))

    def damping_dt_factor(self) -> float:
        """Central-difference stability reduction sqrt(1 + zeta^2) - zeta for contact damping."""
        z = self.params.damping
        return float(np.sqrt(1.0 + z * z) - z)

    # ------------------------------------------------------------------ state transfer
    def pair_keys(self, facets) -> np.ndarray:
        """Key per pair: 2 * facet id + end (0: a, 1: b), from the facet ids of the FacePairs."""
        f = np.asarray(facets, dtype=np.int64)
        return np.concatenate([2 * f, 2 * f + 1])


def transfer_contact(old: PenaltyContact | None, new: PenaltyContact, old_facets, new_facets,
                     u=None, H=None) -> None:
    """Carry springs, last forces, relative displacements and energy accounts to new pairs.

    old_facets/new_facets: facet ids (of the original mesh) of the FacePairs each was built
    from; ends are matched by (facet, end). The nodal state must have been transferred
    exactly, so matched pairs see the same relative displacement; u (nn_new, 2) is the
    current displacement on the new numbering (H the macro displacement gradient if u is total).
    """
    if u is not None:
        # new pairs start from the current configuration (their copies coincide: no force)
        u = np.asarray(u, float).reshape(-1, 2)
        new.d_prev = u[new.j] - u[new.i]
        new.d_prev2 = new.d_prev.copy()
        new.gt_prev = new.gaps(u, H)[1]
    if old is None:
        return
    new.dissipated, new.stored = old.dissipated, old.stored
    new.max_penetration = old.max_penetration
    ko, kn = old.pair_keys(old_facets), new.pair_keys(new_facets)
    pos = {int(k): p for p, k in enumerate(ko)}
    idx = np.array([pos.get(int(k), -1) for k in kn], dtype=np.int64)
    has = idx >= 0
    new.st[has] = old.st[idx[has]]
    new.F[has] = old.F[idx[has]]
    new.Fd[has] = old.Fd[idx[has]]
    new._idle = not (np.any(new.st) or np.any(new.F) or np.any(new.Fd))
    # matched pairs keep their pending centred-increment account (d_n, d_{n-1}, F_n)
    for name in ("d_prev", "d_prev2", "gt_prev"):
        a_old, a_new = getattr(old, name), getattr(new, name)
        if a_old is not None and a_new is not None:
            a_new[has] = a_old[idx[has]]


# =========================================================================== buffer-zone search


@dataclass
class Segments:
    """Crack-face segments for the buffer-zone search (node ids in the contact numbering)."""

    a: np.ndarray              # (ns,) first node
    b: np.ndarray              # (ns,) second node
    normal: np.ndarray         # (ns, 2) reference unit normal, outward from the segment's material
    E: np.ndarray              # (ns,) modulus of the segment's cell, Pa
    h: np.ndarray              # (ns,) size of the segment's cell, m
    group: np.ndarray          # (ns,) facet id: the two faces of one facet share it (partner faces)

    def __len__(self) -> int:
        return len(self.a)


def segments_from_pairs(pairs, E_cell, h_cell) -> Segments:
    """Both faces of every opened facet whose faces are separated (a crack tip end may not be)."""
    live = (pairs.a1 != pairs.a2) | (pairs.b1 != pairs.b2)
    k = np.flatnonzero(live)
    E_cell = np.asarray(E_cell, float)
    h_cell = np.asarray(h_cell, float)
    c1, c2 = np.asarray(pairs.c1)[k], np.asarray(pairs.c2)[k]
    n = np.asarray(pairs.normal, float).reshape(-1, 2)[k]
    return Segments(np.r_[pairs.a1[k], pairs.a2[k]].astype(np.int64),
                    np.r_[pairs.b1[k], pairs.b2[k]].astype(np.int64),
                    np.r_[n, -n], np.r_[E_cell[c1], E_cell[c2]], np.r_[h_cell[c1], h_cell[c2]],
                    np.r_[k, k].astype(np.int64))


def ring_classes(cells, node_class) -> sp.csr_matrix:
    """(n_class x n_class) pattern: classes that share a cell (the 1-ring, periodic too)."""
    cells = np.asarray(cells, dtype=np.int64)
    cls = np.asarray(node_class, dtype=np.int64)
    n = int(cls.max()) + 1 if len(cls) else 0
    C = sp.csr_matrix((np.ones(cells.size, np.int8), (cls[cells].ravel(), np.repeat(np.arange(len(cells)), 3))),
                      shape=(n, len(cells)))
    R = (C @ C.T).tocsr()
    R.data[:] = 1
    return R


class SearchContact(_EnergyAccounts):
    """Node-to-segment penalty contact between crack faces that are NOT partners (SI units).

    Fragments can meet faces other than their partner face (large sliding, rotated pieces,
    a fragment pushed into another crack). Candidates (node, segment, periodic image) are
    found by a scipy cKDTree over the current node positions within a buffer distance
    `params.buffer * h` of each segment image and rebuilt only every `params.search_every`
    steps or as soon as a node has moved more than half the buffer since the last search
    (then no contact can be missed in between). Per step everything is vectorised over the
    candidates. Excluded: a segment touching the node's 1-ring (same piece, periodic classes
    included), the two faces of a facet the node lies on (the partner node-to-node contact
    handles them), segments whose current normal does not oppose the node's normal
    (n_node . n_seg >= -oppose_cos) and nodes deeper than the buffer.

    Two-pass symmetric: every crack-face node is a slave against every other face, with half
    the penalty of a node-to-node pair (so a flat face pressed onto another one carries the
    same stiffness p per unit length). Normal penalty p = factor * E / h, contact damping,
    tangential penalty with Coulomb friction and the energy accounts (stored, dissipated
    with the damping work on the centred increment) are those of PenaltyContact. The
    reaction on the segment is distributed linearly to its two nodes at the projection xi.
    """

    def __init__(self, segs: Segments, coords, mass, node_class, ring, lengths=None,
                 params: ContactParams | None = None, origin=None):
        """segs: the faces; coords (nn, 2) reference positions, m; mass (nn,) kg/m;
        node_class (nn,) periodic class; ring: ring_classes(...) pattern; lengths: periodic
        (a, b) in m or None; origin (nn,): the point of the uncracked medium each node copies
        (copies of one point are partners: a segment ending at a copy of the node is left to
        the node-to-node partner contact); None: every node its own point."""
        P = self.params = params or ContactParams()
        self.segs = segs
        self.X = np.asarray(coords, float)[:, :2]
        self.n_nodes = len(self.X)
        self.mass = np.asarray(mass, float)
        self.cls = np.asarray(node_class, dtype=np.int64)
        self.origin = np.arange(len(self.cls)) if origin is None else np.asarray(origin, dtype=np.int64)
        self.ring = ring
        ns = len(segs)
        # orientation sign of the current normal (rotated tangent) from the reference normal
        t0 = self.X[segs.b] - self.X[segs.a]
        self.sign = np.where(t0[:, 1] * segs.normal[:, 0] - t0[:, 0] * segs.normal[:, 1] >= 0, 1.0, -1.0)
        L0 = np.linalg.norm(t0, axis=1)
        # slave nodes: every node of a face; tributary length, modulus and size per node
        self.w = np.bincount(segs.a, L0 / 2, self.n_nodes) + np.bincount(segs.b, L0 / 2, self.n_nodes)
        self.E_node = np.zeros(self.n_nodes)
        np.maximum.at(self.E_node, np.r_[segs.a, segs.b], np.r_[segs.E, segs.E])
        cnt = np.bincount(np.r_[segs.a, segs.b], minlength=self.n_nodes)
        self.h_node = (np.bincount(segs.a, segs.h, self.n_nodes) + np.bincount(segs.b, segs.h, self.n_nodes)) \
            / np.maximum(cnt, 1)
        self.slaves = np.flatnonzero(cnt > 0)
        self.buffer = P.buffer * (float(segs.h.mean()) if ns else 0.0)   # m
        if lengths is None:
            self.lattice = np.zeros((1, 2))
        else:
            a, b = map(float, lengths)
            self.lattice = np.array([[i * a, j * b] for i in (-1, 0, 1) for j in (-1, 0, 1)])
        # partner exclusion: the four nodes of each facet id, by segment
        gmax = int(segs.group.max()) + 1 if ns else 0
        fn = np.full((gmax, 4), -1, dtype=np.int64)
        order = np.argsort(segs.group, kind="stable")
        g_sorted = segs.group[order]
        start = np.r_[0, np.flatnonzero(np.diff(g_sorted)) + 1]
        for off in (0, 1):
            pos = start + off
            ok = pos < len(order)
            ok[ok] &= g_sorted[pos[ok]] == g_sorted[start[ok]]
            s_ = order[pos[ok]]
            fn[segs.group[s_], 2 * off] = segs.a[s_]
            fn[segs.group[s_], 2 * off + 1] = segs.b[s_]
        self.group_nodes = fn
        self._empty_candidates()
        self.stored = self.dissipated = 0.0
        self.n_closed = 0
        self.max_penetration = 0.0
        self.n_searches = 0
        self.omega2_seen = 0.0                    # largest Gershgorin bound of the active pairs, 1/s^2
        self._x_search = None
        self._since = 0
        self._hist = []                           # (x, lat) of the last two calls, for the damping account

    # ------------------------------------------------------------------ candidates
    def _empty_candidates(self):
        z = np.zeros(0, dtype=np.int64)
        self.ci, self.cs, self.cl, self.key = z, z, z, z
        self.st = np.zeros(0)
        self.F = np.zeros((0, 2))
        self.Fd = np.zeros((0, 2))
        self.xi_F = np.zeros(0)

    def _positions(self, u, H):
        """Current node positions (nn, 2) and current lattice offsets (nl, 2), m."""
        x = self.X + u
        lat = self.lattice if H is None else self.lattice @ (np.eye(2) + np.asarray(H, float)).T
        return x, lat

    def _search(self, x, lat):
        """Rebuild the candidate list (node, segment, image) within the buffer; keep matched state."""
        segs = self.segs
        ns = len(segs)
        r = self.buffer
        self.n_searches += 1
        if ns == 0 or len(self.slaves) == 0:
            self._empty_candidates()
            return
        xa = (x[segs.a][None, :, :] + lat[:, None, :]).reshape(-1, 2)      # (nl * ns, 2)
        xb = (x[segs.b][None, :, :] + lat[:, None, :]).reshape(-1, 2)
        mid = 0.5 * (xa + xb)
        half = 0.5 * np.linalg.norm(xb - xa, axis=1)
        tree_n = cKDTree(x[self.slaves])
        tree_s = cKDTree(mid)
        M = tree_s.sparse_distance_matrix(tree_n, r + float(half.max()), output_type="ndarray")
        img, node = M["i"].astype(np.int64), self.slaves[M["j"].astype(np.int64)]
        seg = img % ns
        lid = img // ns
        # point-segment distance within the buffer
        ab = xb[img] - xa[img]
        l2 = np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-300)
        xi = np.clip(np.einsum("kd,kd->k", x[node] - xa[img], ab) / l2, 0.0, 1.0)
        dist = np.linalg.norm(x[node] - xa[img] - xi[:, None] * ab, axis=1)
        keep = dist <= r
        # exclusions: own 1-ring (same piece), faces of a facet the node lies on
        ring = self.ring
        ci, ca, cb = self.cls[node], self.cls[segs.a[seg]], self.cls[segs.b[seg]]
        in_ring = (np.asarray(ring[ci, ca]).ravel() > 0) | (np.asarray(ring[ci, cb]).ravel() > 0)
        on_facet = (self.group_nodes[segs.group[seg]] == node[:, None]).any(axis=1)
        o = self.origin
        copy_end = (o[segs.a[seg]] == o[node]) | (o[segs.b[seg]] == o[node])
        keep &= ~in_ring & ~on_facet & ~copy_end
        node, seg, lid = node[keep], seg[keep], lid[keep]
        key = (node * ns + seg) * len(self.lattice) + lid
        o = np.argsort(key)
        node, seg, lid, key = node[o], seg[o], lid[o], key[o]
        # carry the state of candidates present before (springs, pending damping account)
        st = np.zeros(len(key))
        F = np.zeros((len(key), 2))
        Fd = np.zeros((len(key), 2))
        xiF = np.zeros(len(key))
        if len(self.key):
            p = np.minimum(np.searchsorted(self.key, key), len(self.key) - 1)
            has = self.key[p] == key
            st[has] = self.st[p[has]]
            F[has] = self.F[p[has]]
            Fd[has] = self.Fd[p[has]]
            xiF[has] = self.xi_F[p[has]]
            # springs of candidates that left the list are released (dissipated)
            gone = np.ones(len(self.key), bool)
            gone[p[has]] = False
            self.dissipated += float(np.sum(0.5 * self._kt(self.ci[gone], self.cs[gone]) * self.st[gone] ** 2))
        self.ci, self.cs, self.cl, self.key = node, seg, lid, key
        self.st, self.F, self.Fd, self.xi_F = st, F, Fd, xiF
        self._x_search = x.copy()
        self._lat_search = lat.copy()
        self._since = 0

    def _need_search(self, x, lat) -> bool:
        """True when k steps have passed or something moved more than half the buffer."""
        if self._x_search is None or self._since >= self.params.search_every:
            return True
        dx = float(np.max(np.linalg.norm(x[self.slaves] - self._x_search[self.slaves], axis=1), initial=0.0))
        dl = float(np.max(np.linalg.norm(lat - self._lat_search, axis=1), initial=0.0))
        return dx + dl > 0.5 * self.buffer

    # ------------------------------------------------------------------ stiffness
    def _kn(self, node, seg):
        """Normal pair stiffness (N/m per m): half of p * tributary length (two-pass)."""
        s = self.segs
        E = np.maximum(self.E_node[node], s.E[seg])
        h = 0.5 * (self.h_node[node] + s.h[seg])
        return 0.5 * self.params.penalty_factor * E / np.maximum(h, 1e-300) * self.w[node]

    def _kt(self, node, seg):
        """Tangential pair stiffness, N/m per m."""
        return self.params.tangential_ratio * self._kn(node, seg)

    def omega2_bound(self, mass=None) -> float:
        """Estimate of the largest eigenvalue of M^-1 K_search, 1/s^2: Gershgorin with at most
        `max_contacts` node-segment contacts of stiffness p_max w / 2 per node (a slave row
        sums 2 k, a segment-node row at most 2 k per slave), and never below the largest
        row actually seen (`omega2_seen`, checked every step)."""
        if len(self.slaves) == 0:
            return 0.0
        s = self.segs
        pmax = self.params.penalty_factor * float(s.E.max()) / float(s.h.min())
        m = (self.mass if mass is None else np.asarray(mass, float))[self.slaves]
        w = self.w[self.slaves]
        ok = m > 0
        k = 0.5 * pmax * w[ok] * max(1.0, self.params.tangential_ratio)
        est = float(np.max(2.0 * self.params.max_contacts * k / m[ok]))
        return max(est, self.omega2_seen)

    # ------------------------------------------------------------------ forces
    def forces(self, u, v, dt, H=None, Hdot=None) -> np.ndarray:
        """Node-to-segment contact forces (nn, 2), N/m, for total u, v (nn, 2); once per step."""
        u = np.asarray(u, float).reshape(-1, 2)
        v = np.asarray(v, float).reshape(-1, 2)
        f = np.zeros((self.n_nodes, 2))
        if len(self.segs) == 0:
            return f
        x, lat = self._positions(u, H)
        if self._need_search(x, lat):
            self._search(x, lat)
        self._since += 1
        segs = self.segs
        i, s, li = self.ci, self.cs, self.cl
        if len(i) == 0:
            self.stored, self.n_closed = 0.0, 0
            self._hist = (self._hist + [(x, lat)])[-2:]
            return f
        # current segment geometry and normals (all segments), node normals
        ta = x[segs.b] - x[segs.a]
        la = np.maximum(np.linalg.norm(ta, axis=1), 1e-300)
        ns_all = self.sign[:, None] * np.stack([ta[:, 1], -ta[:, 0]], axis=1) / la[:, None]
        nn_ = np.zeros((self.n_nodes, 2))
        np.add.at(nn_, segs.a, ns_all)
        np.add.at(nn_, segs.b, ns_all)
        nn_ /= np.maximum(np.linalg.norm(nn_, axis=1, keepdims=True), 1e-300)
        a, b = segs.a[s], segs.b[s]
        off = lat[li]
        xa = x[a] + off
        t = ta[s] / la[s, None]
        n = ns_all[s]
        r = x[i] - xa
        xi = np.einsum("kd,kd->k", r, t) / la[s]
        g = np.einsum("kd,kd->k", r, n)
        opp = np.einsum("kd,kd->k", nn_[i], n) < -self.params.oppose_cos
        ext = self.params.segment_extension      # covers the gaps at convex vertices
        closed = opp & (xi >= -ext) & (xi <= 1.0 + ext) & (g < 0.0) & (g > -self.buffer)
        pen = np.where(closed, -g, 0.0)
        xc = np.clip(xi, 0.0, 1.0)
        # a node touching several segments at once (e.g. at a vertex) shares its penalty
        cnt = np.bincount(i[closed], minlength=self.n_nodes)[i]
        kn = self._kn(i, s) / np.maximum(cnt, 1)
        kt = self.params.tangential_ratio * kn
        voff = 0.0 if (Hdot is None) else self.lattice[li] @ np.asarray(Hdot, float).T
        vrel = v[i] - ((1 - xc)[:, None] * v[a] + xc[:, None] * v[b]) - voff
        vn = np.einsum("kd,kd->k", vrel, n)
        vt = np.einsum("kd,kd->k", vrel, t)
        ma, mb, mi = self.mass[a], self.mass[b], self.mass[i]
        ms = (1 - xc) * ma + xc * mb
        c = 2.0 * self.params.damping * np.sqrt(kn * mi * ms / np.maximum(mi + ms, 1e-300))
        fn = np.where(closed, np.maximum(kn * pen - c * vn, 0.0), 0.0)
        # tangential spring (relative sliding of the node over the segment) with Coulomb return
        st_trial = np.where(closed, self.st + vt * dt, 0.0)
        ft_trial = kt * st_trial
        lim = self.params.friction * fn
        slip = np.abs(ft_trial) > lim
        ft = np.where(slip, np.sign(ft_trial) * lim, ft_trial)
        st_new = np.where(kt > 0, ft / np.where(kt > 0, kt, 1.0), 0.0)
        d_fric = np.abs(ft) * np.abs(st_trial - st_new)
        d_open = np.where(~closed, 0.5 * kt * self.st ** 2, 0.0)
        self.st = st_new
        F = fn[:, None] * n - ft[:, None] * t                      # on the slave node
        Fd = np.where(closed, fn - kn * pen, 0.0)[:, None] * n
        np.add.at(f, i, F)
        np.add.at(f, a, -(1 - xc)[:, None] * F)
        np.add.at(f, b, -xc[:, None] * F)
        # damping: the damping force of the last call (projection xi_n) works on the centred
        # increment (d_{n+1} - d_{n-1}) / 2 of its contact point, d = x_i - x(xi_n) (leapfrog)
        if len(self._hist) == 2 and len(self.F):
            (x1, lat1), _ = self._hist
            xo = lat1[li]
            dd = 0.5 * (self._rel(x, off, i, a, b, self.xi_F) - self._rel(x1, xo, i, a, b, self.xi_F))
            self.dissipated -= float(np.sum(self.Fd * dd))
        self._hist = (self._hist + [(x, lat)])[-2:]
        self.F, self.Fd, self.xi_F = F, Fd, xc
        self.stored = float(np.sum(0.5 * kn * pen ** 2 + 0.5 * kt * self.st ** 2))
        self.dissipated += float(d_fric.sum() + d_open.sum())
        self.n_closed = int(closed.sum())
        if self.n_closed:
            self.max_penetration = max(self.max_penetration, float(pen.max()))
            k = np.where(closed, np.maximum(kn, kt), 0.0)
            row = np.bincount(i, 2 * k, self.n_nodes) + np.bincount(a, 2 * k * (1 - xc), self.n_nodes) \
                + np.bincount(b, 2 * k * xc, self.n_nodes)
            ok = self.mass > 0
            self.omega2_seen = max(self.omega2_seen, float(np.max(row[ok] / self.mass[ok])))
        return f

    @staticmethod
    def _rel(x, off, i, a, b, xi):
        """Position of the node relative to the segment point at xi, (k, 2) m."""
        return x[i] - ((1 - xi)[:, None] * (x[a] + off) + xi[:, None] * (x[b] + off))


# =========================================================================== explicit-model contributor


@runtime_checkable
class ContactModel(Protocol):
    """What the contact contributor reads of the explicit model (rvehom.explicit.ExplicitRVE)."""

    V: object                  # P1 vector space (dolfinx): dofmap.index_map numbers the nodes
    mesh: object               # its mesh (mesh.comm: the run's communicator)
    path: object               # loading.StrainPath: strain(t) and strain_rate (Voigt)
    t: float                   # time, s
    dt: float                  # time step, s

    def full_displacement(self) -> np.ndarray:
        """Total displacement at the local nodes (owned + ghost), (n, 2) m."""

    def full_velocity(self) -> np.ndarray:
        """Total velocity at the local nodes (owned + ghost), (n, 2) m/s."""

    def nodal_mass(self) -> np.ndarray:
        """Lumped mass at the local nodes (owned + ghost), (n,) kg/m."""


@dataclass(frozen=True)
class CrackState:
    """The cracked mesh as the contact sees it; the hook hands a new one over at each insertion."""

    split: Split               # duplication of the original mesh: cells, coords, classes, parent, pairs
    topo: Topology             # the original (uncracked) topology: its node classes are the points
    E_cell: np.ndarray         # (nc,) Young's modulus per original cell, Pa
    h_cell: np.ndarray         # (nc,) cell size sqrt(2 area) per original cell, m
    lengths: tuple | None      # periodic lengths (a, b), m; None: not periodic
    node_ids: np.ndarray       # crack node id of each local node (owned + ghost) of the model's V
                               # on the new mesh (the V the model builds at the rebuild)

    @property
    def n_opened(self) -> int:
        """Number of opened facets (a periodic pair counts once)."""
        return int(len(self.split.opened))


def penalty_energy_gain(contact_work: float, report: dict) -> float:
    """Energy the penalty schemes created, J/m: the integrator's contact work - stored - dissipated."""
    return float(contact_work) - float(report["contact_stored"]) - float(report["contact_dissipated"])


class CrackContact:
    """The explicit model's force contributor (`rvehom.explicit.ForceContributor`: nodes,
    force_at, omega2_bound, needs_dt_update): penalty contact on the opened facets of a crack.

    It knows the crack only through the `CrackState` the hook hands it (`set_state`) at each
    insertion event. The pairs are few, so one rank (rank 0, the worker) computes all of
    them: it asks the explicit model for nodal access to the pair nodes (`nodes(model)`:
    their global node indices; the model ghosts their reduced dofs on that rank), receives
    the total u and v at just those nodes every step (`force_at`) and returns the forces
    there; the model adds them through its usual reverse ghost scatter. No per-step
    communication and no whole-mesh field is built. Every rank keeps the same PenaltyContact
    (for the dt bound); the accounts (stored, dissipated) live on the worker and
    `energy(model)` broadcasts them. The work of the contact forces is the model's ledger
    (`energies["contact"]`). The maps are rebuilt lazily when the model's function space
    changes (after a Remesh).
    """

    def __init__(self, params: ContactParams | None = None):
        self.params = params or ContactParams()
        self.state: CrackState | None = None
        self._V = None
        self.pc: PenaltyContact | None = None
        self.search: SearchContact | None = None     # only with params.search (off: no cost)
        self._facets = np.zeros(0, np.int64)
        self._omega2_reported = 0.0
        self._worker = False

    def set_state(self, state: CrackState) -> None:
        """The crack after an insertion event; the pairs follow at the model's rebuild."""
        self.state = state

    @property
    def n_opened(self) -> int:
        """Opened facets of the current crack state."""
        return 0 if self.state is None else self.state.n_opened

    # ------------------------------------------------------------------ maps
    def _refresh(self, model: ContactModel):
        """(Re)build the pair-node maps and the PenaltyContact for the model's current V."""
        if self._V is model.V:
            return
        st = self.state
        comm = model.mesh.comm
        if st is None or len(st.split.pairs) == 0:
            self._V, self.pc, self.search = model.V, None, None
            self._nodes = np.zeros(0, np.int64)
            self._gv = np.zeros(0, np.int64)
            return
        split = st.split
        imap = model.V.dofmap.index_map
        n_owned = imap.size_local
        ids = np.asarray(st.node_ids, dtype=np.int64)  # crack node id of each local V node
        if len(ids) != n_owned + imap.num_ghosts:
            raise RuntimeError(f"CrackState.node_ids has {len(ids)} entries, the model's V "
                               f"{n_owned + imap.num_ghosts} local nodes: not the V of the new mesh")
        pairs = split.pairs
        nodes = np.unique(np.concatenate([pairs.a1, pairs.b1, pairs.a2, pairs.b2]))
        self._nodes = nodes
        pos = np.full(len(split.coords), -1, dtype=np.int64)
        pos[nodes] = np.arange(len(nodes))
        own = pos[ids[:n_owned]] >= 0
        self._loc = np.flatnonzero(own)               # local owned rows holding pair nodes
        self._cmp = pos[ids[:n_owned][own]]           # their compact index
        mass_loc = np.asarray(model.nodal_mass())[:n_owned]
        mass = np.zeros(len(nodes))
        mass[self._cmp] = mass_loc[own]
        mass = comm.allreduce(mass) if comm.size > 1 else mass
        gv = np.zeros(len(nodes), np.int64)           # global V node index of each compact node
        gv[self._cmp] = imap.local_range[0] + self._loc
        self._gv = comm.allreduce(gv) if comm.size > 1 else gv
        self._worker = comm.rank == 0
        cp = FacePairs(pos[pairs.a1], pos[pairs.b1], pos[pairs.a2], pos[pairs.b2], pairs.c1, pairs.c2,
                       pairs.shift, pairs.length, pairs.normal, pairs.facet)
        new = PenaltyContact(cp, split.coords[nodes], mass, st.E_cell, st.h_cell, self.params)
        u, _ = self._gather(model, model.full_displacement(), model.full_velocity())
        transfer_contact(self.pc, new, self._facets, pairs.facet, u, self._H(model))
        if self.params.search:
            self.search = self._new_search(st, nodes, cp, mass, self.search)
        self.pc, self._facets, self._V = new, pairs.facet.copy(), model.V

    def _new_search(self, st: CrackState, nodes, cp, mass, old):
        """SearchContact on the crack faces (compact numbering); accounts carried from old.

        Candidate springs are not carried over an insertion (the node numbering changes);
        their stored energy moves to the dissipated account, so the balance is kept."""
        split = st.split
        segs = segments_from_pairs(cp, st.E_cell, st.h_cell)
        ring = ring_classes(split.cells, split.node_class)
        origin = st.topo.node_class[split.parent[nodes]]
        sc = SearchContact(segs, split.coords[nodes], mass, split.node_class[nodes], ring, st.lengths,
                           self.params, origin=origin)
        if old is not None:
            sc.dissipated = old.dissipated + old.stored
            sc.max_penetration, sc.n_searches = old.max_penetration, old.n_searches
            sc.omega2_seen = 0.0
        return sc

    def _gather(self, model: ContactModel, u, v):
        """Displacement and velocity (k, 2) of the pair nodes, on every rank."""
        buf = np.zeros((len(self._nodes), 4))
        buf[self._cmp, :2] = np.asarray(u)[self._loc]
        buf[self._cmp, 2:] = np.asarray(v)[self._loc]
        comm = model.mesh.comm
        if comm.size > 1:
            buf = comm.allreduce(buf)
        return buf[:, :2], buf[:, 2:]

    @staticmethod
    def _H(model: ContactModel):
        """Macro displacement gradient E(t) (2x2 symmetric strain), u = E (x - x0) + u~."""
        e = np.asarray(model.path.strain(model.t), float)
        return np.array([[e[0], 0.5 * e[2]], [0.5 * e[2], e[1]]])

    @staticmethod
    def _Hdot(model: ContactModel):
        """Its rate, 1/s."""
        e = np.asarray(model.path.strain_rate, float)
        return np.array([[e[0], 0.5 * e[2]], [0.5 * e[2], e[1]]])

    def _bcast(self, model: ContactModel, x):
        """x from the worker rank (rank 0) on every rank."""
        comm = model.mesh.comm
        return comm.bcast(x, root=0) if comm.size > 1 else x

    # ------------------------------------------------------------------ force contributor
    def nodes(self, model: ContactModel) -> np.ndarray:
        """Global node indices (model.V) whose total u, v this rank needs: all pair nodes on
        the worker, none elsewhere (collective: called by the model after each rebuild)."""
        self._refresh(model)
        if self.pc is None or not self._worker:
            return np.zeros(0, np.int64)
        return self._gv

    def force_at(self, model: ContactModel, u, v) -> np.ndarray:
        """Contact forces (k, 2), N/m, on the nodes of `nodes(model)` for their total u, v (k, 2)."""
        if self.pc is None or not self._worker:
            return np.zeros((0, 2))
        H, Hd = self._H(model), self._Hdot(model)
        fc = self.pc.forces(u, v, model.dt, H, Hd)
        if self.search is not None:
            fc += self.search.forces(u, v, model.dt, H, Hd)
        return fc

    def compiled_pairs(self, model: ContactModel):
        """The compiled form of force_at (rvehom.fused.pair_forces, run by the model's compiled
        step): (True, the PenaltyContact this rank computes, or None when it computes none), or
        (False, None) when force_at must run (the buffer-zone search has no compiled form)."""
        if self.params.search:
            return False, None
        return True, (self.pc if self._worker else None)

    def omega2_bound(self, model: ContactModel) -> float:
        """Upper bound of the largest eigenvalue of M^-1 K_contact, 1/s^2."""
        self._refresh(model)
        if self.pc is None:
            return 0.0
        w2 = self.pc.omega2_bound(self.pc.mass)
        if self.search is not None:
            ws = float(self._bcast(model, self.search.omega2_bound()))   # omega2_seen: worker's
            self._omega2_reported = ws
            w2 += ws
        return w2 / self.pc.damping_dt_factor() ** 2

    def linear_stiffness(self, model: ContactModel):
        """(key, fn) for the model's dt_crit power iteration: fn(x) = K_c x (N/m, internal-force
        sign) at the nodes of `nodes(model)` for a displacement x (k, 2) there, K_c the pair
        springs closed, isotropic max(k_n, k_t) and divided by the damping reduction squared (the
        same stiffness the Gershgorin bound `omega2_bound` takes); key: the PenaltyContact (the
        same object: the same K_c). None (the bound is added instead) without pairs or with the
        buffer-zone search (its contacts change every step)."""
        self._refresh(model)
        if self.pc is None or self.search is not None or self.params.search:
            return None
        pc = self.pc
        k = (np.maximum(pc.kn, pc.kt) / pc.damping_dt_factor() ** 2)[:, None]

        def fn(x):
            x = np.asarray(x, float).reshape(-1, 2)
            F = k * (x[pc.j] - x[pc.i])
            f = np.zeros_like(x)
            np.add.at(f, pc.j, F)
            np.add.at(f, pc.i, -F)
            return f
        return pc, fn

    def needs_dt_update(self, model: ContactModel) -> bool:
        """True when the search saw a stiffer contact row than the bound given to the model
        (collective when the search is on: the worker's answer)."""
        if self.search is None:
            return False
        need = self.search.omega2_seen > self._omega2_reported * (1 + 1e-12) and self._omega2_reported > 0
        return bool(self._bcast(model, need))

    # ------------------------------------------------------------------ report
    def energy(self, model: ContactModel) -> dict:
        """Contact accounts for the result files, J/m (the worker's, on every rank: collective):
        stored, dissipated, closed pairs, largest penetration (m). No work: see penalty_energy_gain."""
        return self._bcast(model, self._report())

    def _report(self) -> dict:
        """This rank's contact accounts (valid on the worker)."""
        pc, sc = self.pc, self.search
        out = {"opened_facets": self.n_opened, "contact_stored": 0.0, "contact_dissipated": 0.0,
               "contact_closed_pairs": 0, "contact_max_penetration": 0.0}
        for acc in (pc, sc):
            if acc is not None:
                out["contact_stored"] += acc.stored
                out["contact_dissipated"] += acc.dissipated
                out["contact_closed_pairs"] += acc.n_closed
                out["contact_max_penetration"] = max(out["contact_max_penetration"], acc.max_penetration)
        if sc is not None:
            out["contact_search_closed"] = sc.n_closed
            out["contact_searches"] = sc.n_searches
        return out
