"""Force-assembly layouts of the explicit step against each other, on one core (issue 12).

    python bench/explicit_layouts.py [--n 200] [--repeat 2] [--json bench/explicit_layouts.json]

A structured box of 2 n^2 P1 triangles (80k cells at n = 200, ceramic moduli), three numba
loops over the same data, fastest of 30 calls each:
  cell pass      the fused kernel's elastic core (rvehom/fused.py): per cell, gather the 3 nodes'
                 u, strain, C eps, the tensile bound check, force area B^T sigma scattered into
                 the 3 nodes (6 read-modify-writes), the power sum;
  node-block K u the assembled stiffness as 2x2 blocks per node pair (block CSR, ~7 per node):
                 per node, gather its neighbours' u, f = sum K_ij u_j (no scatter, one store
                 per dof; the elastic force without any cell state);
  gather+check   the cell pass without the force: gathers, strain, stress, bound check.
Times in ns per cell (node-block: its pass over the nodes divided by the cells). The forces of
the first two agree to round-off (force_max_rel_difference). The rows say whether a layout
without the per-cell scatter could reach issue 12's 6.7 ns per cell for the whole step.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numba  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from rvehom.provenance import machine_info, write_json  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--n", type=int, default=200)
p.add_argument("--repeat", type=int, default=2)
p.add_argument("--json", default=str(ROOT / "bench" / "explicit_layouts.json"))
args = p.parse_args()
load0 = os.getloadavg()[0]
n = args.n; L = 0.02
x = np.linspace(0, L, n + 1); X, Y = np.meshgrid(x, x); coords = np.c_[X.ravel(), Y.ravel()]
j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij"); a = (j * (n + 1) + i).ravel()
b, c, d = a + 1, a + n + 2, a + n + 1
cells = np.stack([np.c_[a, b, c], np.c_[a, c, d]], axis=1).reshape(-1, 3)
nc, nn = len(cells), len(coords)
E, nu = 304e9, 0.21; lam = E*nu/((1+nu)*(1-2*nu)); mu = E/(2*(1+nu)); M = lam + 2*mu
P = coords[cells]
area = 0.5*np.abs((P[:,1,0]-P[:,0,0])*(P[:,2,1]-P[:,0,1]) - (P[:,2,0]-P[:,0,0])*(P[:,1,1]-P[:,0,1]))
# gradients of N1, N2 (N0 = -sum)
def grads(p):
    J = np.array([[p[1,0]-p[0,0], p[2,0]-p[0,0]],[p[1,1]-p[0,1], p[2,1]-p[0,1]]])
    Ji = np.linalg.inv(J)  # dxi/dx
    return Ji  # rows: xi, eta ; cols: x, y
G = np.array([grads(p) for p in P])  # (nc,2,2): grad N1 = G[:,0,:], grad N2 = G[:,1,:]
grad = np.c_[G[:,0,0], G[:,0,1], G[:,1,0], G[:,1,1]].ravel().copy()
dofs = (2*cells).astype(np.uint32).ravel().copy()
thr = np.full(nc, 2.5e8)
# assembled K (2x2 blocks)
B = np.zeros((nc, 3, 6))
gN = np.stack([-(G[:,0,:]+G[:,1,:]), G[:,0,:], G[:,1,:]], axis=1)  # (nc,3,2)
for v in range(3):
    B[:, 0, 2*v] = gN[:, v, 0]; B[:, 1, 2*v+1] = gN[:, v, 1]
    B[:, 2, 2*v] = gN[:, v, 1]; B[:, 2, 2*v+1] = gN[:, v, 0]
C = np.array([[M, lam, 0], [lam, M, 0], [0, 0, mu]])
Ke = np.einsum("cji,jk,ckl,c->cil", B, C, B, area)
gd = np.stack([2*cells[:, v//2] + v % 2 for v in range(6)], axis=1)
rows = np.repeat(gd, 6, axis=1).ravel(); cols = np.tile(gd, (1, 6)).ravel()
K = sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(2*nn, 2*nn)); K.sum_duplicates()
Kb = sp.bsr_matrix(K, blocksize=(2, 2)); Kb.sort_indices()
bptr, bind, bdat = Kb.indptr.astype(np.int64), Kb.indices.astype(np.int32), Kb.data.copy()

@numba.njit(cache=False, error_model="numpy")
def cellpass(u, f, dofs, grad, area, thr, M, lam, mu, E0, E1, E2):
    p = 0.0; hot = 0
    for c in range(area.shape[0]):
        i0, i1, i2 = dofs[3*c], dofs[3*c+1], dofs[3*c+2]
        g1x, g1y, g2x, g2y = grad[4*c], grad[4*c+1], grad[4*c+2], grad[4*c+3]
        d1x, d1y = u[i1]-u[i0], u[i1+1]-u[i0+1]
        d2x, d2y = u[i2]-u[i0], u[i2+1]-u[i0+1]
        e11 = E0 + (g1x*d1x + g2x*d2x); e22 = E1 + (g1y*d1y + g2y*d2y)
        g = E2 + ((g1y*d1x + g2y*d2x) + (g1x*d1y + g2x*d2y))
        s11 = M*e11 + lam*e22; s22 = lam*e11 + M*e22; s12 = mu*g
        if max(s11, s22) + abs(s12) >= thr[c]:
            hot += 1
        a = area[c]; t11, t22, t12 = a*s11, a*s22, a*s12
        f1x, f1y = g1x*t11 + g1y*t12, g1y*t22 + g1x*t12
        f2x, f2y = g2x*t11 + g2y*t12, g2y*t22 + g2x*t12
        f[i1] += f1x; f[i1+1] += f1y; f[i2] += f2x; f[i2+1] += f2y
        f[i0] -= f1x + f2x; f[i0+1] -= f1y + f2y
        p += t11
    return p, hot

@numba.njit(cache=False, error_model="numpy")
def nodepass(u, f, bptr, bind, bdat):
    for i in range(bptr.shape[0]-1):
        fx = 0.0; fy = 0.0
        for k in range(bptr[i], bptr[i+1]):
            jj = 2*bind[k]; ux = u[jj]; uy = u[jj+1]
            fx += bdat[k,0,0]*ux + bdat[k,0,1]*uy
            fy += bdat[k,1,0]*ux + bdat[k,1,1]*uy
        f[2*i] = fx; f[2*i+1] = fy

# the same strain and check lines as cellpass, written out again on purpose: a shared inlined helper
# changed numba's code for cellpass (11.7-12.0 instead of 10.7-10.9 ns per cell in one idle run)
@numba.njit(cache=False, error_model="numpy")
def checkpass(u, dofs, grad, thr, M, lam, mu, E0, E1, E2):
    hot = 0
    for c in range(thr.shape[0]):
        i0, i1, i2 = dofs[3*c], dofs[3*c+1], dofs[3*c+2]
        g1x, g1y, g2x, g2y = grad[4*c], grad[4*c+1], grad[4*c+2], grad[4*c+3]
        d1x, d1y = u[i1]-u[i0], u[i1+1]-u[i0+1]
        d2x, d2y = u[i2]-u[i0], u[i2+1]-u[i0+1]
        e11 = E0 + (g1x*d1x + g2x*d2x); e22 = E1 + (g1y*d1y + g2y*d2y)
        g = E2 + ((g1y*d1x + g2y*d2x) + (g1x*d1y + g2x*d2y))
        s11 = M*e11 + lam*e22; s22 = lam*e11 + M*e22; s12 = mu*g
        if max(s11, s22) + abs(s12) >= thr[c]:
            hot += 1
    return hot

u = np.random.default_rng(0).standard_normal(2*nn)*1e-7; f = np.zeros(2*nn); f2 = np.zeros(2*nn)
cellpass(u, f, dofs, grad, area, thr, M, lam, mu, 0., 0., 0.); nodepass(u, f2, bptr, bind, bdat); checkpass(u, dofs, grad, thr, M, lam, mu, 0.,0.,0.)
f[:] = 0; cellpass(u, f, dofs, grad, area, thr, M, lam, mu, 0., 0., 0.); nodepass(u, f2, bptr, bind, bdat)
rel = float(np.abs(f - f2).max() / np.abs(f).max())
def best(fn, *args, rep=30):
    t = []
    for _ in range(rep):
        t0 = time.perf_counter(); fn(*args); t.append(time.perf_counter()-t0)
    return min(t)
rows_out = []
for _ in range(args.repeat):
    tc = best(lambda: (f.fill(0), cellpass(u, f, dofs, grad, area, thr, M, lam, mu, 0., 0., 0.)))
    tf = best(lambda: f.fill(0))
    tn = best(nodepass, u, f2, bptr, bind, bdat)
    tk = best(checkpass, u, dofs, grad, thr, M, lam, mu, 0., 0., 0.)
    row = {"cell_pass_ns_per_cell": 1e9 * (tc - tf) / nc, "node_block_Ku_ns_per_cell": 1e9 * tn / nc,
           "gather_strain_check_ns_per_cell": 1e9 * tk / nc}
    rows_out.append(row)
    print(json.dumps(row), flush=True)
write_json(args.json, {"command": " ".join(sys.argv), "machine": machine_info(), "load_before": load0,
                       "load_after": os.getloadavg()[0], "cells": nc, "nodes": nn,
                       "block_entries_per_node": len(bind) / nn, "force_max_rel_difference": rel,
                       "rows": rows_out})
