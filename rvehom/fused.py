"""Fused compiled explicit step: one pass per cell (strain, rotating-crack law, force, power). SI units.

The numpy path of the explicit step (rvehom.explicit) makes two scipy CSR mat-vecs and ~11
vectorised law passes, each a separate sweep through memory. Here one compiled loop over the
cells gathers the cell's 3 nodes, forms its strain from the assembled element gradients,
applies the law of rvehom.laws (elastic fast path, tensile growth and degradation, the
Mohr-Coulomb compressive part) and scatters the cell force, summing the power
area x sigma . dE/dt on the way; the central-difference update of a node follows right after
its last cell (one rank, FUSE_MOVE; measured slower, so off), or in a pass of its own. The law's
arithmetic is that of the numpy law, operation by operation: for the same strain and state a
cell's stress and history are bit-identical (tests/test_fused.py).

Two force assemblies (`assembly`):
* "scatter": the cells of this rank in their row order, forces added into the nodal vector,
  ghost contributions added by PETSc's reverse scatter (as the numpy path);
* "deterministic": every rank also computes the cells of other ranks that touch its owned
  reduced nodes (redundantly: their law state evolves identically wherever they are held) and
  visits all its cells in one partition-independent order (Morton key of the cell centroid,
  ties broken by coordinates; vertices by position), so every owned dof sums its contributions
  in the same order on any number of ranks; the lumped mass is summed the same way. Given the
  same dt (`round_dt`), u, strain, stress and force are then bit-identical for any rank count;
  only the forward scatter of u remains.

Compilation: numba `njit(cache=True)`, on first use, cached on disk (numba's locator:
`__pycache__` next to this file when writable, else numba's user-wide cache directory,
~/.cache/numba; NUMBA_CACHE_DIR overrides), so a second process loads the machine code.
`available()` compiles (or loads) the kernels on tiny inputs once per process; when numba is
missing or compilation fails, `select_kernel` returns "numpy" and prints one line saying why.
The kernels never allocate: they are compiled without numba's reference counting (NRT), whose
atomic increments on every call with array arguments made the per-cell law call ~6x slower.

Per-cell arrays (built by `cells_from_model` from an ExplicitRVE; the kernel sees plain arrays):
    nodes (3 n,) uint32  local node slot per vertex (reduced dofs 2 slot, 2 slot + 1)
    dofs  (3 n,) uint32  2 nodes: the x dof of each vertex (what the kernel reads; saves the doubling)
    grad  (4 n,)         dN/dx, dN/dy of vertices 1 and 2 (1/m; vertex 0 is minus their sum)
    area  (n,)           cell area (m^2)
    phase (n,) uint8     row of ptab (n_phase, 3) = M, lambda, mu (Pa)
    flags (n,) uint8     DAMAGED | CRUSHED | COMPRESSIVE | OWNED | LAST0..2 (node moves after this cell)
    lawp  (n, 17)        per-cell law parameters (LAW_PARAMS), read on growing/damaged cells only
    state                tuple of the 11 LawState arrays (STATE_FIELDS), the model's own in "scatter"
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .ordering import vertex_order

KERNELS = ("numpy", "compiled")
ASSEMBLIES = ("scatter", "deterministic")
BOUND_MARGIN = 1e-8          # the numpy law's fast-path margin (rvehom.laws.state.BOUND_MARGIN)
#: one rank: move each node right after its last cell (F_LAST*) instead of a nodal pass of its own.
#: Measured slower at every size (80k cells: 1.04-1.09 vs 0.95-0.98 ms CPU, the same bits), so off.
FUSE_MOVE = False

F_DAM, F_CRUSH, F_COMP, F_OWNED, F_LAST0, F_LAST1, F_LAST2, F_GREW = 1, 2, 4, 8, 16, 32, 64, 128
F_HIST = F_DAM | F_CRUSH      # a cell with damage history: always through the full law
(P_M, P_LAM, P_MU, P_MT, P_E0, P_EF, P_ES, P_FT, P_K, P_NU, P_KMC, P_EB, P_EC0, P_Q0, P_ECF, P_ECS,
 P_Q) = range(17)
#: lawp columns: (part of the CellLaw, field)
LAW_PARAMS = tuple(("tensile", k) for k in ("M", "lam", "mu", "Mt", "e0", "ef", "es", "f_t")) + tuple(
    ("compressive", k) for k in ("K", "nu_p", "k_mc", "Eb", "ec0", "q0", "ecf", "ecs", "Q"))
(S_KAPPA, S_OMEGA, S_ANGLE0, S_D2, S_KAPPAC, S_OMEGAC, S_DC, S_THR, S_THR_LO, S_THRC, S_THRC_LO) = range(11)
#: the LawState arrays the kernel reads and advances, in the order of the state tuple
STATE_FIELDS = ("kappa", "omega", "angle0", "d2", "kappa_c", "omega_c", "dc", "thr", "thr_lo", "thr_c", "thr_c_lo")

try:
    import numba
    _NUMBA_ERROR = None
except Exception as _e:  # noqa: BLE001 - any import failure means: no compiled kernel
    numba = None
    _NUMBA_ERROR = f"numba not importable ({type(_e).__name__}: {_e})"


def _jit(fn=None, inline: bool = False):
    """numba.njit(cache=True, numpy error model, no NRT) when numba imports, else fn unchanged
    (then never called in a step); inline: inlined at numba IR level."""
    if fn is None:
        return lambda f: _jit(f, inline)
    if numba is None:
        return fn
    return numba.njit(cache=True, error_model="numpy", nogil=True, _nrt=False,
                      inline="always" if inline else "never")(fn)


# ---------------------------------------------------------------------------------------
# the law, one cell at a time (same operations, same order as rvehom.laws)

@_jit
def _soften(law_exp, q0, e0, e, ef, es):
    """Softening curve q(e) (Pa): linear to zero at ef, or exponential with scale es."""
    if law_exp:
        return q0 * math.exp(-max(e - e0, 0.0) / es)
    return q0 * min(max((ef - e) / (ef - e0), 0.0), 1.0)


@_jit
def _damage_of(law_exp, kappa, e0, modulus, q0, ef, es):
    """Secant damage 1 - q(kappa)/(modulus kappa), 0 below e0, clipped to [0, 1]."""
    out = 0.0
    if kappa > e0:
        out = 1.0 - _soften(law_exp, q0, e0, kappa, ef, es) / (modulus * kappa)
    return min(max(out, 0.0), 1.0)


@_jit
def _split(t11, t22, t12, M, lam):
    """cos 2phi, sin 2phi, <s1>, <e2> of an effective stress (Pa), as laws.tensile.split."""
    d = 0.5 * (t11 - t22)
    r = math.sqrt(d * d + t12 * t12)
    if r > 1e-14 * (abs(t11) + abs(t22) + abs(t12)) + 1e-300:
        inv = 1.0 / r
        c2 = d * inv
    else:
        inv = 0.0
        c2 = 1.0
    s2 = t12 * inv
    s1 = 0.5 * (t11 + t22) + r
    s1p = max(s1, 0.0)
    smin = t11 + t22 - s1
    e2p = max((M * smin - lam * s1) / (M * M - lam * lam), 0.0)
    return c2, s2, s1p, e2p


@_jit
def _grow_tensile(c, s11, s22, s12, lawp, st, flags, law_exp, comp):
    """Advance kappa, omega, D2 (and D_c when comp) of cell c whose s1 exceeds its threshold."""
    M, lam, Mt = lawp[c, P_M], lawp[c, P_LAM], lawp[c, P_MT]
    c2, sn2, s1p, e2p = _split(s11, s22, s12, M, lam)
    e = s1p / M
    flags[c] |= F_GREW
    st[S_KAPPA][c] = e
    st[S_THR][c] = s1p
    st[S_THR_LO][c] = s1p * (1.0 - BOUND_MARGIN)
    old = st[S_OMEGA][c]
    new = max(old, _damage_of(law_exp, e, lawp[c, P_E0], M, lawp[c, P_FT], lawp[c, P_EF], lawp[c, P_ES]))
    st[S_D2][c] += 0.5 * Mt * (e2p * e2p) * (new - old)
    if comp:                  # tensile terms are scaled by (1 - d) in a partly crushed cell
        Y = s1p * s1p / (2.0 * M) + 0.5 * Mt * e2p * e2p
        st[S_DC][c] -= st[S_OMEGAC][c] * Y * (new - old)
    st[S_OMEGA][c] = new
    if old == 0.0:
        st[S_ANGLE0][c] = 0.5 * math.atan2(sn2, c2)
        flags[c] |= F_DAM


@_jit
def _grow_compressive(c, e11, e22, g, s11, s22, s12, lawp, st, flags, law_exp):
    """Advance kappa_c, omega_c, D_c of cell c when its Mohr-Coulomb measure exceeds the threshold."""
    mean = 0.5 * (s11 + s22)
    d = 0.5 * (s11 - s22)
    r = math.sqrt(d * d + s12 * s12)
    s33 = lawp[c, P_NU] * (s11 + s22)
    tau = lawp[c, P_KMC] * max(mean + r, s33) - min(mean - r, s33)
    if not tau > st[S_THRC][c]:
        return
    e = tau / lawp[c, P_EB]
    flags[c] |= F_GREW
    st[S_KAPPAC][c] = e
    st[S_THRC][c] = tau
    st[S_THRC_LO][c] = tau * (1.0 - BOUND_MARGIN)
    old = st[S_OMEGAC][c]
    new = max(old, _damage_of(law_exp, e, lawp[c, P_EC0], lawp[c, P_Q], lawp[c, P_Q0], lawp[c, P_ECF],
                              lawp[c, P_ECS]))
    dd = new - old
    if dd > 0.0:
        M, lam, Mt = lawp[c, P_M], lawp[c, P_LAM], lawp[c, P_MT]
        _, _, s1p, e2p = _split(s11, s22, s12, M, lam)
        Y = s1p * s1p / (2.0 * M) + 0.5 * Mt * e2p * e2p
        # numpy's einsum over 3 components sums (0 + 2) + 1: the same order here, bit for bit
        psi_t = 0.5 * ((s11 * e11 + s12 * g) + s22 * e22) - st[S_OMEGA][c] * Y
        tr = min(e11 + e22, 0.0)
        Yd = max(psi_t - 0.5 * lawp[c, P_K] * tr * tr, 0.0)
        st[S_DC][c] += Yd * dd
    st[S_OMEGAC][c] = new
    if old == 0.0 and new > 0.0:
        flags[c] |= F_CRUSH


@_jit(inline=True)
def _law_cell(c, e11, e22, g, M, lam, mu, lawp, st, flags, law_exp, comp, update):
    """Stress (Pa) of cell c at strain (e11, e22, gamma12); update advances its history;
    comp: the compressive law is on for this rank's law (its D_c terms apply)."""
    s11 = M * e11 + lam * e22
    s22 = lam * e11 + M * e22
    s12 = mu * g
    if update:
        if max(s11, s22) + abs(s12) >= st[S_THR_LO][c]:                # bound of s1: fast path
            r = (s11 - s22) * 0.5
            r = math.sqrt(r * r + s12 * s12)
            if (s11 + s22) * 0.5 + r > st[S_THR][c]:
                _grow_tensile(c, s11, s22, s12, lawp, st, flags, law_exp, comp)
        if flags[c] & F_COMP:
            a = abs(s12)
            s33 = (s11 + s22) * lawp[c, P_NU]
            hi = max(max(s11, s22) + a, s33) * lawp[c, P_KMC]
            lo = min(min(s11, s22) - a, s33)
            if hi - lo >= st[S_THRC_LO][c]:
                _grow_compressive(c, e11, e22, g, s11, s22, s12, lawp, st, flags, law_exp)
    fl = flags[c]
    if fl & F_DAM:
        Mc, lc, mc = lawp[c, P_M], lawp[c, P_LAM], lawp[c, P_MU]
        cc, sn, s1p, e2p = _split(s11, s22, s12, Mc, lc)
        om = st[S_OMEGA][c]
        a = om * s1p / Mc
        b = 0.5 * om * lawp[c, P_MT] * e2p
        t11 = s11 - (a * (lc + mc * (1.0 + cc)) + b * (1.0 - cc))
        t22 = s22 - (a * (lc + mc * (1.0 - cc)) + b * (1.0 + cc))
        s12 = s12 - (a * mc - b) * sn
        s11, s22 = t11, t22
    if fl & F_CRUSH:          # sigma = (1 - d) sigma_t + d K <tr eps>_- [1, 1, 0]
        d = st[S_OMEGAC][c]
        p = d * lawp[c, P_K] * min(e11 + e22, 0.0)
        keep = 1.0 - d
        s11 = keep * s11 + p
        s22 = keep * s22 + p
        s12 = s12 * keep
    return s11, s22, s12


@_jit
def law_stress(eps, sig, phase, ptab, lawp, st, flags, law_exp, comp, update):
    """Stress (3, n) Pa of strains eps (3, n) (gamma12) for all cells: the law alone."""
    nph = ptab.shape[0]
    for c in range(eps.shape[1]):
        p = 0 if nph == 1 else phase[c]
        s = _law_cell(c, eps[0, c], eps[1, c], eps[2, c], ptab[p, 0], ptab[p, 1], ptab[p, 2],
                      lawp, st, flags, law_exp, comp, update)
        sig[0, c], sig[1, c], sig[2, c] = s


# ---------------------------------------------------------------------------------------
# the fused cell pass and the nodal update

@_jit(inline=True)
def _move(k, f, inv_m, m, v_old, v_new, u, dt, dtm, alpha, k1, k2):
    """Central difference of node k (flat dofs 2k, 2k+1; f zeroed for the next step);
    returns its sum v_avg m v_avg (damping only)."""
    w = 0.0
    im = inv_m[k]
    for i in range(2 * k, 2 * k + 2):
        a = f[i] * im
        if alpha == 0.0:
            a = a * dtm
            vn = v_old[i] - a
        else:
            vn = v_old[i] * k1 - a * k2
            va = 0.5 * (v_old[i] + vn)
            w += va * m[k] * va
        v_new[i] = vn
        u[i] += vn * dt
        f[i] = 0.0
    return w


@_jit
def _slow_cell(c, e11, e22, g, M, lam, mu, lawp, st, flags, law_exp, comp, rows, st_model, mirror):
    """The law of a cell off the elastic fast path (damaged, crushed, compressive, or at its
    threshold): _law_cell with its history advanced, the grown history mirrored to the model's
    row when mirror. Called (not inlined) so the hot loop stays small."""
    s11, s22, s12 = _law_cell(c, e11, e22, g, M, lam, mu, lawp, st, flags, law_exp, comp, True)
    fl = flags[c]
    if fl & F_GREW:
        flags[c] = fl ^ F_GREW
        if mirror and rows[c] >= 0:
            for j in range(len(st)):
                st_model[j][rows[c]] = st[j][c]
    return s11, s22, s12


@_jit
def fused_step(E, Edot, u, f, dofs, grad, area, phase, ptab, lawp, st, flags, law_exp, comp,
               rows, st_model, mirror, eps_out, sig_out, store, move, v_old, v_new, inv_m, m, dt, dtm, alpha):
    """One pass over the cells: strain E + grad . (u_v - u_0), law (history advanced),
    f += area B^T sigma (N/m); dofs (3 n,) uint32: the x dof (2 slot) of each vertex's node, and, when move, the central difference of every node right after
    its last cell (flags F_LAST*). Flat u, f (x, y per node slot). rows[c]: the model row of
    cell c (-1: a ghost cell); when store, eps/sig (3, n_rows) are written at those rows; when
    mirror, the history of a cell that grew is copied to st_model at its row too. Returns the
    power sum area sigma . dE/dt over OWNED cells (W/m) and the damping work of the moved
    nodes (J/m). Fast path: an undamaged, uncrushed cell whose elastic stress is below both
    bounds of _law_cell (tensile max(s11, s22) + |s12| < thr_lo; Mohr-Coulomb on COMPRESSIVE
    cells) keeps that stress (what _law_cell returns for it, the same bits); any other cell
    goes through _slow_cell."""
    one = ptab.shape[0] == 1
    M0, l0, m0 = ptab[0, 0], ptab[0, 1], ptab[0, 2]
    E0, E1, E2 = E[0], E[1], E[2]
    cdt = 0.5 * alpha * dtm
    k1 = (1.0 - cdt) / (1.0 + cdt)
    k2 = dtm / (1.0 + cdt)
    p11 = p22 = p12 = 0.0
    work = 0.0
    thr_lo, thrc_lo = st[S_THR_LO], st[S_THRC_LO]
    for c in range(area.shape[0]):
        i0, i1, i2 = dofs[3 * c], dofs[3 * c + 1], dofs[3 * c + 2]
        g1x, g1y, g2x, g2y = grad[4 * c], grad[4 * c + 1], grad[4 * c + 2], grad[4 * c + 3]
        d1x, d1y = u[i1] - u[i0], u[i1 + 1] - u[i0 + 1]
        d2x, d2y = u[i2] - u[i0], u[i2 + 1] - u[i0 + 1]
        e11 = E0 + (g1x * d1x + g2x * d2x)
        e22 = E1 + (g1y * d1y + g2y * d2y)
        g = E2 + ((g1y * d1x + g2y * d2x) + (g1x * d1y + g2x * d2y))
        if one:
            M, lam, mu = M0, l0, m0
        else:
            p = phase[c]
            M, lam, mu = ptab[p, 0], ptab[p, 1], ptab[p, 2]
        s11 = M * e11 + lam * e22
        s22 = lam * e11 + M * e22
        s12 = mu * g
        fl = flags[c]
        hot = (fl & F_HIST) != 0
        if not hot:
            hi = max(s11, s22)
            a = abs(s12)
            hot = hi + a >= thr_lo[c]
            if not hot and fl & F_COMP:               # _law_cell's Mohr-Coulomb bound, inline
                s33 = (s11 + s22) * lawp[c, P_NU]
                hot = max(hi + a, s33) * lawp[c, P_KMC] - min(min(s11, s22) - a, s33) >= thrc_lo[c]
        if hot:
            s11, s22, s12 = _slow_cell(c, e11, e22, g, M, lam, mu, lawp, st, flags, law_exp, comp, rows, st_model,
                                       mirror)
        a = area[c]
        t11, t22, t12 = a * s11, a * s22, a * s12
        f1x, f1y = g1x * t11 + g1y * t12, g1y * t22 + g1x * t12
        f2x, f2y = g2x * t11 + g2y * t12, g2y * t22 + g2x * t12
        f[i1] += f1x
        f[i1 + 1] += f1y
        f[i2] += f2x
        f[i2 + 1] += f2y
        f[i0] -= f1x + f2x
        f[i0 + 1] -= f1y + f2y
        if fl & F_OWNED:
            p11 += t11
            p22 += t22
            p12 += t12
        if store and rows[c] >= 0:
            r = rows[c]
            eps_out[0, r], eps_out[1, r], eps_out[2, r] = e11, e22, g
            sig_out[0, r], sig_out[1, r], sig_out[2, r] = s11, s22, s12
        if move and fl >= F_LAST0:
            if fl & F_LAST0:
                work += _move(i0 // 2, f, inv_m, m, v_old, v_new, u, dt, dtm, alpha, k1, k2)
            if fl & F_LAST1:
                work += _move(i1 // 2, f, inv_m, m, v_old, v_new, u, dt, dtm, alpha, k1, k2)
            if fl & F_LAST2:
                work += _move(i2 // 2, f, inv_m, m, v_old, v_new, u, dt, dtm, alpha, k1, k2)
    return Edot[0] * p11 + Edot[1] * p22 + Edot[2] * p12, alpha * dtm * work


@_jit
def failed_rows(cand, kern, kappa, lawp, law_exp, residual, out):
    """out[r] = True for the model rows r in cand whose tensile strength is exhausted,
    q(kappa) <= residual f_t (CellLaw.failed, the same arithmetic); kern[r]: kernel index of row r."""
    for r in cand:
        k = kern[r]
        e0 = lawp[k, P_E0]
        if kappa[r] > e0:
            ft = lawp[k, P_FT]
            out[r] = _soften(law_exp, ft, e0, kappa[r], lawp[k, P_EF], lawp[k, P_ES]) <= residual * ft


@_jit
def watch_hit(st, lawp, flags, skip, law_exp, residual):
    """True when an owned damaged cell c with skip[c] == 0 has exhausted its tensile strength,
    q(kappa) <= residual f_t (the test of failed_rows / CellLaw.failed, the same arithmetic):
    the compiled form of a fracture hook's check, run inside the step loops."""
    kap = st[S_KAPPA]
    for c in range(flags.shape[0]):
        fl = flags[c]
        if fl & F_DAM and fl & F_OWNED and skip[c] == 0:
            e0 = lawp[c, P_E0]
            if kap[c] > e0:
                ft = lawp[c, P_FT]
                if _soften(law_exp, ft, e0, kap[c], lawp[c, P_EF], lawp[c, P_ES]) <= residual * ft:
                    return True
    return False


@_jit
def count_positive(a):
    """Number of entries > 0."""
    n = 0
    for x in a:
        n += x > 0.0
    return n


@_jit
def move_nodes(f, inv_m, m, v_old, v_new, u, dt, dtm, alpha):
    """Central difference of all owned nodes (flat x/y dofs); damping work (J/m)."""
    cdt = 0.5 * alpha * dtm
    k1 = (1.0 - cdt) / (1.0 + cdt)
    k2 = dtm / (1.0 + cdt)
    work = 0.0
    for k in range(inv_m.shape[0]):
        work += _move(k, f, inv_m, m, v_old, v_new, u, dt, dtm, alpha, k1, k2)
    return alpha * dtm * work


@_jit
def run_steps(nsteps, t, dt, dt_prev, W_int, P_prev, nstep, E, Edot, u, f, dofs, grad, area, phase, ptab,
              lawp, st, flags, law_exp, comp, rows, st_model, mirror, eps_out, sig_out, va, vb, inv_m, m, alpha,
              fuse, watch_every, skip, residual):
    """nsteps steps on one rank (no ghosts), v alternating between va (current) and vb; eps/sig
    stored on the last; fuse: nodal update inside the cell pass, else a pass of its own.
    watch_every > 0: after every step that makes nstep a multiple of it, watch_hit(skip, residual)
    is asked and a hit ends the loop there (eps/sig are stored on those steps too).
    Returns t, W_int, P_prev, damping work, nstep, hit (dt_prev < 0: no previous step)."""
    Dd = 0.0
    hit = False
    for k in range(nsteps):
        dtm = dt if dt_prev < 0.0 else 0.5 * (dt + dt_prev)
        E[0], E[1], E[2] = Edot[0] * t, Edot[1] * t, Edot[2] * t
        v_old, v_new = (va, vb) if k % 2 == 0 else (vb, va)
        wat = watch_every > 0 and (nstep + 1) % watch_every == 0
        P, w = fused_step(E, Edot, u, f, dofs, grad, area, phase, ptab, lawp, st, flags, law_exp, comp,
                          rows, st_model, mirror, eps_out, sig_out, k == nsteps - 1 or wat, fuse, v_old, v_new,
                          inv_m, m, dt, dtm, alpha)
        if not fuse:
            w = move_nodes(f, inv_m, m, v_old, v_new, u, dt, dtm, alpha)
        if nstep > 0:
            W_int += 0.5 * dt_prev * (P_prev + P)
        P_prev = P
        Dd += w
        dt_prev = dt
        t += dt
        nstep += 1
        if wat and watch_hit(st, lawp, flags, skip, law_exp, residual):
            hit = True
            break
    return t, W_int, P_prev, Dd, nstep, hit


@_jit
def hold_steps(nsteps, E, E0, dE, d, u, f, dofs, grad, area, phase, ptab, lawp, st, flags, law_exp, comp, rows,
               st_model, eps_out, sig_out, va, vb, inv_m, m, dt, out):
    """nsteps (even) undamped central-difference steps under the macro strain E0 + k dE at step k
    (rvehom.popin: does a crack that popped in on the static path arrest?), E the strain array the
    step reads (written here), v alternating between va and vb (ends in va); out[k] = sum over the
    OWNED cells of area sigma . d after step k's law call; eps_out / sig_out (3, n) store the last
    step's strains and stresses."""
    for k in range(nsteps):
        E[0], E[1], E[2] = E0[0] + k * dE[0], E0[1] + k * dE[1], E0[2] + k * dE[2]
        v_old, v_new = (va, vb) if k % 2 == 0 else (vb, va)
        P, _ = fused_step(E, d, u, f, dofs, grad, area, phase, ptab, lawp, st, flags, law_exp, comp, rows,
                          st_model, False, eps_out, sig_out, k == nsteps - 1, False, v_old, v_new, inv_m, m, dt,
                          dt, 0.0)
        move_nodes(f, inv_m, m, v_old, v_new, u, dt, dt, 0.0)
        out[k] = P


# ---------------------------------------------------------------------------------------
# penalty contact on node pairs (rvehom.crack.contact.PenaltyContact.forces, compiled) and the
# integrator's nodal access of a force contributor (ExplicitRVE._contributor_forces / _work)

#: acc slots of a pair kernel's scalar state
A_STORED, A_DISS, A_CLOSED, A_MAXPEN, A_IDLE, A_HIST, A_HAS_GT = range(7)


@_jit
def pair_forces(u, v, h00, h01, h10, h11, d00, d01, d10, d11, pi, pj, ia, ib, shift, X, sign, live, kn, kt,
                cd, mu, st, gt_prev, d_prev, d_prev2, F, Fd, gn_last, acc, f):
    """PenaltyContact.forces on flat arrays, operation by operation: forces f (k_nodes, 2) N/m
    (overwritten) for total u, v (k_nodes, 2) of the pair nodes; H = [[h00, h01], [h10, h11]]
    the macro displacement gradient, D its rate; the per-pair history (st, gt_prev, d_prev,
    d_prev2, F, Fd, gn_last) advanced in place, the scalars in acc (A_*)."""
    for r in range(f.shape[0]):
        f[r, 0] = 0.0
        f[r, 1] = 0.0
    npair = pi.shape[0]
    if npair == 0:
        return
    anyclosed = False
    for k in range(npair):
        i, j, a, b = pi[k], pj[k], ia[k], ib[k]
        s0, s1 = shift[k, 0], shift[k, 1]
        g0 = (u[j, 0] - u[i, 0]) - (s0 * h00 + s1 * h01)
        g1 = (u[j, 1] - u[i, 1]) - (s0 * h10 + s1 * h11)
        t0 = (X[b, 0] + u[b, 0]) - (X[a, 0] + u[a, 0])
        t1 = (X[b, 1] + u[b, 1]) - (X[a, 1] + u[a, 1])
        nrm = max(math.sqrt(t0 * t0 + t1 * t1), 1e-300)
        t0 /= nrm
        t1 /= nrm
        n0, n1 = sign[k] * t1, sign[k] * -t0
        gn = g0 * n0 + g1 * n1
        gn_last[k] = gn
        if gn < 0.0 and live[k]:
            anyclosed = True
    hist = acc[A_HIST]
    if acc[A_IDLE] != 0.0 and not anyclosed:      # nothing closed now nor at the last call
        for k in range(npair):
            i, j, a, b = pi[k], pj[k], ia[k], ib[k]
            s0, s1 = shift[k, 0], shift[k, 1]
            g0 = (u[j, 0] - u[i, 0]) - (s0 * h00 + s1 * h01)
            g1 = (u[j, 1] - u[i, 1]) - (s0 * h10 + s1 * h11)
            t0 = (X[b, 0] + u[b, 0]) - (X[a, 0] + u[a, 0])
            t1 = (X[b, 1] + u[b, 1]) - (X[a, 1] + u[a, 1])
            nrm = max(math.sqrt(t0 * t0 + t1 * t1), 1e-300)
            gt_prev[k] = g0 * (t0 / nrm) + g1 * (t1 / nrm)
            d_prev2[k, 0], d_prev2[k, 1] = d_prev[k, 0], d_prev[k, 1]
            d_prev[k, 0], d_prev[k, 1] = u[j, 0] - u[i, 0], u[j, 1] - u[i, 1]
        acc[A_HIST] = min(hist + 1.0, 2.0)
        acc[A_HAS_GT] = 1.0
        acc[A_STORED] = 0.0
        acc[A_CLOSED] = 0.0
        return
    has_gt = acc[A_HAS_GT] != 0.0
    stored = 0.0
    dfric = 0.0
    dopen = 0.0
    ddamp = 0.0
    nclosed = 0
    pmax = 0.0
    for k in range(npair):
        i, j, a, b = pi[k], pj[k], ia[k], ib[k]
        s0, s1 = shift[k, 0], shift[k, 1]
        g0 = (u[j, 0] - u[i, 0]) - (s0 * h00 + s1 * h01)
        g1 = (u[j, 1] - u[i, 1]) - (s0 * h10 + s1 * h11)
        t0 = (X[b, 0] + u[b, 0]) - (X[a, 0] + u[a, 0])
        t1 = (X[b, 1] + u[b, 1]) - (X[a, 1] + u[a, 1])
        nrm = max(math.sqrt(t0 * t0 + t1 * t1), 1e-300)
        t0 /= nrm
        t1 /= nrm
        n0, n1 = sign[k] * t1, sign[k] * -t0
        gn = g0 * n0 + g1 * n1
        gt = g0 * t0 + g1 * t1
        vr0 = (v[j, 0] - v[i, 0]) - (s0 * d00 + s1 * d01)
        vr1 = (v[j, 1] - v[i, 1]) - (s0 * d10 + s1 * d11)
        vn = vr0 * n0 + vr1 * n1
        pen = max(-gn, 0.0) * (1.0 if live[k] else 0.0)
        closed = pen > 0.0
        fn = max(kn[k] * pen - cd[k] * vn, 0.0) if closed else 0.0
        dgt = gt - gt_prev[k] if has_gt else 0.0
        gt_prev[k] = gt
        st_old = st[k]
        st_trial = st_old + dgt if closed else 0.0
        ktk = kt[k]
        ft_trial = ktk * st_trial
        lim = mu * fn
        if abs(ft_trial) > lim:
            ft = (1.0 if ft_trial > 0.0 else (-1.0 if ft_trial < 0.0 else 0.0)) * lim
        else:
            ft = ft_trial
        st_new = ft / ktk if ktk > 0.0 else 0.0
        dfric += abs(ft) * abs(st_trial - st_new)
        if not closed:
            dopen += 0.5 * ktk * (st_old * st_old)
        st[k] = st_new
        fd = fn - kn[k] * pen if closed else 0.0
        F0, F1 = fn * n0 - ft * t0, fn * n1 - ft * t1
        dd0, dd1 = u[j, 0] - u[i, 0], u[j, 1] - u[i, 1]
        if hist >= 2.0:     # the damping force of the last call on the centred increment
            ddamp += Fd[k, 0] * (0.5 * (dd0 - d_prev2[k, 0])) + Fd[k, 1] * (0.5 * (dd1 - d_prev2[k, 1]))
        d_prev2[k, 0], d_prev2[k, 1] = d_prev[k, 0], d_prev[k, 1]
        d_prev[k, 0], d_prev[k, 1] = dd0, dd1
        F[k, 0], F[k, 1] = F0, F1
        Fd[k, 0], Fd[k, 1] = fd * n0, fd * n1
        stored += 0.5 * kn[k] * (pen * pen) + 0.5 * ktk * (st_new * st_new)
        if closed:
            nclosed += 1
            pmax = max(pmax, pen)
    for k in range(npair):                        # np.add.at(f, j, F); np.add.at(f, i, -F)
        f[pj[k], 0] += F[k, 0]
        f[pj[k], 1] += F[k, 1]
    for k in range(npair):
        f[pi[k], 0] += -F[k, 0]
        f[pi[k], 1] += -F[k, 1]
    if hist >= 2.0:
        acc[A_DISS] -= ddamp
    acc[A_HIST] = min(hist + 1.0, 2.0)
    acc[A_HAS_GT] = 1.0
    acc[A_STORED] = stored
    acc[A_DISS] += dfric + dopen
    acc[A_CLOSED] = nclosed
    if nclosed:
        acc[A_MAXPEN] = max(acc[A_MAXPEN], pmax)
    acc[A_IDLE] = 1.0 if nclosed == 0 else 0.0


@_jit
def access_forces(E, f, idx, mask, X, uc, vc, aff, fint, ut, vt, fc, pi, pj, ia, ib, shift, PX, sign, live,
                  kn, kt, cd, mu, st, gt_prev, d_prev, d_prev2, F, Fd, gn_last, acc, Edot):
    """ExplicitRVE._contributor_forces with one pair contact: total u, v at the access nodes,
    the pair forces, f[idx] += -fc mask (flat reduced vector); returns their affine power (W/m)."""
    k = idx.shape[0]
    if k == 0:
        return 0.0
    E0, E1, E2 = E[0], E[1], E[2]
    for r in range(k):
        ut[r, 0] = (E0 * X[r, 0] + 0.5 * E2 * X[r, 1]) + uc[r, 0]
        ut[r, 1] = (0.5 * E2 * X[r, 0] + E1 * X[r, 1]) + uc[r, 1]
        vt[r, 0] = vc[r, 0] + aff[r, 0]
        vt[r, 1] = vc[r, 1] + aff[r, 1]
    h01 = 0.5 * E2
    d01 = 0.5 * Edot[2]
    pair_forces(ut, vt, E0, h01, h01, E1, Edot[0], d01, d01, Edot[1], pi, pj, ia, ib, shift, PX, sign, live,
                kn, kt, cd, mu, st, gt_prev, d_prev, d_prev2, F, Fd, gn_last, acc, fc)
    P = 0.0
    for r in range(k):
        for d in range(2):
            w = -fc[r, d] * mask[r, d]
            fint[r, d] = w
            f[idx[r, d]] += w
            P += w * aff[r, d]
    return P


@_jit
def access_work(u, idx, mask, uc, vc, fint, aff, dt, dtm):
    """ExplicitRVE._contributor_work: the access nodes' new fluctuation u and half-step velocity
    (uc, vc updated in place); returns the work dtm f_int . v_mid (J/m)."""
    W = 0.0
    for r in range(idx.shape[0]):
        for d in range(2):
            un = u[idx[r, d]] * mask[r, d]
            vp = (un - uc[r, d]) / dt
            W += fint[r, d] * (0.5 * (vc[r, d] + vp) + aff[r, d])
            uc[r, d] = un
            vc[r, d] = vp
    return dtm * W


@_jit
def run_steps_contact(nsteps, t, dt, dt_prev, W_int, P_prev, nstep, W_c, E, Edot, u, f, dofs, grad, area, phase,
                      ptab, lawp, st, flags, law_exp, comp, rows, st_model, mirror, eps_out, sig_out, va, vb,
                      inv_m, m, alpha, idx, mask, X, uc, vc, aff, fint, ut, vt, fc, pi, pj, ia, ib, shift, PX,
                      sign, live, kn, kt, cd, mu, pst, gt_prev, d_prev, d_prev2, F, Fd, gn_last, acc,
                      watch_every, skip, residual):
    """run_steps with one penalty pair contact through the nodal access (one rank): the cell
    pass, the contact forces at t_n added after it (the order of the numpy contributor path, so
    the forces are the same to the bit), the nodal pass, the contact work; the watch as in
    run_steps. Returns t, W_int, P_prev, damping work, nstep, W_c, hit."""
    Dd = 0.0
    hit = False
    for k in range(nsteps):
        dtm = dt if dt_prev < 0.0 else 0.5 * (dt + dt_prev)
        E[0], E[1], E[2] = Edot[0] * t, Edot[1] * t, Edot[2] * t
        v_old, v_new = (va, vb) if k % 2 == 0 else (vb, va)
        wat = watch_every > 0 and (nstep + 1) % watch_every == 0
        P, w = fused_step(E, Edot, u, f, dofs, grad, area, phase, ptab, lawp, st, flags, law_exp, comp,
                          rows, st_model, mirror, eps_out, sig_out, k == nsteps - 1 or wat, False, v_old, v_new,
                          inv_m, m, dt, dtm, alpha)
        P += access_forces(E, f, idx, mask, X, uc, vc, aff, fint, ut, vt, fc, pi, pj, ia, ib, shift, PX, sign,
                           live, kn, kt, cd, mu, pst, gt_prev, d_prev, d_prev2, F, Fd, gn_last, acc, Edot)
        w = move_nodes(f, inv_m, m, v_old, v_new, u, dt, dtm, alpha)
        W_c += access_work(u, idx, mask, uc, vc, fint, aff, dt, dtm)
        if nstep > 0:
            W_int += 0.5 * dt_prev * (P_prev + P)
        P_prev = P
        Dd += w
        dt_prev = dt
        t += dt
        nstep += 1
        if wat and watch_hit(st, lawp, flags, skip, law_exp, residual):
            hit = True
            break
    return t, W_int, P_prev, Dd, nstep, W_c, hit


# ---------------------------------------------------------------------------------------
# availability, compilation, cache

_STATUS: dict = {}


def _tiny_inputs(n=2):
    """Kernel arguments for n cells on 3 nodes, every array of its real type (for compilation)."""
    nodes = np.tile(np.array([0, 2, 4], np.uint32), n)         # x dofs of nodes 0, 1, 2
    st = tuple(np.full(n, np.inf) if k.startswith("thr") else np.zeros(n) for k in STATE_FIELDS)
    cells = (nodes, np.ones(4 * n), np.ones(n), np.zeros(n, np.uint8), np.ones((1, 3)),
             np.ones((n, len(LAW_PARAMS))), st, np.full(n, F_OWNED | F_COMP, np.uint8), False, True,
             np.arange(n, dtype=np.int64), tuple(a.copy() for a in st), True, np.zeros((3, n)), np.zeros((3, n)))
    nodal = (np.zeros(6), np.zeros(6), np.ones(3), np.ones(3))
    return cells, nodal


def _warm_up() -> None:
    """Call every kernel once on tiny inputs (compiles them, or loads them from the cache)."""
    cells, (va, vb, inv_m, m) = _tiny_inputs()
    u, f = np.zeros(6), np.zeros(6)
    for alpha in (0.0, 1.0):
        fused_step(np.zeros(3), np.ones(3), u, f, *cells, True, True, va, vb, inv_m, m, 1.0, 1.0, alpha)
        move_nodes(f, inv_m, m, va, vb, u, 1.0, 1.0, alpha)
        for fuse in (True, False):
            run_steps(2, 0.0, 1.0, -1.0, 0.0, 0.0, 0, np.zeros(3), np.ones(3), u, f, *cells, va, vb, inv_m, m,
                      alpha, fuse, 1, np.zeros(2, np.uint8), 1e-3)
    nodes, grad, area, phase, ptab, lawp, st, flags, law_exp, comp, _, _, _, eps, sig = cells
    law_stress(eps, sig, phase, ptab, lawp, st, flags, law_exp, comp, True)
    count_positive(st[S_OMEGA])
    watch_hit(st, lawp, flags, np.zeros(2, np.uint8), False, 1e-3)
    failed_rows(np.arange(2, dtype=np.int64), np.arange(2, dtype=np.int64), st[S_KAPPA], lawp, False, 1e-3,
                np.zeros(2, bool))


def _warm_up_pairs() -> None:
    """Call the pair-contact kernels once on tiny inputs (only in runs with contact)."""
    cells, (va, vb, inv_m, m) = _tiny_inputs()
    u, f = np.zeros(6), np.zeros(6)
    pairs, acc, access = _tiny_pairs()
    ut, vt, fc = (np.zeros((3, 2)) for _ in range(3))
    pair_forces(ut, vt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *pairs, acc, fc)
    access_forces(np.zeros(3), f, *access, ut, vt, fc, *pairs, acc, np.ones(3))
    idx, mask, _, uc, vc, aff, fint = access
    access_work(u, idx, mask, uc, vc, aff, fint, 1.0, 1.0)
    run_steps_contact(2, 0.0, 1.0, -1.0, 0.0, 0.0, 0, 0.0, np.zeros(3), np.ones(3), u, f, *cells, va, vb, inv_m, m,
                      0.0, *access, ut, vt, fc, *pairs, acc, 1, np.zeros(2, np.uint8), 1e-3)


def _tiny_pairs():
    """Pair-kernel and nodal-access arguments for 2 pairs on 3 nodes (their real types)."""
    i2 = np.array([0, 1], np.int64)
    pairs = (i2, i2 + 1, i2, i2 + 1, np.zeros((2, 2)), np.eye(3)[:, :2].copy(), np.ones(2), np.ones(2, bool),
             np.ones(2), np.ones(2), np.ones(2), 0.3, np.zeros(2), np.zeros(2), np.zeros((2, 2)),
             np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2))
    acc = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 1.0])
    access = (np.arange(6, dtype=np.int64).reshape(3, 2), np.ones((3, 2)), *(np.zeros((3, 2)) for _ in range(5)))
    return pairs, acc, access


def _dispatchers():
    """The compiled entry points (numba dispatchers)."""
    return [fused_step, move_nodes, run_steps, law_stress, pair_forces, access_forces, access_work, run_steps_contact,
            count_positive, failed_rows, watch_hit]


def pairs_available() -> bool:
    """True when the compiled pair-contact kernels run here (compiled or loaded once per process,
    on first use: a run without contact does not load them)."""
    if not available():
        return False
    if "pairs_ok" not in _STATUS:
        t0 = time.perf_counter()
        try:
            _warm_up_pairs()
            _STATUS["pairs_ok"] = True
        except Exception as e:  # noqa: BLE001 - the numpy contributor path runs instead
            _STATUS["pairs_ok"] = False
            print(f"rvehom: compiled pair contact unavailable ({type(e).__name__}); contact on the numpy path",
                  file=sys.stderr, flush=True)
        _STATUS["pairs_first_call_s"] = time.perf_counter() - t0
    return _STATUS["pairs_ok"]


def available() -> bool:
    """True when the compiled kernels run here (compiles or loads them once per process)."""
    if "ok" not in _STATUS:
        t0 = time.perf_counter()
        if numba is None:
            _STATUS.update(ok=False, reason=_NUMBA_ERROR)
        else:
            try:
                _warm_up()
                _STATUS.update(ok=True, reason="")
            except Exception as e:  # noqa: BLE001 - any compile/load failure: numpy path
                first = str(e).splitlines()[0] if str(e) else ""
                _STATUS.update(ok=False, reason=f"numba compilation failed ({type(e).__name__}: {first})")
        _STATUS["first_call_s"] = time.perf_counter() - t0
    return _STATUS["ok"]


def kernel_report() -> dict:
    """Availability, reason, first-call time (compile or cache load, s; the pair-contact kernels
    apart, loaded only by runs with contact) and numba cache hits/misses of all the kernels."""
    available()
    pairs_available()
    out = {"available": _STATUS["ok"], "reason": _STATUS["reason"], "first_call_s": _STATUS["first_call_s"],
           "pairs_first_call_s": _STATUS.get("pairs_first_call_s"),
           "numba": None if numba is None else numba.__version__}
    if _STATUS["ok"]:
        hits = misses = 0
        for d in _dispatchers():
            hits += sum(d.stats.cache_hits.values())
            misses += sum(d.stats.cache_misses.values())
        out.update(cache_hits=hits, cache_misses=misses, cache_dir=cache_dir())
    return out


def cache_dir() -> str:
    """Directory numba caches these kernels in (NUMBA_CACHE_DIR, __pycache__ here, or user-wide)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")
    if os.access(here if os.path.isdir(here) else os.path.dirname(here), os.W_OK):
        return here
    from numba.misc.appdirs import AppDirs
    return AppDirs(appname="numba", appauthor=False).user_cache_dir


def select_kernel(requested: str | None = None, stream=None) -> str:
    """'compiled' or 'numpy' for a request (None/'auto': the faster available one, compiled); a
    compiled request that cannot run falls back to numpy with one line on stream (once)."""
    req = "auto" if requested is None else str(requested)
    if req not in ("auto", *KERNELS):
        raise InputError("kernel", requested, f"one of {('auto', *KERNELS)}")
    if req == "numpy":
        return "numpy"
    if available():
        return "compiled"
    if not _STATUS.get("told"):
        print(f"rvehom: compiled kernel unavailable, {_STATUS['reason']}; using the numpy path",
              file=stream or sys.stderr, flush=True)
        _STATUS["told"] = True
    return "numpy"


def round_dt(dt: float, bits: int = 36) -> float:
    """dt (s) rounded down to `bits` mantissa bits: the power-iteration dt_crit agrees between
    rank counts to ~1e-15 only, so a bit-identical run needs a dt both round to the same value."""
    m, e = math.frexp(float(dt))
    return math.ldexp(math.floor(m * 2.0 ** bits) / 2.0 ** bits, e)


# ---------------------------------------------------------------------------------------
# per-cell arrays from an ExplicitRVE

@dataclass
class FusedCells:
    """The kernel's per-cell arrays (kernel order) and where the model's rows sit in them."""

    nodes: np.ndarray       # (3 n,) uint32 local node slot of each vertex (reduced dofs 2 slot + x/y)
    dofs: np.ndarray        # (3 n,) uint32 2 nodes: the x dof of each vertex (what the kernel reads)
    grad: np.ndarray        # (4 n,) dN/dx, dN/dy of vertices 1 and 2 (1/m); vertex 0: minus their sum
    area: np.ndarray        # (n,) m^2
    phase: np.ndarray       # (n,) uint8 row of ptab
    ptab: np.ndarray        # (n_phase, 3) M, lambda, mu, Pa
    lawp: np.ndarray        # (n, 17) law parameters (LAW_PARAMS)
    flags: np.ndarray       # (n,) uint8 F_* bits
    rho: np.ndarray         # (n,) density, kg/m^3
    state: dict             # the STATE_FIELDS arrays of these cells (kernel order)
    rows: np.ndarray        # model row r -> kernel index
    n_own_nodes: int        # owned reduced nodes (= owned reduced dofs / 2)
    law_exp: bool           # exponential softening (else linear)
    comp: bool              # the compressive law is on (for any cell of the rank's law)

    @property
    def n(self) -> int:
        """Number of cells the kernel visits (this rank's, plus ghost cells if deterministic)."""
        return int(self.area.shape[0])

    def nbytes_per_cell(self) -> dict:
        """Bytes the kernel reads per cell from each per-cell array on the elastic fast path."""
        comp = bool(np.any(self.flags & F_COMP))
        return {"nodes": 12, "grad": 32, "area": 8, "thr_lo": 8, "flags": 1,
                "phase": 0 if self.ptab.shape[0] == 1 else 1, "thr_c_lo": 8 if comp else 0}


def _law_columns(law) -> np.ndarray:
    """The per-cell parameter columns (n, 17) of a CellLaw (LAW_PARAMS), C-contiguous."""
    n = law.n
    return np.ascontiguousarray(np.column_stack(
        [np.broadcast_to(np.asarray(getattr(getattr(law, part), k), float), (n,)) for part, k in LAW_PARAMS]
    ).reshape(n, len(LAW_PARAMS)))


def law_arrays(law, state):
    """Per-cell parameter columns (n, 17) of a CellLaw and the flags (uint8, no OWNED/LAST bits)
    of its state: damaged (omega > 0), crushed (omega_c > 0), compressive cell."""
    flags = (np.where(state.omega > 0, F_DAM, 0) | np.where(state.omega_c > 0, F_CRUSH, 0)
             | np.where(np.asarray(law.compressive.comp, bool), F_COMP, 0)).astype(np.uint8)
    return _law_columns(law), flags


def phase_table(lawp: np.ndarray):
    """Distinct (M, lambda, mu) rows (Pa) of the cells and each cell's row (uint8); M is a
    function of (lambda, mu), so the pairs (lambda, mu) decide (one 1D unique, not a row sort)."""
    if not len(lawp):
        return np.ones((1, 3)), np.zeros(0, np.uint8)
    _, first, phase = np.unique(lawp[:, P_LAM] + 1j * lawp[:, P_MU], return_index=True, return_inverse=True)
    if len(first) > 255:
        raise InputError("phases", len(first), "at most 255 distinct (lambda, mu) pairs per rank")
    return np.ascontiguousarray(lawp[first][:, [P_M, P_LAM, P_MU]]), np.asarray(phase, np.uint8).ravel()


def state_tuple(d: dict) -> tuple:
    """The state arrays in kernel order (STATE_FIELDS), checked to be contiguous float64."""
    out = tuple(d[k] for k in STATE_FIELDS)
    for k, a in zip(STATE_FIELDS, out):
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1 and a.flags.c_contiguous):
            raise InputError(f"law state {k}", type(a).__name__, "a contiguous float64 array per cell")
    return out


class _LawKernelArrays:
    """A CellLaw's kernel arrays (law_update), built once per law object: the parameter columns,
    the phase table, the compressive flag per cell, the softening and compressive switches."""

    def __init__(self, law):
        self.lawp = _law_columns(law)
        self.ptab, self.phase = phase_table(self.lawp)
        self.comp_flags = np.where(np.asarray(law.compressive.comp, bool), F_COMP, 0).astype(np.uint8)
        self.law_exp = law.tensile.law == "exponential"
        self.comp = bool(law.has_compressive)


def _kernel_arrays(law) -> _LawKernelArrays:
    ka = getattr(law, "_kernel_arrays", None)
    if ka is None:
        ka = _LawKernelArrays(law)
        object.__setattr__(law, "_kernel_arrays", ka)      # frozen dataclass: cached like its scratch
    return ka


def law_take(law, idx):
    """law.take(idx) with its kernel arrays taken from law's (no rebuild per subset)."""
    sub = law.take(idx)
    ka, kb = _kernel_arrays(law), object.__new__(_LawKernelArrays)
    kb.lawp = np.ascontiguousarray(ka.lawp[idx])
    kb.ptab, kb.phase = ka.ptab, np.ascontiguousarray(ka.phase[idx])
    kb.comp_flags, kb.law_exp, kb.comp = ka.comp_flags[idx], ka.law_exp, bool(sub.has_compressive)
    object.__setattr__(sub, "_kernel_arrays", kb)
    return sub


def law_update(law, eps: np.ndarray, state):
    """CellLaw.update(eps, state) (pure: `state` is not modified) by the compiled law_stress: the
    stress (n, 3) Pa and a new LawState. The same operations in the same order as the numpy law
    (tests/test_fused.py: bit-identical with linear softening; exponential softening to ~1e-13,
    libm's exp against numpy's). For the static path's many small law calls on subsets of cells,
    where numpy's per-call overhead (some 30 vectorised passes, each a few microseconds) dominates.
    Call only when available() is True."""
    from .laws.state import LawState
    ka = _kernel_arrays(law)
    n = law.n
    st = tuple(np.array(getattr(state, k), dtype=float, copy=True) for k in STATE_FIELDS)
    flags = ka.comp_flags.copy()
    flags[state.damaged] |= F_DAM
    flags[state.crushed] |= F_CRUSH
    e = np.ascontiguousarray(np.asarray(eps, dtype=float).T)
    if e.shape != (3, n):
        raise InputError("strain", f"{e.shape[1]} cells", f"{n} cells (one row per cell)")
    sig = np.empty((3, n))
    law_stress(e, sig, ka.phase, ka.ptab, ka.lawp, st, flags, ka.law_exp, ka.comp, True)
    fields = dict(zip(STATE_FIELDS, st))
    return np.ascontiguousarray(sig.T), LawState(
        **fields, damaged=np.flatnonzero(flags & F_DAM), crushed=np.flatnonzero(flags & F_CRUSH))


def _vertex_coefficients(model):
    """Per model row: local node of each vertex (nc, 3) and the assembled B entries (nc, 6)
    area dN_v/dx, area dN_v/dy, checked to be the only entries of the three strain rows."""
    V, nc = model.V, model.nc
    nodes = np.asarray(V.dofmap.list)[model.cells]
    ip, ix, dat = model.ops.B.getValuesCSR()
    if nc and not np.all(np.diff(ip) == 6):
        raise InputError("strain operator B", "rows with other than 6 entries", "P1 triangles (6 per row)")
    ix = np.asarray(ix, np.int64).reshape(nc, 3, 6)
    dat = np.asarray(dat, float).reshape(nc, 3, 6)
    lnode = V.dofmap.index_map.global_to_local((ix // 2).ravel()).reshape(nc, 3, 6)
    eq = [lnode == nodes[:, v][:, None, None] for v in range(3)]
    vert = eq[1] * 1 + eq[2] * 2                                               # (nc, 3, 6) vertex of each entry
    slot = ((np.arange(3 * nc).reshape(nc, 3, 1) * 3 + vert) * 2 + ix % 2).ravel()
    C = np.zeros(nc * 18)                                                       # cell, row, vertex, x/y
    C[slot] = dat.ravel()
    C = C.reshape(nc, 3, 3, 2)
    # rows [d/dx on x, d/dy on y, (d/dy on x + d/dx on y)] of one gradient per vertex
    if not (np.array_equal(C[:, 2, :, 0], C[:, 1, :, 1]) and np.array_equal(C[:, 2, :, 1], C[:, 0, :, 0])
            and not np.any(C[:, 0, :, 1]) and not np.any(C[:, 1, :, 0]) and np.all(eq[0] | eq[1] | eq[2])
            and np.bincount(slot, minlength=C.size).max(initial=0) <= 1):
        raise InputError("strain operator B", "not [d/dx, d/dy, shear] rows of one gradient",
                         "the P1 strain form of rvehom.explicit")
    coef = np.stack([C[:, 0, :, 0], C[:, 1, :, 1]], axis=2).reshape(nc, 6)
    return nodes, coef


def _row_records(model) -> dict:
    """This rank's cells (model rows) as kernel records, vertices in a partition-independent
    order (by position): global reduced node, strain coefficients, vertex positions (m, from
    x0), area, density, law parameters, flags and state."""
    nodes, coef = _vertex_coefficients(model)
    nc, ops = model.nc, model.ops
    r0 = model.comm.exscan(model.n_own) or 0
    gl = np.concatenate([r0 + np.arange(model.n_own, dtype=np.int64), np.asarray(ops.vec.ghosts, np.int64)])
    dl = np.asarray(ops.dof_local)
    loc = np.stack([dl[2 * nodes + k] for k in range(2)], axis=2)                    # (nc, 3, 2)
    gd = gl[np.maximum(loc, 0)]
    if np.any(loc < 0) or np.any(gd[..., 0] % 2) or np.any(gd[..., 1] != gd[..., 0] + 1):
        raise InputError("bc", model.options.bc, "periodic",
                         "the compiled kernel needs both dofs of every node in the reduced space, paired")
    # vertex positions from the mesh geometry itself: dof coordinates are interpolated per cell and
    # differ in their last bits between partitions, which would change the order of ties
    geo = model.mesh.geometry
    X = geo.x[np.asarray(geo.dofmaps[0])[model.cells], :2] - np.asarray(model.x0, float)   # (nc, 3, 2)
    if nc and np.max(np.abs(X - np.asarray(ops.X)[nodes])) > 1e-9 * np.max(model.lengths):
        raise InputError("mesh geometry", "vertex order differs from the P1 dofmap", "a P1 (affine) mesh")
    order = vertex_order(X)
    pick = lambda a: np.take_along_axis(a, order.reshape(nc, 3, *([1] * (a.ndim - 2))), axis=1)  # noqa: E731
    gnode = pick(gd[..., 0] // 2)
    X, coef = pick(X), pick(coef.reshape(nc, 3, 2))
    area = np.asarray(model.cell_area, float)
    grad = coef[:, 1:, :].reshape(nc, 4) * (1.0 / area)[:, None]     # the numpy strain operator's values
    lawp, flags = law_arrays(model.law, model.state)
    rho = np.zeros(nc)
    for tag, mat in model.materials.items():
        rho[np.asarray(model.cell_tag) == tag] = mat.rho
    rec = {"gnode": gnode, "grad": grad, "X": X.reshape(nc, 6), "area": area, "rho": rho, "lawp": lawp,
           "flags": flags}
    rec.update({f"state.{k}": np.asarray(getattr(model.state, k), float) for k in STATE_FIELDS})
    return rec


def _exchange_ghost_cells(model, rec: dict) -> dict:
    """Append the other ranks' cells that touch this rank's owned reduced nodes (deterministic)."""
    comm = model.comm
    if comm.size == 1:
        return rec
    starts = np.array(comm.allgather((comm.exscan(model.n_own) or 0) // 2), np.int64)
    owner = np.searchsorted(starts, rec["gnode"], side="right") - 1
    send = [{k: v[np.any(owner == q, axis=1)] for k, v in rec.items()} if q != comm.rank else {}
            for q in range(comm.size)]
    got = comm.alltoall(send)
    return {k: np.concatenate([v] + [got[q][k] for q in range(comm.size) if q != comm.rank])
            for k, v in rec.items()}


def _morton_order(X: np.ndarray, lengths) -> np.ndarray:
    """A partition-independent order of cells (X (n, 6) vertex positions in canonical vertex
    order, m): Morton key of the centroid on a 2^20 grid, ties by centroid and vertex coordinates."""
    X = X.reshape(-1, 3, 2)
    cen = (X[:, 0] + X[:, 1] + X[:, 2]) / 3.0
    q = np.clip((cen / np.asarray(lengths, float) * 2 ** 20).astype(np.int64), 0, 2 ** 20 - 1)
    key = np.zeros(len(X), np.int64)
    for b in range(20):
        key |= ((q[:, 0] >> b) & 1) << (2 * b) | ((q[:, 1] >> b) & 1) << (2 * b + 1)
    order = np.argsort(key, kind="stable")
    if not np.any(key[order[1:]] == key[order[:-1]]):
        return order
    ties = [X[:, v, k] for v in (2, 1, 0) for k in (1, 0)]                    # cells in one grid box
    return np.lexsort((*ties, cen[:, 1], cen[:, 0], key))


def _local_slots(model, gnode: np.ndarray) -> np.ndarray:
    """Global reduced nodes -> local slots of the model's ghosted vectors; nodes not yet ghosted
    on this rank are added to them (collective: every rank calls this)."""
    n_own_n = model.n_own // 2
    r0n = (model.comm.exscan(model.n_own) or 0) // 2
    gh = np.asarray(model.ops.vec.ghosts, np.int64)
    if np.any(gh[0::2] % 2) or np.any(gh[1::2] != gh[0::2] + 1):
        raise InputError("reduced ghosts", "unpaired x/y dofs", "both dofs of every ghost node")
    off = (gnode < r0n) | (gnode >= r0n + n_own_n)
    new = np.setdiff1d(gnode[off], gh[0::2] // 2)
    model.ops.add_ghosts((2 * new[:, None] + np.arange(2)).ravel())       # collective
    gh = np.asarray(model.ops.vec.ghosts, np.int64)
    if np.any(gh[0::2] % 2) or np.any(gh[1::2] != gh[0::2] + 1):
        raise InputError("reduced ghosts", "unpaired x/y dofs", "both dofs of every ghost node")
    ghost_nodes = gh[0::2] // 2
    srt = np.argsort(ghost_nodes, kind="stable")
    slots = gnode - r0n
    slots[off] = n_own_n + srt[np.searchsorted(ghost_nodes[srt], gnode[off])]
    return slots


def _mark_last(slots: np.ndarray, flags: np.ndarray, n_own_n: int) -> None:
    """Set F_LAST<v> on the cell (in kernel order) that contributes last to each owned node."""
    flat = slots.ravel()
    uniq, first_rev = np.unique(flat[::-1], return_index=True)
    last = flat.size - 1 - first_rev
    keep = uniq < n_own_n
    if int(keep.sum()) != n_own_n:
        raise InputError("mesh", "reduced nodes without a cell", "every owned node in some cell")
    cell, v = np.divmod(last[keep], 3)
    np.bitwise_or.at(flags, cell, (F_LAST0 << v).astype(np.uint8))


def cells_from_model(model, assembly: str = "scatter") -> FusedCells:
    """The kernel's per-cell arrays for an ExplicitRVE with periodic cells: the rank's cells in
    row order ("scatter") or, with the ghost cells, in a partition-independent order
    ("deterministic"; collective, may add ghosts to the model's ghosted vectors)."""
    if assembly not in ASSEMBLIES:
        raise InputError("assembly", assembly, f"one of {ASSEMBLIES}")
    if model.options.bc != "periodic":
        raise InputError("bc", model.options.bc, "periodic", "the compiled kernel works on the periodic reduced space")
    rec = _row_records(model)
    nc = model.nc
    rows = np.arange(nc, dtype=np.int64)
    if assembly == "deterministic":
        rec = _exchange_ghost_cells(model, rec)
        rec["flags"][:nc] |= F_OWNED                         # this rank's cells come first
        order = _morton_order(rec["X"], model.lengths)
        rec = {k: v[order] for k, v in rec.items()}
        rows[order[order < nc]] = np.flatnonzero(order < nc)
    else:
        rec["flags"] |= F_OWNED
    slots = _local_slots(model, rec["gnode"])
    flags = np.ascontiguousarray(rec["flags"])
    n_own_n = model.n_own // 2
    _mark_last(slots, flags, n_own_n)
    lawp = np.ascontiguousarray(rec["lawp"])
    ptab, phase = phase_table(lawp)
    nodes = np.ascontiguousarray(slots, np.uint32).ravel()
    if nodes.size and int(nodes.max()) >= 2 ** 31:
        raise InputError("node slots", int(nodes.max()), "below 2^31 (uint32 dof indices)")
    return FusedCells(nodes=nodes, dofs=2 * nodes, grad=np.ascontiguousarray(rec["grad"]).ravel(),
                      area=np.ascontiguousarray(rec["area"]), phase=phase, ptab=ptab, lawp=lawp, flags=flags,
                      rho=rec["rho"], state={k: np.ascontiguousarray(rec[f"state.{k}"]) for k in STATE_FIELDS},
                      rows=rows, n_own_nodes=n_own_n, law_exp=model.law.tensile.law == "exponential",
                      comp=bool(model.law.has_compressive))


def deterministic_mass(cells: FusedCells) -> np.ndarray:
    """Lumped mass (kg/m) of the owned nodes, rho area / 3 per vertex summed in kernel order
    (the same order on any rank count)."""
    m = np.zeros(max(int(cells.nodes.max(initial=0)) + 1, cells.n_own_nodes))
    np.add.at(m, cells.nodes.astype(np.int64), np.repeat(cells.rho * cells.area / 3.0, 3))
    return m[: cells.n_own_nodes].copy()


# ---------------------------------------------------------------------------------------
# the compiled step of an ExplicitRVE

class PairRun:
    """One penalty pair contact on the compiled path: the integrator's nodal access (NodeAccess:
    idx, mask, X, uc, vc, aff_rate, f_int; uc, vc, f_int advanced in place from now on) and the
    contact's kernel state (`pc.kernel_state()`, None: this rank computes no pair). Contact node
    r is access row r (one contributor, whose part is the whole access list)."""

    def __init__(self, acc, pc):
        if pc is not None and (len(acc.parts) != 1 or acc.parts[0] != slice(0, acc.n)):
            raise InputError("force contributors", len(acc.parts), "one pair contact on the compiled path")
        self.pc = pc if (pc is not None and acc.n) else None
        c = np.ascontiguousarray
        acc.uc, acc.vc, acc.f_int = c(acc.uc, float), c(acc.vc, float), c(acc.f_int, float)
        self.acc = acc
        self.idx, self.mask, self.X, self.aff = (c(acc.idx, np.int64), c(acc.mask, float), c(acc.X, float),
                                                 c(acc.aff_rate, float))
        k = acc.n if self.pc is not None else 0
        self.scratch = tuple(np.zeros((k, 2)) for _ in range(3))
        if self.pc is None:
            self.idx = self.idx[:0]

    @property
    def k(self) -> int:
        """Access rows this rank computes (0: none)."""
        return int(self.idx.shape[0])

    def access(self, idx=None) -> tuple:
        """(idx, mask, X, uc, vc, aff, fint) for the kernels; idx: the indices to use (renumbered)."""
        a = self.acc
        return (self.idx if idx is None else idx, self.mask, self.X, a.uc, a.vc, self.aff, a.f_int)

    def state(self) -> tuple:
        """(pair arrays, acc) of the contact for this advance (see PenaltyContact.kernel_state)."""
        if self.pc is None:
            if not hasattr(self, "_none"):
                self._none = _tiny_pairs()[:2]          # typed placeholders, never computed
            return self._none
        return self.pc.kernel_state()

    def store(self, acc) -> None:
        if self.pc is not None:
            self.pc.kernel_store(acc)


def _MPI_LOR():
    """MPI.LOR (mpi4py imported only where a parallel run needs it)."""
    from mpi4py import MPI
    return MPI.LOR


class FusedStep:
    """The compiled explicit step of one ExplicitRVE (periodic cells), built for the model's
    current operators, law and law state (`valid_for` tells when the integrator must build a
    new one: remesh, new strength, restored state). "scatter" advances the model's own law
    state arrays; "deterministic" keeps the state of its extended cell set and copies a cell's
    history to the model's row whenever it grows (so nothing is copied per step). Both write
    the model's cell strain and stress on the last step of `advance`."""

    def __init__(self, model, assembly: str = "scatter"):
        if not available():
            raise InputError("kernel", "compiled", "numpy", _STATUS["reason"])
        self.assembly = assembly
        self._ops, self._law, self._state = model.ops, model.law, model.state
        self.cells = c = cells_from_model(model, assembly)
        self.parallel = model.comm.size > 1
        self.st_model = state_tuple({k: getattr(model.state, k) for k in STATE_FIELDS})
        self.row_of = np.full(c.n, -1, np.int64)                 # kernel cell -> model row (-1: ghost cell)
        self.row_of[c.rows] = np.arange(model.nc)
        self.mirror = assembly == "deterministic"
        if self.mirror:
            self.m = deterministic_mass(c)
            self.st = state_tuple(c.state)
        else:
            m_r = np.asarray(model.ops.m_r, float)
            if not np.array_equal(m_r[0::2], m_r[1::2]):
                raise InputError("reduced mass", "x and y differ", "one lumped mass per node")
            self.m = m_r[0::2].copy()
            self.st = self.st_model
        self.eps, self.sig = model.eps, model.sig
        self.inv_m = 1.0 / self.m
        self._E = np.zeros(3)
        self.perm = None
        if self.mirror and not self.parallel:
            self._renumber()

    def _renumber(self) -> None:
        """One rank, deterministic order: the kernel's own node numbering, by first visit in its
        cell order (the model's numbering follows DOLFINx's cell order, not the Morton one: its
        node indices jump by ~sqrt(n) between consecutive cells). The sums per node do not change."""
        c = self.cells
        uniq, first = np.unique(c.nodes, return_index=True)
        self.perm = uniq[np.argsort(first, kind="stable")].astype(np.int64)   # new slot -> model slot
        inv = np.empty(self.perm.size, np.int64)
        inv[self.perm] = np.arange(self.perm.size)
        self.k_inv = inv
        self.k_nodes = np.ascontiguousarray(inv[c.nodes], np.uint32)
        self.k_dofs = 2 * self.k_nodes
        self.k_m = self.m[self.perm]
        self.k_inv_m = 1.0 / self.k_m

    def valid_for(self, model) -> bool:
        """True while the model's operators, law, law state and cell arrays are the ones this was built for."""
        return (self._ops is model.ops and self._law is model.law and self._state is model.state
                and self.eps is model.eps and self.sig is model.sig)

    def advance(self, model, n: int, v, v_prev, dt_prev, contributors=None, pairs: PairRun | None = None,
                watch=None):
        """n steps of the model (its t, nstep, ledger, u; v, v_prev, dt_prev passed and returned:
        (v, v_prev, dt_prev)). contributors: (add_forces(E) -> affine power W/m, record_work(dt,
        dtm)) of the model's nodal-access force contributors (numpy), or None; pairs: one pair
        contact computed by the compiled kernels instead (PairRun); watch: (every, residual,
        skip per model row): stop after the first step that makes nstep a multiple of
        every where an unskipped damaged cell has failed (watch_hit; self.hit tells). Call
        sync(model) before the model's law state or cell fields are read. On several ranks the
        watch is collective (an allreduce at each check)."""
        self.hit = False
        wspec = self._watch_args(watch)
        if pairs is not None:
            arrays, pacc = pairs.state()
            try:
                return self._advance(model, n, v, v_prev, dt_prev, None, (pairs, arrays, pacc), wspec)
            finally:
                pairs.store(pacc)
        return self._advance(model, n, v, v_prev, dt_prev, contributors, None, wspec)

    def _watch_args(self, watch) -> tuple:
        """(every, skip in kernel order (uint8), residual) of a watch (every 0: none)."""
        if watch is None:
            return 0, self._no_skip(), 1.0
        every, residual, skip_rows = watch
        key = getattr(self, "_skip_key", None)
        if key is None or key[0] is not skip_rows:
            k = np.ones(self.cells.n, np.uint8)
            k[self.cells.rows] = np.asarray(skip_rows, bool)
            self._skip_key = (skip_rows, k)
        return int(every), self._skip_key[1], float(residual)

    def _no_skip(self) -> np.ndarray:
        if not hasattr(self, "_skip0"):
            self._skip0 = np.ones(self.cells.n, np.uint8)
        return self._skip0

    def _advance(self, model, n, v, v_prev, dt_prev, contributors, pairs, wspec=None):
        c, vec = self.cells, model.ops.vec
        alpha, led = float(model.options.damping), model.ledger
        wspec = wspec or (0, self._no_skip(), 1.0)
        n0 = model.nstep
        if pairs is not None and pairs[0].k == 0 and not self.parallel:
            pairs = None                  # no pair on this (only) rank: the contact-free loop
        if not self.parallel and contributors is None and pairs is not None:
            pr, arrays, pacc = pairs
            if self.perm is not None:
                P = self.perm
                U, Va, Vb = (a.reshape(-1, 2) for a in (vec.u, v, v_prev))
                u, va, vb = (a[P].ravel() for a in (U, Va, Vb))
                f, dofs, inv_m, m = np.zeros_like(u), self.k_dofs, self.k_inv_m, self.k_m
                idx = 2 * self.k_inv[pr.idx // 2] + pr.idx % 2
            else:
                u, f, va, vb, dofs, inv_m, m, idx = vec.u, vec.f, v, v_prev, c.dofs, self.inv_m, self.m, None
                f.fill(0.0)
            res = run_steps_contact(int(n), model.t, model.dt, -1.0 if dt_prev is None else dt_prev, led.W_int,
                                    led.P_prev, model.nstep, led.contact, self._E, model.Edot, u, f, dofs, c.grad,
                                    c.area, c.phase, c.ptab, c.lawp, self.st, c.flags, c.law_exp, c.comp,
                                    self.row_of, self.st_model, self.mirror, self.eps, self.sig, va, vb, inv_m, m,
                                    alpha, *pr.access(idx), *pr.scratch, *arrays, pacc, *wspec)
            if self.perm is not None:
                U[P], Va[P], Vb[P] = u.reshape(-1, 2), va.reshape(-1, 2), vb.reshape(-1, 2)
            model.t, led.W_int, led.P_prev, dd, model.nstep, led.contact, self.hit = res
            led.damping += dd
            done = model.nstep - n0
            if done % 2:
                v, v_prev = v_prev, v
            dt_prev = model.dt if done else dt_prev
        elif not self.parallel and contributors is None:
            if self.perm is not None:              # the kernel's own numbering: permuted copies in and out
                P = self.perm
                U, Va, Vb = (a.reshape(-1, 2) for a in (vec.u, v, v_prev))
                u, va, vb = (a[P].ravel() for a in (U, Va, Vb))
                f, dofs, inv_m, m = np.zeros_like(u), self.k_dofs, self.k_inv_m, self.k_m
            else:
                u, f, va, vb, dofs, inv_m, m = vec.u, vec.f, v, v_prev, c.dofs, self.inv_m, self.m
            res = run_steps(int(n), model.t, model.dt, -1.0 if dt_prev is None else dt_prev, led.W_int,
                            led.P_prev, model.nstep, self._E, model.Edot, u, f, dofs, c.grad, c.area,
                            c.phase, c.ptab, c.lawp, self.st, c.flags, c.law_exp, c.comp, self.row_of, self.st_model,
                            self.mirror, self.eps, self.sig, va, vb, inv_m, m, alpha, FUSE_MOVE, *wspec)
            if self.perm is not None:
                U[P], Va[P], Vb[P] = u.reshape(-1, 2), va.reshape(-1, 2), vb.reshape(-1, 2)
            model.t, led.W_int, led.P_prev, dd, model.nstep, self.hit = res
            led.damping += dd
            done = model.nstep - n0
            if done % 2:
                v, v_prev = v_prev, v
            dt_prev = model.dt if done else dt_prev
        else:
            every, skip, residual = wspec
            for i in range(int(n)):
                wat = every > 0 and (model.nstep + 1) % every == 0
                v, v_prev, dt_prev = self._one_step(model, v, v_prev, dt_prev, contributors, i == n - 1 or wat,
                                                    pairs)
                if wat:
                    hit = watch_hit(self.st, c.lawp, c.flags, skip, c.law_exp, residual)
                    if self.parallel:                # every rank stops at the same step
                        hit = model.comm.allreduce(bool(hit), op=_MPI_LOR())
                    if hit:
                        self.hit = True
                        break
        return v, v_prev, dt_prev

    def _one_step(self, model, v, v_prev, dt_prev, contributors, store, pairs=None):
        """One step with ghost exchange and/or contributors (nodal update in a pass of its own)."""
        c, vec = self.cells, model.ops.vec
        dt = model.dt
        dtm = dt if dt_prev is None else 0.5 * (dt + dt_prev)
        E = model.Edot * model.t
        vec.f.fill(0.0)
        P, _ = fused_step(E, model.Edot, vec.u, vec.f, c.dofs, c.grad, c.area, c.phase, c.ptab, c.lawp, self.st,
                          c.flags, c.law_exp, c.comp, self.row_of, self.st_model, self.mirror, self.eps, self.sig,
                          store, False, v, v_prev, self.inv_m, self.m, dt, dtm, 0.0)
        if self.assembly == "deterministic":
            vec.f[model.n_own:] = 0.0        # ghost rows hold partial sums: owned rows are complete
        if contributors is not None:
            P += contributors[0](E)
        elif pairs is not None and pairs[0].k:
            pr, arrays, pacc = pairs
            P += access_forces(E, vec.f, *pr.access(), *pr.scratch, *arrays, pacc, model.Edot)
        if self.assembly == "scatter" or contributors is not None or pairs is not None:
            vec.reverse_add("f")
        model.ledger.add_power(P, dt_prev if model.nstep > 0 else None)
        model.ledger.damping += move_nodes(vec.f, self.inv_m, self.m, v, v_prev, vec.u, dt, dtm,
                                           float(model.options.damping))
        vec.forward("u")
        if contributors is not None:
            contributors[1](dt, dtm)
        elif pairs is not None and pairs[0].k:
            pr = pairs[0]
            idx, mask, _, uc, vc, aff, fint = pr.access()
            model.ledger.contact += access_work(vec.u, idx, mask, uc, vc, fint, aff, dt, dtm)
        model.t += dt
        model.nstep += 1
        return v_prev, v, dt

    def failed(self, model, residual: float) -> np.ndarray:
        """CellLaw.failed of the model's rows (its law state), on the damaged cells only."""
        out = np.zeros(model.nc, bool)
        failed_rows(np.asarray(model.state.damaged, np.int64), self.cells.rows, model.state.kappa, self.cells.lawp,
                    self.cells.law_exp, float(residual), out)
        return out

    def sync(self, model) -> None:
        """The model's index lists of damaged and crushed cells after advance (its law state
        arrays and cell fields are written by the kernel itself)."""
        st = model.state
        # damage never decreases within a FusedStep's life: the lists change only when the counts do
        nd, nc = count_positive(st.omega), count_positive(st.omega_c)
        if nd != len(st.damaged):
            st.damaged = np.flatnonzero(st.omega > 0)
        if nc != len(st.crushed):
            st.crushed = np.flatnonzero(st.omega_c > 0)
