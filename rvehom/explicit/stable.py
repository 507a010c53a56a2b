"""The stable central-difference step of the reduced lumped-mass system. SI units.

dt_crit = 2/omega_max, omega_max^2 the largest eigenvalue of M_r^-1 K_r (undamaged law, plus
the contributors' stiffness bounds) by power iteration on the operator, from a deterministic
start vector (a function of the periodic-invariant position of each dof, so the same on any
number of ranks); an element bound max_e lambda(K_e, M_e) >= omega_max^2 is reported beside it.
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

    lambda_K: float          # power iteration on M_r^-1 K_r
    lambda_elem: float       # element bound
    extra: float             # contributors' omega^2 bounds

    @property
    def dt_crit(self) -> float:
        """2 / sqrt(lambda_K + extra), s."""
        return 2.0 / math.sqrt(self.lambda_K + self.extra)

    @property
    def dt_crit_element(self) -> float:
        """2 / sqrt(lambda_elem + extra), s (a lower bound of dt_crit)."""
        return 2.0 / math.sqrt(self.lambda_elem + self.extra)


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


def power_lambda(ops: ReducedOperators, effective, iters: int) -> float:
    """Largest eigenvalue of M_r^-1 K_r by power iteration (1/s^2); the u/f buffers are restored."""
    comm = ops.comm
    x = _start_vector(ops)
    lam = 0.0
    saved = ops.vec.u.copy()
    for _ in range(iters):
        nrm = math.sqrt(comm.allreduce(float(np.dot(x * ops.m_r, x))))
        if nrm == 0:
            break
        x = x / nrm
        y = apply_K(ops, x, effective)
        lam = comm.allreduce(float(np.dot(x, y)))   # x^T K x with x^T M x = 1
        x = y * ops.inv_m
    ops.vec.u[:] = saved          # the operator applications used the state buffers
    ops.vec.f[:] = 0.0
    return lam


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


def stable_step(ops: ReducedOperators, effective, C, rho, extra: float, iters: int) -> StableStep:
    """The critical steps of the operators with the undamaged law and extra omega^2 (1/s^2)."""
    return StableStep(power_lambda(ops, effective, iters), element_bound(ops, C, rho), float(extra))
