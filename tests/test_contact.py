"""Penalty contact on crack faces: no traction in tension, closure, energy, time step (numpy).

A tiny P1 plane-strain central-difference integrator (numpy/scipy) drives two blocks
separated by a duplicated crack, so these tests do not depend on rvehom.explicit.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from rvehom.crack.contact import (ContactParams, PenaltyContact, SearchContact, Segments, ring_classes,
                                  segments_from_pairs, transfer_contact)
from rvehom.crack.topology import build_topology, cell_areas, duplicate_nodes, lumped_mass

from helpers import MAT, L, cell_fields, cracked_block, facets_on_line, grid


def stiffness(cells, coords, C):
    """Assembled P1 plane-strain stiffness (2 nn x 2 nn), interleaved dofs, N/m per m."""
    p = coords[cells]
    x, y = p[..., 0], p[..., 1]
    A2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    b = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], 1) / A2[:, None]
    c = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], 1) / A2[:, None]
    B = np.zeros((len(cells), 3, 6))
    B[:, 0, 0::2], B[:, 1, 1::2] = b, c
    B[:, 2, 0::2], B[:, 2, 1::2] = c, b
    Ke = np.einsum("cki,kl,clj->cij", B, C, B) * (0.5 * np.abs(A2))[:, None, None]
    dofs = np.stack([2 * cells, 2 * cells + 1], axis=2).reshape(-1, 6)
    rows = np.repeat(dofs, 6, axis=1).ravel()
    cols = np.tile(dofs, (1, 6)).ravel()
    n = 2 * len(coords)
    return sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(n, n))


def run(s, v0_upper, steps, params=ContactParams(), dt_factor=0.9, reverse_at=None):
    """Central-difference run of the cracked block, upper block moving at v0_upper (m/s)."""
    K = stiffness(s.cells, s.coords, MAT.C_plane_strain())
    m, E, h = cell_fields(s.cells, s.coords)
    con = PenaltyContact(s.pairs, s.coords, m, E, h, params)
    # stable step: power iteration on M^-1 K, plus the contact bound
    w2 = 1.02 * omega2_max(K, m)
    dt0 = dt_factor * 2 / np.sqrt(w2)
    dt = dt_factor * 2 / np.sqrt(w2 + con.omega2_bound(m)) * con.damping_dt_factor()
    upper = np.zeros(len(s.coords), bool)
    upper[np.unique(s.cells[s.coords[s.cells][:, :, 1].mean(axis=1) > L / 2])] = True
    u = np.zeros((len(s.coords), 2))
    v = np.zeros_like(u)
    v[upper, 1] = v0_upper
    v[~upper, 1] = -v0_upper
    mm = m[:, None]
    hist = []
    E0 = None
    for k in range(steps):
        if reverse_at is not None and k == reverse_at:
            v = -v                      # load reversal: the blocks now move towards each other
            E0 = None
        fc = con.forces(u, v, dt)
        fint = (K @ u.ravel()).reshape(-1, 2)
        v_new = v + dt * (fc - fint) / mm
        kin = 0.5 * float(np.sum(mm * v * v_new))     # leapfrog-consistent kinetic energy at t_n
        ela = 0.5 * float(u.ravel() @ (K @ u.ravel()))
        tot = kin + ela + con.energy
        E0 = tot if E0 is None else E0
        hist.append((kin, ela, con.stored, con.dissipated, tot, con.n_closed, np.abs(fc).max()))
        v = v_new
        u = u + dt * v
    return dict(hist=np.array(hist), con=con, dt=dt, dt0=dt0, u=u, upper=upper, h=h.mean())


def test_no_traction_in_tension():
    topo, s = cracked_block()
    r = run(s, +0.5, 400)
    H = r["hist"]
    assert H[:, 5].max() == 0 and H[:, 6].max() == 0.0          # never closed, zero force
    # the two blocks fly apart rigidly: kinetic energy constant, no elastic energy
    assert np.allclose(H[:, 0], H[0, 0], rtol=1e-12)
    assert np.abs(H[:, 1]).max() <= 1e-9 * H[0, 0]          # round-off of K u for a translation
    gn = r["con"].gaps(r["u"])[0]
    assert (gn[r["con"].live] > 0).all()


def test_faces_close_after_reversal_without_interpenetration():
    topo, s = cracked_block()
    r = run(s, +0.5, 1600, reverse_at=200)
    con = r["con"]
    H = r["hist"]
    assert H[:, 5].max() > 0                                       # contact happened
    assert con.max_penetration < 1e-3 * r["h"]
    # energy: kinetic + elastic + contact (stored + dissipated) conserved within 3 %
    tot = H[200:, 4]
    assert np.abs(tot - tot[0]).max() < 0.03 * tot[0]
    # the contact impulse reversed the blocks: they end up separating again
    gn = con.gaps(r["u"])[0]
    assert gn[con.live].mean() > 0


@pytest.mark.parametrize("factor", [1.0, 4.0, 16.0])
def test_penetration_scales_with_penalty(factor):
    # compress statically: a uniform closing traction sigma gives <-g_n> = sigma h / (factor E)
    topo, s = cracked_block(4)
    m, E, h = cell_fields(s.cells, s.coords)
    con = PenaltyContact(s.pairs, s.coords, m, E, h, ContactParams(penalty_factor=factor, damping=0.0))
    u = np.zeros((len(s.coords), 2))
    pen = 1e-7
    u[con.j, 1] = -pen                                             # side 2 (below) pushed up into side 1? sign by normal
    gn = con.gaps(u)[0]
    f = con.forces(u, np.zeros_like(u), 1e-9)
    closed = gn < 0
    assert closed.any()
    # force per unit facet length = p * penetration, summed over the crack = p * pen * L
    total = np.abs(f[np.unique(con.j[closed])].sum(axis=0)[1])
    assert np.isclose(total, factor * MAT.E / h.mean() * pen * L, rtol=1e-10)
    assert np.isclose(con.stored, 0.5 * factor * MAT.E / h.mean() * pen ** 2 * L, rtol=1e-10)


def test_coulomb_friction_stick_and_slip():
    topo, s = cracked_block(4)
    m, E, h = cell_fields(s.cells, s.coords)
    P = ContactParams(damping=0.0, friction=0.3, tangential_ratio=0.5)
    con = PenaltyContact(s.pairs, s.coords, m, E, h, P)
    live = con.live
    u = np.zeros((len(s.coords), 2))
    n0 = con.gaps(u)[2][0]
    u[con.j] += -1e-7 * n0                       # closed by 1e-7 m
    con.forces(u, 0 * u, 1e-9)
    # small tangential motion: stick (|f_t| = k_t s < mu f_n)
    u2 = u.copy()
    u2[con.j, 0] += 1e-9
    con.forces(u2, 0 * u2, 1e-9)
    assert np.allclose(np.abs(con.st[live]), 1e-9, rtol=1e-9) and con.dissipated == 0.0
    # large tangential motion: slip, the spring is capped at mu f_n / k_t and energy is dissipated
    u3 = u.copy()
    u3[con.j, 0] += 1e-6
    con.forces(u3, 0 * u3, 1e-9)
    cap = P.friction * 1e-7 / P.tangential_ratio
    assert np.allclose(np.abs(con.st[live]), cap, rtol=1e-6)
    assert con.dissipated > 0
    # reopening: no force at all, springs released
    u4 = np.zeros_like(u)
    u4[con.j] += 1e-7 * n0
    f = con.forces(u4, 0 * u4, 1e-9)
    assert np.abs(f).max() == 0.0 and np.all(con.st == 0)


def test_contact_raises_the_stable_frequency_and_dt_is_recomputed():
    topo, s = cracked_block()
    r1 = run(s, 0.0, 1, ContactParams(penalty_factor=1.0))
    r4 = run(s, 0.0, 1, ContactParams(penalty_factor=16.0))
    assert r4["dt"] < r1["dt"] < r1["dt0"]


def test_transfer_keeps_springs_and_energy():
    topo, s = cracked_block(6)
    m, E, h = cell_fields(s.cells, s.coords)
    con = PenaltyContact(s.pairs, s.coords, m, E, h)
    u = np.zeros((len(s.coords), 2))
    u[con.j] += -1e-7 * con.gaps(u)[2]
    con.forces(u, 0 * u, 1e-9)
    u[con.j, 0] += 1e-9
    con.forces(u, 0 * u, 1e-9)
    # a second crack elsewhere: re-split from the original, pairs rebuilt on the new numbering
    more = np.r_[s.opened, facets_on_line(topo, 0, L / 2, L / 2 + 1e-9, L)]
    s2 = duplicate_nodes(topo, more)
    prev = np.empty(len(s2.coords), dtype=np.int64)
    prev[s2.cells.ravel()] = s.cells.ravel()
    u2 = u[prev]
    m2 = cell_fields(s2.cells, s2.coords)[0]
    con2 = PenaltyContact(s2.pairs, s2.coords, m2, E, h)
    transfer_contact(con, con2, s.pairs.facet, s2.pairs.facet, u2)
    assert con2.dissipated == con.dissipated and con2.stored == con.stored
    keep = np.isin(con2.pair_keys(s2.pairs.facet), con.pair_keys(s.pairs.facet))
    assert np.allclose(np.sort(con2.st[keep]), np.sort(con.st))
    f1 = con.forces(u, 0 * u, 1e-9)
    f2 = con2.forces(u2, 0 * u2, 1e-9)
    assert np.allclose(np.bincount(prev, f2[:, 1], len(s.coords)), f1[:, 1], rtol=1e-12, atol=1e-12 * np.abs(f1).max())


def test_compiled_pair_forces_equal_numpy():
    """fused.pair_forces (kernel="compiled") against the numpy PenaltyContact.forces on the same
    inputs: closing, sliding (friction stick and slip), damping, reopening, with a macro gradient
    and its rate; forces, springs and energy accounts to 1e-12."""
    from rvehom import fused
    if not fused.available():
        pytest.skip("compiled kernel unavailable here")
    topo, s = cracked_block(6)
    m, E, h = cell_fields(s.cells, s.coords)
    a = PenaltyContact(s.pairs, s.coords, m, E, h, ContactParams(damping=0.3))
    b = PenaltyContact(s.pairs, s.coords, m, E, h, ContactParams(damping=0.3))
    rng = np.random.default_rng(3)
    n = len(s.coords)
    top = np.zeros(n, bool)
    top[a.j] = True
    u = np.zeros((n, 2))
    nrm = a.gaps(u)[2]
    seen_closed = seen_slip = 0
    H, Hd = np.array([[1e-5, 3e-6], [3e-6, -2e-5]]), np.array([[10.0, 3.0], [3.0, -20.0]])
    for k in range(100):                         # ends closed (stored > 0)
        phase = np.sin(k / 12.0)
        u[:] = rng.normal(0.0, 2e-10, (n, 2))
        u[a.j] += -phase * 2e-7 * nrm + np.array([1e-8 * np.cos(k / 7.0), 0.0])
        v = rng.normal(0.0, 0.1, (n, 2))
        fa = a.forces(u, v, 1e-9, H * phase, Hd)
        fb = b.forces(u, v, 1e-9, H * phase, Hd, kernel="compiled")
        assert np.allclose(fb, fa, rtol=0, atol=1e-12 * max(np.abs(fa).max(), 1e-300)), k
        seen_closed += a.n_closed > 0
        seen_slip += bool(np.any(np.abs(a.kt * a.st) >= a.params.friction * 0.999 * np.abs(a.F).max()))
        assert a.n_closed == b.n_closed and a._idle == b._idle
    assert 20 < seen_closed < 90 and seen_slip
    for name in ("stored", "dissipated", "max_penetration"):
        x, y = getattr(a, name), getattr(b, name)
        assert abs(x - y) <= 1e-12 * abs(x) and x > 0, (name, x, y)
    for name in ("st", "F", "Fd", "d_prev", "d_prev2", "gt_prev", "gn_last"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.allclose(y, x, rtol=0, atol=1e-12 * max(np.abs(x).max(), 1e-300)), name


# --------------------------------------------------------------------------- buffer-zone search


def two_blocks(n_low=8, n_up=7, gap=1e-5):
    """Two separate blocks, lower [0,L]x[0,L/2] and upper [0,L]x[L/2+gap, L+gap], mismatched meshes;
    the facing sides are the crack faces (no partner pairs: every contact is non-partner)."""
    c1, x1 = grid(n_low, L)
    x1 = x1.copy()
    x1[:, 1] *= 0.5
    c2, x2 = grid(n_up, L)
    x2 = x2.copy()
    x2[:, 1] = 0.5 * x2[:, 1] + L / 2 + gap
    cells = np.r_[c1, c2 + len(x1)]
    coords = np.r_[x1, x2]
    topo = build_topology(cells, coords)
    bnd = np.flatnonzero(topo.facet_cells[:, 1] < 0)
    X = coords[topo.facets[bnd]]
    low = bnd[np.isclose(X[:, :, 1], L / 2).all(axis=1)]
    up = bnd[np.isclose(X[:, :, 1], L / 2 + gap).all(axis=1)]
    f = np.r_[low, up]
    nrm = np.r_[np.tile([0.0, 1.0], (len(low), 1)), np.tile([0.0, -1.0], (len(up), 1))]
    cell = topo.facet_cells[f, 0]
    h = np.sqrt(2 * cell_areas(cells, coords))
    segs = Segments(topo.facets[f, 0], topo.facets[f, 1], nrm, np.full(len(f), MAT.E), h[cell],
                    np.arange(len(f)))
    upper = np.zeros(len(coords), bool)
    upper[len(x1):] = True
    return cells, coords, segs, upper


def omega2_max(K, m, iterations=200):
    """Largest eigenvalue of M^-1 K (1/s^2) by power iteration, lumped nodal masses m."""
    Mi = 1.0 / np.repeat(m, 2)
    x = np.random.default_rng(0).random(K.shape[0])
    lam = 0.0
    for _ in range(iterations):
        x = Mi * (K @ x)
        lam = np.linalg.norm(x)
        x /= lam
    return lam


def integrate(cells, coords, v_init, steps, contact=None, dt_factor=0.9, u_init=None, probe=None):
    """Central difference of a free P1 body (numpy), optional contact; energies per step
    (kinetic, elastic, contact stored + dissipated, their sum, the work of the contact forces:
    this integrator's ledger, the energy they take from the nodes on the centred increment).
    probe(u) is called after every step."""
    K = stiffness(cells, coords, MAT.C_plane_strain())
    m = lumped_mass(cells, coords, np.full(len(cells), MAT.rho))
    w2 = 1.02 * omega2_max(K, m) + (contact.omega2_bound(m) if contact is not None else 0.0)
    damp = contact.params.damping if contact is not None else 0.0
    dt = dt_factor * 2 / np.sqrt(w2) * (np.sqrt(1 + damp ** 2) - damp)
    u = np.zeros((len(coords), 2)) if u_init is None else np.array(u_init, float)
    v = np.array(v_init, float)
    mm = m[:, None]
    hist = []
    work = 0.0
    for _ in range(steps):
        fc = contact.forces(u, v, dt) if contact is not None else 0.0 * u
        fint = (K @ u.ravel()).reshape(-1, 2)
        v_new = v + dt * (fc - fint) / mm
        kin = 0.5 * float(np.sum(mm * v * v_new))
        ela = 0.5 * float(u.ravel() @ (K @ u.ravel()))
        ce = contact.energy if contact is not None else 0.0
        hist.append((kin, ela, ce, kin + ela + ce, work))
        work -= 0.5 * dt * float(np.sum(fc * (v + v_new)))       # f_n on (u_{n+1} - u_{n-1}) / 2
        v = v_new
        u = u + dt * v
        if probe is not None:
            probe(u)
    return u, np.array(hist), dt, m


def overlap(u, coords, upper, gap):
    """Largest interpenetration of the upper block's bottom into the lower block's top, m."""
    X = coords + u
    bot_up = upper & np.isclose(coords[:, 1], L / 2 + gap)
    top_lo = ~upper & np.isclose(coords[:, 1], L / 2)
    # the lower top surface as a piecewise linear function of x
    o = np.argsort(X[top_lo, 0])
    y_lo = np.interp(X[bot_up, 0], X[top_lo, 0][o], X[top_lo, 1][o])
    return float(np.max(y_lo - X[bot_up, 1], initial=0.0))


def test_search_stops_non_partner_interpenetration():
    gap = 1e-5
    cells, coords, segs, upper = two_blocks(gap=gap)
    v0 = np.zeros((len(coords), 2))
    v0[upper] = [2.0, -5.0]                  # sliding approach: friction and normal contact
    v0[~upper] = [0.0, 5.0]
    m = lumped_mass(cells, coords, np.full(len(cells), MAT.rho))
    h = float(segs.h.mean())
    P = ContactParams(search=True)
    sc = SearchContact(segs, coords, m, np.arange(len(coords)), ring_classes(cells, np.arange(len(coords))),
                       None, P)
    steps = 400
    u, H, dt, _ = integrate(cells, coords, v0, steps, sc)
    # without contact they pass through each other: the test scene is meaningful
    u0, _, _, _ = integrate(cells, coords, v0, steps)
    assert overlap(u0, coords, upper, gap) > 100 * 1e-3 * h
    assert sc.max_penetration > 0                                     # they met
    assert sc.max_penetration < 1e-3 * h                              # stated tolerance
    assert overlap(u, coords, upper, gap) < 1e-3 * h
    # the blocks bounced: the upper one moves up again, the gap is open at the end
    assert u[upper, 1].mean() > u[~upper, 1].mean()
    assert sc.n_searches < steps / 2                                   # list reused between searches
    # energy: kinetic + elastic + contact (stored + dissipated) within 3 %, penalty gain small
    tot = H[:, 3]
    assert np.abs(tot - tot[0]).max() < 0.03 * tot[0]
    # penalty gain = the integrator's contact work - stored - dissipated (H: work before step n)
    gain = H[-1, 4] - H[-1, 2]
    assert abs(gain) < 0.01 * tot[0]
    assert sc.dissipated > 0                                           # friction/damping acted
    # the a-priori dt bound covers every active Gershgorin row seen
    assert sc.omega2_seen <= sc.omega2_bound(m)


def test_search_ignores_own_piece_and_partner_faces():
    # a crack across a block: the partner faces are excluded, the search finds nothing to push
    topo, s = cracked_block(8)
    m, E, h = cell_fields(s.cells, s.coords)
    segs = segments_from_pairs(s.pairs, E, h)
    assert len(segs) == 2 * len(s.pairs)
    sc = SearchContact(segs, s.coords, m, s.node_class, ring_classes(s.cells, s.node_class), None,
                       ContactParams(search=True))
    u = np.zeros((len(s.coords), 2))
    below = np.unique(s.cells[s.coords[s.cells][:, :, 1].mean(axis=1) < L / 2])
    u[below, 1] = 1e-7                                   # the lower piece pushed into the upper one
    f = sc.forces(u, 0 * u, 1e-9)
    assert sc.n_searches == 1 and len(sc.ci) == 0        # only partner/own-ring candidates: none kept
    assert np.abs(f).max() == 0.0


def test_search_across_the_periodic_boundary_after_large_sliding():
    # periodic cell cut into two strips (cracks at y = L/2 and along y = 0 ~ L); the upper
    # strip has slid 1.5 facets along x, so its faces meet NON-partner faces of the lower
    # strip; the strips then close across the periodic boundary (y = L meets y = 0 + L)
    n = 8
    cells, coords = grid(n, L)
    topo = build_topology(cells, coords, (0, 0), (L, L))
    s = duplicate_nodes(topo, np.r_[facets_on_line(topo, 1, L / 2), facets_on_line(topo, 1, 0.0)])
    m, E, h = cell_fields(s.cells, s.coords)
    segs = segments_from_pairs(s.pairs, E, h)
    # undamped, frictionless: sustained full-face contact at 10 m/s with damping or friction loses energy
    # numerically (partner contact alike, see docs/fracture.md); dt factor 0.5
    sc = SearchContact(segs, s.coords, m, s.node_class, ring_classes(s.cells, s.node_class), (L, L),
                       ContactParams(search=True, damping=0.0, friction=0.0), origin=topo.node_class[s.parent])
    up_cells = s.coords[s.cells][:, :, 1].mean(axis=1) > L / 2
    upper = np.zeros(len(s.coords), bool)
    upper[np.unique(s.cells[up_cells])] = True
    u = np.zeros((len(s.coords), 2))
    u[upper, 0] = 1.5 * L / n
    v = np.zeros_like(u)
    v[:, 1] = np.where(upper, 5.0, -5.0)         # closing across y = L ~ 0, opening at y = L/2
    top = upper & np.isclose(s.coords[:, 1], L)
    bot = ~upper & np.isclose(s.coords[:, 1], 0.0)
    gmin = [np.inf]

    def probe(u):
        # opening across the periodic boundary: the image (y + L) of the lower strip's bottom
        # above the upper strip's top, at the same x after sliding
        y_lo = np.interp(s.coords[top, 0] + u[top, 0], s.coords[bot, 0] + u[bot, 0],
                         s.coords[bot, 1] + u[bot, 1] + L, period=L)
        gmin[0] = min(gmin[0], float(np.min(y_lo - s.coords[top, 1] - u[top, 1])))

    u, H, dt, _ = integrate(s.cells, s.coords, v, 500, sc, u_init=u, probe=probe, dt_factor=0.5)
    gmin = gmin[0]
    tot = H[:, 3]
    hm = float(h.mean())
    assert sc.max_penetration > 0 and sc.n_closed >= 0
    assert -gmin < 1e-3 * hm                                      # no interpenetration across y = L
    assert gmin < 0                                               # ... but they did touch
    assert len(np.unique(sc.cl)) > 1                              # periodic images were used
    assert np.abs(tot - tot[0]).max() < 0.03 * tot[0]
