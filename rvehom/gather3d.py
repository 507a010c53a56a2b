"""Compiled strain and force passes of the 3D explicit step (numba): the two CSR mat-vecs of the
numpy path (eps = E + B_r u / V, f = B_r^T sigma) done per tetrahedron from its 12 reduced dofs
and its 4 scaled shape-function gradients. SI units.

The 3D numpy step spends ~60 % of its time in those two scipy mat-vecs: a row of the strain
operator carries its own column indices and values (18-36 non-zeros per tetrahedron and
operator, ~0.25-0.45 kB read per cell and mat-vec), while a tetrahedron is fully described by
12 dof indices and 12 numbers V dN_a/dx_j (0.14 kB), read once for the strain and once for the
force. The effective stress C eps and the law's Gershgorin screen are compiled too (`stress_pass`,
the same operations as rvehom.laws.crack3d); the cells the screen selects and the damaged ones go
through the numpy law (`CellLaw3D.update_candidates`).

The per-cell arrays are read from the model's own operator S (area x strain, component-major
rows, Voigt [11, 22, 33, 23, 13, 12], engineering shears): g[c, a, j] is the e_jj row's entry at
vertex a's dof j, and the whole of S is rebuilt from (dofs, g) and compared with it before the
passes are used (relative 1e-13; else the numpy path runs, with the reason in `reason`). The sums
differ from scipy's only in their order (round-off). Used by rvehom.explicit.integrator for 3D
cells with `kernel` auto or compiled when numba runs here (rvehom.fused.available).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .fused import _jit, available

#: largest relative difference between the model's S and the one rebuilt from (dofs, g)
MATCH_TOL = 1e-13


@_jit
def strain_pass(nodes, g, inv_area, u, E, eps):
    """eps[k, c] = E[k] + (B u)_k / V_c for every tetrahedron c (Voigt, engineering shears); nodes:
    the reduced node of each vertex (its dofs 3 node + i)."""
    nc = nodes.shape[0]
    for c in range(nc):
        exx = 0.0
        eyy = 0.0
        ezz = 0.0
        gyz = 0.0
        gxz = 0.0
        gxy = 0.0
        for a in range(4):
            d = 3 * nodes[c, a]
            ux = u[d]
            uy = u[d + 1]
            uz = u[d + 2]
            gx = g[c, a, 0]
            gy = g[c, a, 1]
            gz = g[c, a, 2]
            exx += gx * ux
            eyy += gy * uy
            ezz += gz * uz
            gyz += gz * uy + gy * uz
            gxz += gz * ux + gx * uz
            gxy += gy * ux + gx * uy
        ia = inv_area[c]
        eps[0, c] = E[0] + exx * ia
        eps[1, c] = E[1] + eyy * ia
        eps[2, c] = E[2] + ezz * ia
        eps[3, c] = E[3] + gyz * ia
        eps[4, c] = E[4] + gxz * ia
        eps[5, c] = E[5] + gxy * ia


@_jit
def stress_pass(eps, lam, mu, thr_lo, sig, cand):
    """sig = C eps (isotropic, per cell; the same operations as CellLaw3D.effective) and the cells
    whose Gershgorin bound of s1 reaches thr_lo (as CellLaw3D.update) into cand; returns their count."""
    nc = eps.shape[1]
    m = 0
    for c in range(nc):
        la = lam[c]
        tm = 2.0 * mu[c]
        tr = eps[0, c] + eps[1, c] + eps[2, c]
        s0 = la * tr + tm * eps[0, c]
        s1 = la * tr + tm * eps[1, c]
        s2 = la * tr + tm * eps[2, c]
        s3 = mu[c] * eps[3, c]
        s4 = mu[c] * eps[4, c]
        s5 = mu[c] * eps[5, c]
        sig[0, c] = s0
        sig[1, c] = s1
        sig[2, c] = s2
        sig[3, c] = s3
        sig[4, c] = s4
        sig[5, c] = s5
        ax = abs(s3)
        ay = abs(s4)
        az = abs(s5)
        b = max(max(s0 + ay + az, s1 + ax + az), s2 + ax + ay)
        if b >= thr_lo[c]:
            cand[m] = c
            m += 1
    return m


@_jit
def force_pass(nodes, g, sig, f):
    """f += B^T sigma (per tetrahedron: V dN_a/dx_j times the stress, into its 12 dofs)."""
    nc = nodes.shape[0]
    for c in range(nc):
        sxx = sig[0, c]
        syy = sig[1, c]
        szz = sig[2, c]
        syz = sig[3, c]
        sxz = sig[4, c]
        sxy = sig[5, c]
        for a in range(4):
            gx = g[c, a, 0]
            gy = g[c, a, 1]
            gz = g[c, a, 2]
            d = 3 * nodes[c, a]
            f[d] += gx * sxx + gy * sxy + gz * sxz
            f[d + 1] += gy * syy + gx * sxy + gz * syz
            f[d + 2] += gz * szz + gx * sxz + gy * syz


def rebuilt_operator(dofs: np.ndarray, g: np.ndarray, n_ext: int) -> sp.csr_matrix:
    """The operator S (6 nc x n_ext, component-major rows) that (dofs, g) describe."""
    nc = dofs.shape[0]
    rows, cols, vals = [], [], []
    c = np.arange(nc)
    # (row component k, dof component i, gradient component j) of every entry of B
    terms = ((0, 0, 0), (1, 1, 1), (2, 2, 2), (3, 1, 2), (3, 2, 1), (4, 0, 2), (4, 2, 0), (5, 0, 1), (5, 1, 0))
    for a in range(4):
        for k, i, j in terms:
            rows.append(k * nc + c)
            cols.append(dofs[:, 3 * a + i])
            vals.append(g[:, a, j])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(6 * nc, n_ext))


class Gather3D:
    """The per-tetrahedron arrays of a 3D model's strain operator and the two compiled passes."""

    def __init__(self, dofs: np.ndarray, g: np.ndarray, inv_area: np.ndarray):
        self.dofs = np.ascontiguousarray(dofs, dtype=np.int64)
        self.nodes = np.ascontiguousarray(self.dofs[:, ::3] // 3, dtype=np.int32)   # 16 B per cell
        self._cand = np.empty(self.nodes.shape[0], dtype=np.int64)                 # stress: screened cells
        self.g = np.ascontiguousarray(g, dtype=float)
        self.inv_area = np.ascontiguousarray(inv_area, dtype=float)

    @classmethod
    def build(cls, ops) -> tuple["Gather3D | None", str]:
        """(Gather3D, "") for a 3D model's operators `ops` (rvehom.explicit.operators), or (None,
        why) when numba does not run here or the operator is not the one of P1 tetrahedra."""
        if not available():
            return None, "numba unavailable"
        if ops.dim != 3:
            return None, "not a 3D cell"
        nc = ops.nc
        node = np.asarray(ops.V.dofmap.list[ops.cells], dtype=np.int64)      # (nc, 4) local nodes
        if node.shape != (nc, 4) or ops.V.dofmap.bs != 3:
            return None, "not P1 tetrahedra"
        full = (3 * node[:, :, None] + np.arange(3)[None, None, :]).reshape(nc, 12)
        dofs = np.asarray(ops.dof_local, dtype=np.int64)[full]
        if (dofs < 0).any():
            return None, "fixed dofs (non-periodic kind)"
        blocked = (dofs[:, ::3] % 3 == 0).all() and \
            (dofs.reshape(nc, 4, 3) == dofs[:, ::3, None] + np.arange(3)[None, None, :]).all()
        if not blocked:
            return None, "reduced dofs not in node triples"
        if dofs.max(initial=0) >= 2 ** 31:
            return None, "more than 2^31 local dofs"
        if (np.sort(dofs, axis=1)[:, 1:] == np.sort(dofs, axis=1)[:, :-1]).any():
            return None, "a tetrahedron with two vertices on one reduced node"
        S = ops.S.tocsr()
        g = np.zeros((nc, 4, 3))
        for j in range(3):                                  # g[c, a, j]: row e_jj at vertex a's dof j
            blk = S[j * nc:(j + 1) * nc].tocoo()
            c, col, v = blk.row, blk.col, blk.data
            hit = dofs[c][:, j::3] == col[:, None]          # (nnz, 4): which vertex's dof j
            ok = hit.any(axis=1)
            if not ok[v != 0].all():
                return None, "the e_jj rows reach dofs outside their cell"
            a = np.argmax(hit, axis=1)
            g[c[ok], a[ok], j] += v[ok]
        R = rebuilt_operator(dofs, g, S.shape[1])
        scale = float(np.abs(S.data).max()) if S.nnz else 1.0
        diff = abs(R - S)
        if diff.nnz and float(diff.max()) > MATCH_TOL * scale:
            return None, f"the rebuilt operator differs from the model's by {float(diff.max()) / scale:.2e}"
        return cls(dofs, g, ops.inv_area), ""

    def strain(self, u: np.ndarray, E: np.ndarray, eps: np.ndarray) -> None:
        """eps (6, nc) = E + B u / V, in place."""
        strain_pass(self.nodes, self.g, self.inv_area, u, np.ascontiguousarray(E, dtype=float), eps)

    def stress(self, eps: np.ndarray, lam: np.ndarray, mu: np.ndarray, thr_lo: np.ndarray,
               sig: np.ndarray) -> np.ndarray:
        """sig (6, nc) = C eps in place; returns the cells whose s1 bound reaches thr_lo."""
        m = stress_pass(eps, lam, mu, thr_lo, sig, self._cand)
        return self._cand[:m].copy()

    def force(self, sig: np.ndarray, f: np.ndarray) -> None:
        """f += B^T sig (sig (6, nc)), in place."""
        force_pass(self.nodes, self.g, sig, f)
