"""The stable central-difference step of the reduced lumped-mass system. SI units.

dt_crit = 2/omega_max, omega_max^2 the largest eigenvalue of M_r^-1 (K_r + K_c) (undamaged law;
K_c the linear stiffness of the force contributors that offer one, e.g. the penalty contact
springs; the others add their omega^2 bound) by power iteration on the operator, from a
deterministic start vector (a function of the periodic-invariant position of each dof, so the
same on any number of ranks) or, after a remesh, from the previous eigenvector carried to the
new nodes (stopped when the Rayleigh quotient changes by less than a relative tolerance); an
element bound max_e lambda(K_e, M_e) (+ every contributor's bound) >= omega_max^2 is reported
beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from .operators import ReducedOperators


@dataclass(frozen=True)
class StableStep:
    """Largest eigenvalues (1/s^2) and the critical steps (s) they give."""

    lambda_K: float          # power iteration on M_r^-1 (K_r + K_c of the coupled contributors)
    lambda_elem: float       # element bound
    extra: float             # omega^2 bounds of the contributors not in the iteration
    extra_bound: float | None = None   # every contributor's omega^2 bound (None: extra)
    iterations: int = 0      # power iterations done
    vector: np.ndarray | None = None   # the last M-normalised iterate of the bulk (owned reduced dofs)
    lambda_bulk: float | None = None   # the cells alone, M_r^-1 K_r (None: lambda_K)

    @property
    def dt_crit_bulk(self) -> float:
        """2 / sqrt(lambda_bulk), s: the cells' own critical step (no contributor)."""
        return 2.0 / math.sqrt(self.lambda_K if self.lambda_bulk is None else self.lambda_bulk)

    @property
    def dt_crit(self) -> float:
        """2 / sqrt(lambda_K + extra), s."""
        return 2.0 / math.sqrt(self.lambda_K + self.extra)

    @property
    def dt_crit_element(self) -> float:
        """2 / sqrt(lambda_elem + every contributor's bound), s (a lower bound of dt_crit)."""
        return 2.0 / math.sqrt(self.lambda_elem + (self.extra if self.extra_bound is None else self.extra_bound))


def _start_vector(ops: ReducedOperators) -> np.ndarray:
    """Deterministic start vector on the owned reduced dofs, identical on any partition."""
    x = np.zeros((ops.n_own,))
    own = (ops.dof_local >= 0) & (ops.dof_local < ops.n_own)
    d = ops.dim
    if ops.pm is not None:             # only the independent node of each periodic class
        own &= ~np.repeat(np.asarray(ops.pm.is_slave, bool)[: ops.n_nodes_local], d)
    Xd = np.repeat(ops.X, d, axis=0)
    # integer hash of the rounded position: identical on any partition (coordinates may differ
    # in their last bits between partitions, so no smooth-but-steep hash)
    q = np.rint(np.mod(Xd / ops.lengths, 1.0) * 2 ** 20).astype(np.int64) % (2 ** 20)
    comp = np.tile(np.arange(d, dtype=np.int64), ops.n_nodes_local)
    hsh = (q[:, 0] * 73856093) ^ (q[:, 1] * 19349663) ^ (comp * 83492791)
    if d == 3:
        hsh ^= q[:, 2] * 50331653
    val = (hsh % 10007) / 10007.0
    x[ops.dof_local[own]] = val[own] - 0.5
    return x


def apply_K(ops: ReducedOperators, x: np.ndarray, effective) -> np.ndarray:
    """K_r x for owned reduced x with the undamaged stress effective(eps (n,3)) (N/m per m);
    uses the operators' u and f buffers."""
    vec = ops.vec
    vec.u[: ops.n_own] = x
    vec.forward("u")
    e = (ops.S @ vec.u).reshape(ops.nv, ops.nc) * ops.inv_area
    s = np.ascontiguousarray(effective(e.T).T)
    vec.f[:] = ops.ST @ s.ravel()
    vec.reverse_add("f")
    return vec.f[: ops.n_own].copy()


def power_lambda(ops: ReducedOperators, effective, iters: int, couple=None, x0=None, rtol: float = 0.0,
                 full: bool = False, min_iter: int = 1):
    """Largest eigenvalue of M_r^-1 (K_r + K_c) by power iteration (1/s^2); the u/f buffers are
    restored. couple(x) -> K_c x (owned reduced, collective) or None; x0: start vector (owned
    reduced; None: the deterministic one); rtol > 0: stop once the Rayleigh quotient changed by
    less than rtol (relative) in one iteration (it only grows), after min_iter iterations. full: (lambda, iterations, the
    last M-normalised iterate) instead of lambda."""
    comm = ops.comm
    x = _start_vector(ops) if x0 is None else np.array(x0, float)
    lam = 0.0
    saved = ops.vec.u.copy()
    xn, it = x, 0
    for it in range(1, iters + 1):
        nrm = math.sqrt(comm.allreduce(float(np.dot(x * ops.m_r, x))))
        if nrm == 0:
            break
        xn = x / nrm
        y = apply_K(ops, xn, effective)
        if couple is not None:
            y += couple(xn)
        new = comm.allreduce(float(np.dot(xn, y)))   # x^T K x with x^T M x = 1
        done = rtol > 0 and it > max(1, min_iter) and abs(new - lam) <= rtol * abs(new)
        lam = new
        if done:
            break
        x = y * ops.inv_m
    ops.vec.u[:] = saved          # the operator applications used the state buffers
    ops.vec.f[:] = 0.0
    return (lam, it, xn) if full else lam


def element_bound(ops: ReducedOperators, C: np.ndarray, rho: np.ndarray) -> float:
    """max over cells of lambda_max(K_e, M_e) (lumped), an upper bound of omega_max^2 (1/s^2);
    C: Voigt stiffness per cell row (n, nv, nv), Pa; rho (kg/m^3) per cell row."""
    nn = ops.dim + 1                       # nodes of a simplex
    _, _, data = ops.B.getValuesCSR()      # full B: nn*dim entries per row, rows nv*cell + comp
    d = np.asarray(data).reshape(ops.nc, ops.nv, nn * ops.dim) * ops.inv_area[:, None, None]
    Ke = np.einsum("cki,ckl,clj->cij", d, C, d) * ops.cell_area[:, None, None]
    me = rho * ops.cell_area / nn
    lmax = np.linalg.eigvalsh(Ke)[:, -1] / me if ops.nc else np.zeros(0)
    return ops.comm.allreduce(float(lmax.max()) if lmax.size else 0.0, op=MPI.MAX)


def stable_step(ops: ReducedOperators, effective, C, rho, extra: float, iters: int, couple=None,
                extra_bound: float | None = None, x0=None, rtol: float = 0.0, min_iter: int = 1,
                lambda_elem: float | None = None) -> StableStep:
    """The critical steps of the operators with the undamaged law, the coupled contributors'
    stiffness (couple) and extra omega^2 (1/s^2); lambda_elem: a known element bound (the same
    cells: a remesh only duplicates nodes), else computed."""
    lam, it, x = power_lambda(ops, effective, iters, couple, x0, rtol, full=True, min_iter=min_iter)
    le = element_bound(ops, C, rho) if lambda_elem is None else float(lambda_elem)
    return StableStep(lam, le, float(extra), None if extra_bound is None else float(extra_bound), it, x,
                      None if couple is not None else lam)
