"""Penalty contact between the two faces of every opened facet (vectorised numpy, SI units).

Written by hand for rvehom: the contact pairs come from our own node duplication
(`rvehom.fracture`), which no library knows about. Per-pair arithmetic is vectorised over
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
  (mu f_n |slip|) + damping (work of the damping force), accumulated; `work` = work of
  the contact forces, counted as energy taken FROM the nodes, both on the leapfrog-centred
  increment (u_{n+1} - u_{n-1}) / 2 (so
  work - stored - dissipated measures the energy the discrete penalty scheme gains (NUMERICS: penalty contact can gain energy);
* stable step: the contact springs add at most max_i 2 sum_p k_p / m_i to omega^2
  (Gershgorin on M^-1 K_c), `omega2_bound`; the integrator adds it to its own omega_max^2
  and recomputes dt when contact pairs appear.

Penetration: under a closing traction sigma the penetration is sigma / p = sigma h /
(factor E), i.e. sigma / (factor E) of the cell size (Munjiza); at the ceramic's f_t
(250 MPa, E 304 GPa) and the default factor 2 that is 4e-4 h.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import check_range


@dataclass(frozen=True)
class ContactParams:
    """Penalty contact parameters (dimensionless unless stated)."""

    penalty_factor: float = 2.0     # p = factor * E / h
    tangential_ratio: float = 0.5   # k_t / k_n
    friction: float = 0.3           # Coulomb coefficient mu
    damping: float = 0.1            # contact damping, fraction of critical per pair
    search: bool = False            # buffer-zone search for non-partner faces: NOT implemented
    buffer: float = 0.5             # buffer-zone size for that search, in cell sizes h

    def __post_init__(self):
        check_range("contact penalty factor", self.penalty_factor, 0.0, 1e4, lo_open=True)
        check_range("contact tangential ratio", self.tangential_ratio, 0.0, 10.0)
        check_range("contact friction", self.friction, 0.0, 10.0)
        check_range("contact damping", self.damping, 0.0, 1.0)
        check_range("contact buffer", self.buffer, 0.0, 10.0, lo_open=True)


class PenaltyContact:
    """Penalty contact on node pairs of opened facets; state = tangential springs + energies."""

    def __init__(self, pairs, coords, mass, E_cell, h_cell, params: ContactParams | None = None):
        """pairs: fracture.FacePairs (node ids in the current numbering); coords (nn, 2) m;
        mass (nn,) lumped nodal mass, kg/m; E_cell, h_cell: per-cell modulus (Pa), size (m)."""
        self.params = params or ContactParams()
        P = self.params
        if P.search:
            from .errors import InputError
            raise InputError("contact search", True, "False",
                             "the buffer-zone search for non-partner faces is not implemented")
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
        self.work = 0.0
        self.n_closed = 0
        self.max_penetration = 0.0               # largest <-g_n> seen, m
        self.h = h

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
    def forces(self, u, v, dt, H=None, Hdot=None) -> np.ndarray:
        """Contact forces (nn, 2), N/m, on the nodes for displacement u and velocity v (nn, 2).

        Advances the tangential springs and the energy counters by one step dt (s): call
        once per time step, with the displacement at which the internal forces are taken.
        """
        u = np.asarray(u, float).reshape(-1, 2)
        v = np.asarray(v, float).reshape(-1, 2)
        f = np.zeros((self.n_nodes, 2))
        if len(self.i) == 0:
            return f
        gn, gt, n, t = self.gaps(u, H)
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
        # energies (J per m thickness), leapfrog-consistent: the force taken at t_n works on
        # the centred increment (d_{n+1} - d_{n-1}) / 2, accounted one step late
        d = u[self.j] - u[self.i]
        if self.d_prev is not None and self.d_prev2 is not None:
            dd = 0.5 * (d - self.d_prev2)
            self.work -= float(np.sum(self.F * dd))
            self.dissipated -= float(np.sum(self.Fd * dd))
        self.d_prev2, self.d_prev = self.d_prev, d
        self.F, self.Fd = F, Fd
        self.stored = float(np.sum(0.5 * self.kn * pen ** 2 + 0.5 * self.kt * self.st ** 2))
        self.dissipated += float(d_fric.sum() + d_open.sum())
        self.n_closed = int(closed.sum())
        if closed.any():
            self.max_penetration = max(self.max_penetration, float(pen.max()))
        return f

    @property
    def energy(self) -> float:
        """Contact energy, J/m: stored penalty energy + friction/damping dissipation."""
        return self.stored + self.dissipated

    @property
    def energy_gain(self) -> float:
        """Energy the penalty scheme created, J/m: work - stored - dissipated (0 if exact)."""
        return self.work - self.stored - self.dissipated

    def macro_stress(self, area: float) -> np.ndarray:
        """Contribution of the last contact forces across the periodic boundary to the
        average stress, Voigt [11, 22, 12] in Pa: (1/A) sum sym(F (x) s) over the pairs."""
        if len(self.i) == 0:
            return np.zeros(3)
        S = np.einsum("ka,kb->ab", self.F, self.shift) / area
        S = 0.5 * (S + S.T)
        return np.array([S[0, 0], S[1, 1], S[0, 1]])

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
    """Carry springs, last forces, relative displacements and energy counters to new pairs.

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
    new.dissipated, new.work, new.stored = old.dissipated, old.work, old.stored
    new.max_penetration = old.max_penetration
    ko, kn = old.pair_keys(old_facets), new.pair_keys(new_facets)
    pos = {int(k): p for p, k in enumerate(ko)}
    idx = np.array([pos.get(int(k), -1) for k in kn], dtype=np.int64)
    has = idx >= 0
    new.st[has] = old.st[idx[has]]
    new.F[has] = old.F[idx[has]]
    new.Fd[has] = old.Fd[idx[has]]
    # matched pairs keep their pending centred-increment account (d_n, d_{n-1}, F_n)
    for name in ("d_prev", "d_prev2", "gt_prev"):
        a_old, a_new = getattr(old, name), getattr(new, name)
        if a_old is not None and a_new is not None:
            a_new[has] = a_old[idx[has]]


# =========================================================================== explicit hook


class CrackContact:
    """`model.add_force` contributor: penalty contact on the opened facets of a FractureHook.

    The pairs are few: every rank computes all of them on the gathered displacements and
    velocities of the pair nodes (one small allreduce per step) and returns the forces on
    the nodes it owns, so each pair force is counted once. The local index maps are rebuilt
    lazily when the model's function space changes (after a Remesh).
    """

    def __init__(self, hook, params: ContactParams | None = None):
        self.hook = hook                  # rvehom.fracture.FractureHook (pairs, node ids, E, h)
        self.params = params or hook.params.contact
        self._V = None
        self.pc: PenaltyContact | None = None
        self._facets = np.zeros(0, np.int64)

    # ------------------------------------------------------------------ maps
    def _refresh(self, model):
        """(Re)build the pair-node maps and the PenaltyContact for the model's current V."""
        if self._V is model.V:
            return
        hook = self.hook
        split = hook.split
        comm = model.mesh.comm
        ids = hook.local_node_ids(model)             # global node id of each local V node
        n_owned = model.V.dofmap.index_map.size_local
        if split is None or len(split.pairs) == 0:
            self._V, self.pc = model.V, None
            self._nodes = np.zeros(0, np.int64)
            return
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
        from .fracture import FacePairs
        cp = FacePairs(pos[pairs.a1], pos[pairs.b1], pos[pairs.a2], pos[pairs.b2], pairs.c1, pairs.c2,
                       pairs.shift, pairs.length, pairs.normal, pairs.facet)
        new = PenaltyContact(cp, split.coords[nodes], mass, hook.E_cell, hook.h_cell, self.params)
        u, _ = self._gather(model, model.full_displacement(), model.full_velocity())
        transfer_contact(self.pc, new, self._facets, pairs.facet, u, self._H(model))
        self.pc, self._facets, self._V = new, pairs.facet.copy(), model.V

    def _gather(self, model, u, v):
        """Displacement and velocity (k, 2) of the pair nodes, on every rank."""
        buf = np.zeros((len(self._nodes), 4))
        buf[self._cmp, :2] = np.asarray(u)[self._loc]
        buf[self._cmp, 2:] = np.asarray(v)[self._loc]
        comm = model.mesh.comm
        if comm.size > 1:
            buf = comm.allreduce(buf)
        return buf[:, :2], buf[:, 2:]

    @staticmethod
    def _H(model):
        """Macro displacement gradient E(t) (2x2 symmetric strain), u = E (x - x0) + u~."""
        e = np.asarray(model.path.strain(model.t), float)
        return np.array([[e[0], 0.5 * e[2]], [0.5 * e[2], e[1]]])

    @staticmethod
    def _Hdot(model):
        """Its rate, 1/s."""
        e = np.asarray(model.path.strain_rate, float)
        return np.array([[e[0], 0.5 * e[2]], [0.5 * e[2], e[1]]])

    # ------------------------------------------------------------------ hook API
    def force(self, model, u, v):
        """Contact forces on the owned nodes of this rank (n_local_nodes, 2), N/m."""
        self._refresh(model)
        f = np.zeros_like(np.asarray(u, float))
        if self.pc is None:
            return f
        ug, vg = self._gather(model, u, v)
        fc = self.pc.forces(ug, vg, model.dt, self._H(model), self._Hdot(model))
        f[self._loc] = fc[self._cmp]
        return f

    def omega2_bound(self, model) -> float:
        """Upper bound of the largest eigenvalue of M^-1 K_contact, 1/s^2."""
        self._refresh(model)
        if self.pc is None:
            return 0.0
        return self.pc.omega2_bound(self.pc.mass) / self.pc.damping_dt_factor() ** 2

    def energy(self, model) -> dict:
        """Contact energies for the output rows, J/m."""
        pc = self.pc
        if pc is None:
            return {"opened_facets": self.hook.n_opened, "contact_stored": 0.0,
                    "contact_dissipated": 0.0, "contact_closed_pairs": 0, "contact_max_penetration": 0.0}
        return {"opened_facets": self.hook.n_opened, "contact_stored": pc.stored,
                "contact_dissipated": pc.dissipated, "contact_closed_pairs": pc.n_closed,
                "contact_max_penetration": pc.max_penetration}
