"""Explicit step speed: time per step and cell-updates/s for 5k-320k cells on 1 and 2 ranks,
against the memory-bandwidth bound of the same machine, and Akantu's explicit lumped-mass
SolidMechanicsModel on the same mesh (optional peer, if `import akantu` works).

    python bench/explicit_speed.py                       # all sizes, 1 and 2 ranks, Akantu if present
    python bench/explicit_speed.py --sizes 5000,20000 --ranks 1 --no-akantu
    python bench/explicit_speed.py --write-results       # also append/replace the "## Explicit"
                                                          # section of bench/RESULTS.md
    python bench/explicit_speed.py --kernels numpy       # only the numpy path (as before the kernel)

Each measurement runs in a fresh `mpirun -n R python bench/explicit_speed.py --worker ...`
process on a structured box RVE (ceramic, rotating-crack law active but below f_t, so
every step evaluates the full law), for each kernel: the numpy path (ExplicitRVE.step) and
the compiled fused kernel (rvehom.fused) with its two force assemblies, "scatter" and
"deterministic". The first-call (compile) and cached start-up times of the kernel are
measured in two fresh processes on an empty numba cache. Keep it short: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
L = 0.0204


def copy_bandwidth(nbytes=64 * 2 ** 20, repeat=7) -> float:
    """Measured memory copy bandwidth, bytes/s (read + write counted), best of `repeat`."""
    a = np.ones(nbytes // 8)
    b = np.empty_like(a)
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t)
    return 2 * a.nbytes / best


def bytes_per_step(model) -> int:
    """Bytes one step must move with this layout: both CSR operators once (strain Se, force ST),
    cell strain/stress written and read, the law's per-cell parameters, and the nodal vectors."""
    Se, ST = model.ops.Se, model.ops.ST
    mats = sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes for m in (Se, ST))
    nc, nd = model.nc, model.n_own
    npar = 1 if model.law.uniform is not None else 4         # threshold (+ lam/mu/M per cell)
    cells = 2 * 24 * nc + 2 * 24 * nc + npar * 8 * nc       # eps w+r, sig w+r, law parameters
    nodal = 8 * (model.u_r.size * 3 + nd * 6)                # u read, f write+read, a/v/u/m updates
    return int(mats + cells + nodal)


def chunked_time(stepper, steps: int, comm, chunks: int = 10):
    """(fastest chunk, mean, fastest chunk in CPU time of this process) seconds per step over
    `steps` steps in `chunks` chunks: on the shared machine the fastest chunk is the least
    disturbed by other jobs; the CPU time leaves out the time the process waited for a core."""
    k = max(1, steps // chunks)
    best, total, cpu = math.inf, 0.0, math.inf
    for _ in range(chunks):
        comm.Barrier()
        t, c = time.perf_counter(), time.process_time()
        stepper.step(k)
        comm.Barrier()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        best, total, cpu = min(best, dt / k), total + dt, min(cpu, dc / k)
    return best, total / (k * chunks), cpu


def fused_bytes_per_step(fs) -> int:
    """Bytes one fused step (a FusedStep) must move at least: the per-cell arrays the kernel reads
    on the elastic path (FusedCells.nbytes_per_cell) and, per owned node, u read + written, both
    half-step velocities, the force accumulated and read back and the inverse mass (104 B)."""
    c = fs.cells
    return int(c.n * sum(c.nbytes_per_cell().values()) + c.n_own_nodes * (32 + 32 + 32 + 8))


def worker(ncells: int, steps: int, out: str, two_phase: bool = False, compressive: bool = False,
           kernel: str = "numpy") -> None:
    """Time `steps` explicit steps on an n x n box (2 n^2 ~ ncells) under the current MPI world;
    two_phase: a central ceramic tile in a polymer frame (~19 % of the cells), per-cell moduli;
    compressive: the Mohr-Coulomb compressive law on too (f_c = 2.5 GPa, 10 f_t); kernel:
    numpy, or the fused compiled kernel's force assembly (scatter | deterministic)."""
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from rvehom.explicit import ExplicitRVE
    from rvehom.loading import StrainPath
    from rvehom.materials import ceramic
    from rvehom.periodic import box_rve

    comm = MPI.COMM_WORLD
    n = int(round(math.sqrt(ncells / 2)))
    t0 = time.perf_counter()
    tile = (lambda m: (np.abs(m[0] - L / 2) < 0.45 * L) & (np.abs(m[1] - L / 2) < 0.45 * L)) if two_phase else None
    rve = box_rve((n, n), lengths=(L, L), comm=comm, ceramic=tile)
    mat = ceramic(G_f_given=4000.0, **({"f_c": 2.5e9} if compressive else {}))
    from rvehom.explicit import ExplicitOptions
    from rvehom.materials import polymer
    opts = ExplicitOptions(kernel="numpy") if kernel == "numpy" else ExplicitOptions(kernel="compiled", assembly=kernel)
    model = stepper = ExplicitRVE(rve, {1: mat, 2: polymer() if two_phase else mat}, StrainPath(30, 1.0), opts)
    if model.kernel != ("numpy" if kernel == "numpy" else "compiled"):
        raise SystemExit(f"kernel {kernel} unavailable here")
    setup = time.perf_counter() - t0
    stepper.step(5)
    per, mean, cpu = chunked_time(stepper, steps, comm)
    res = {"ranks": comm.size, "n": n, "two_phase": bool(two_phase), "compressive": bool(compressive), "cells": comm.allreduce(model.nc), "steps": steps,
           "per_step_s": per, "setup_s": setup, "dt": model.dt, "dt_crit": model.dt_crit,
           "dofs_reduced": model.n_red_global, "kernel": kernel, "per_step_mean_s": mean,
           "cpu_per_step_s": comm.allreduce(cpu, op=__import__("mpi4py").MPI.MAX)}
    res["cell_updates_per_s"] = res["cells"] / per
    res["cell_updates_per_s_per_core"] = res["cell_updates_per_s"] / comm.size
    res["bytes_per_step"] = comm.allreduce(bytes_per_step(model))
    fs = model._fused                                                # the model's compiled step (bench only)
    if kernel != "numpy":
        res["fused_bytes_per_step"] = comm.allreduce(fused_bytes_per_step(fs))
        res["fused_bytes_per_cell"] = res["fused_bytes_per_step"] / res["cells"]
        res["kernel_cells"] = comm.allreduce(fs.cells.n)             # with the deterministic variant's ghost cells
    if comm.size == 1:
        if kernel == "numpy":
            res["breakdown_ms"] = breakdown(model)
            res["layouts_ms"] = layouts(model)
        else:
            res["fused_breakdown_ms"] = fused_breakdown(model, fs)
            if not two_phase and not compressive:
                res["compiler_choice_ms"] = c_vs_numba(model, fs)
        res["copy_bandwidth_GBs"] = copy_bandwidth() / 1e9
        res["bandwidth_bound_s"] = res["bytes_per_step"] / (res["copy_bandwidth_GBs"] * 1e9)
        if kernel != "numpy":
            res["fused_bound_s"] = res["fused_bytes_per_step"] / (res["copy_bandwidth_GBs"] * 1e9)
        res["kernel_report"] = {k: v for k, v in __import__("rvehom.fused").fused.kernel_report().items()
                                if k != "cache_dir"} if kernel != "numpy" else None
    if comm.rank == 0:
        Path(out).write_text(json.dumps(res, indent=1))


def _tm(fn, k=20, chunks=5) -> float:
    """Wall time of fn() (ms): fastest of `chunks` chunks of k calls each, after one warm-up
    (the least disturbed by other jobs on the shared machine)."""
    fn()
    best = math.inf
    for _ in range(chunks):
        t = time.perf_counter()
        for _ in range(k):
            fn()
        best = min(best, (time.perf_counter() - t) / k)
    return best * 1e3


def _inplace(A, x, y):
    """y += A x with scipy's compiled CSR kernel, as the step does."""
    from rvehom.explicit.integrator import _matvec_add
    _matvec_add(A, x, y)


def breakdown(model) -> dict:
    """Per-part cost of a step (ms), the operations of ExplicitRVE._internal/step in place:
    strain mat-vec (fill E + Se u), law, force mat-vec (zero + ST sigma), power (sum area sigma
    . dE/dt), nodal update."""
    u, e, s, f = model.u_r, model.eps, model.sig, model.ops.vec.f
    E = model.macro_strain()

    def strain():
        for k in range(3):
            e[k].fill(E[k])
        _inplace(model.ops.Se, u, e.reshape(-1))

    def force():
        f.fill(0.0)
        _inplace(model.ops.ST, s.reshape(-1), f)
    st = model.state.copy()
    out = {"strain_matvec": _tm(strain), "law": _tm(lambda: model.law.update(e.T, st, out=s.T, inplace=True)),
           "force_matvec": _tm(force),
           "power": _tm(lambda: [np.einsum("i,i->", s[k], model.cell_area) for k in range(3) if model.Edot[k]])}
    n = model.n_own
    v, a, vp = model.v_r.copy(), np.empty(n), np.empty(n)

    def nodal():
        np.multiply(f[:n], model.ops.inv_m, out=a)
        np.multiply(a, 1e-30, out=a)
        np.subtract(v, a, out=vp)
        np.multiply(vp, 1e-30, out=a)
        u[:n] += a
    out["nodal_update"] = _tm(nodal)
    return out


def fused_breakdown(model, fs) -> dict:
    """The fused step's parts on one rank (ms; fs the model's FusedStep): the cell pass alone
    (strain, law, force, power), the separate nodal pass, and the cell pass with the nodal update
    fused in (the scatter assembly's step on one rank), on copies of the model's arrays."""
    from rvehom import fused
    c = fs.cells
    E = model.Edot * model.t
    u, f = model.u_r.copy(), np.zeros_like(model.u_r)
    va, vb = model.v_r.copy(), model.v_r.copy()
    st = tuple(a.copy() for a in fs.st)
    flags, eps, sig = c.flags.copy(), np.zeros((3, model.nc)), np.zeros((3, model.nc))

    def cells(move):
        return fused.fused_step(E, model.Edot, u, f, c.dofs, c.grad, c.area, c.phase, c.ptab, c.lawp, st, flags,
                                c.law_exp, c.comp, fs.row_of, st, False, eps, sig, False, move, va, vb, fs.inv_m,
                                fs.m, 1e-30, 1e-30, 0.0)
    return {"cell_pass": _tm(lambda: cells(False)),
            "nodal_pass": _tm(lambda: fused.move_nodes(f, fs.inv_m, fs.m, va, vb, u, 1e-30, 1e-30, 0.0)),
            "cell_pass_with_nodal": _tm(lambda: cells(True))}


C_CORE = r"""
#include <math.h>
#include <stdint.h>
/* the fused kernel's elastic core (strain, C eps, fast-path bound, force scatter, power) in C */
double core(int64_t n, const double *E, const double *Ed, const double *u, double *f, const uint32_t *nodes,
            const double *grad, const double *area, const double *ptab, const double *thr, uint8_t *flags) {
    const double M = ptab[0], lam = ptab[1], mu = ptab[2];
    double p11 = 0, p22 = 0, p12 = 0;
    for (int64_t c = 0; c < n; c++) {
        int64_t i0 = 2 * (int64_t)nodes[3 * c], i1 = 2 * (int64_t)nodes[3 * c + 1], i2 = 2 * (int64_t)nodes[3 * c + 2];
        double g1x = grad[4 * c], g1y = grad[4 * c + 1], g2x = grad[4 * c + 2], g2y = grad[4 * c + 3];
        double d1x = u[i1] - u[i0], d1y = u[i1 + 1] - u[i0 + 1], d2x = u[i2] - u[i0], d2y = u[i2 + 1] - u[i0 + 1];
        double e11 = E[0] + (g1x * d1x + g2x * d2x), e22 = E[1] + (g1y * d1y + g2y * d2y);
        double g = E[2] + ((g1y * d1x + g2y * d2x) + (g1x * d1y + g2x * d2y));
        double s11 = M * e11 + lam * e22, s22 = lam * e11 + M * e22, s12 = mu * g;
        if (fmax(s11, s22) + fabs(s12) >= thr[c] * (1.0 - 1e-8)) flags[c] |= 1;
        double a = area[c], t11 = a * s11, t22 = a * s22, t12 = a * s12;
        double f1x = g1x * t11 + g1y * t12, f1y = g1y * t22 + g1x * t12;
        double f2x = g2x * t11 + g2y * t12, f2y = g2y * t22 + g2x * t12;
        f[i1] += f1x; f[i1 + 1] += f1y; f[i2] += f2x; f[i2 + 1] += f2y;
        f[i0] -= f1x + f2x; f[i0 + 1] -= f1y + f2y;
        p11 += t11; p22 += t22; p12 += t12;
    }
    return Ed[0] * p11 + Ed[1] * p22 + Ed[2] * p12;
}
"""


def fused_index(name: str) -> int:
    """Position of a law-state array in the compiled step's state tuple."""
    from rvehom import fused
    return fused.STATE_FIELDS.index(name)


def _numba_core():
    """The same elastic core as C_CORE, compiled by numba like rvehom.fused (no NRT, numpy errors)."""
    import numba

    @numba.njit(error_model="numpy", _nrt=False)
    def core(n, E, Ed, u, f, nodes, grad, area, ptab, thr, flags):
        M, lam, mu = ptab[0], ptab[1], ptab[2]
        p11 = p22 = p12 = 0.0
        for c in range(n):
            i0, i1, i2 = 2 * nodes[3 * c], 2 * nodes[3 * c + 1], 2 * nodes[3 * c + 2]
            g1x, g1y, g2x, g2y = grad[4 * c], grad[4 * c + 1], grad[4 * c + 2], grad[4 * c + 3]
            d1x, d1y, d2x, d2y = u[i1] - u[i0], u[i1 + 1] - u[i0 + 1], u[i2] - u[i0], u[i2 + 1] - u[i0 + 1]
            e11, e22 = E[0] + (g1x * d1x + g2x * d2x), E[1] + (g1y * d1y + g2y * d2y)
            g = E[2] + ((g1y * d1x + g2y * d2x) + (g1x * d1y + g2x * d2y))
            s11, s22, s12 = M * e11 + lam * e22, lam * e11 + M * e22, mu * g
            if max(s11, s22) + abs(s12) >= thr[c] * (1.0 - 1e-8):
                flags[c] |= 1
            a = area[c]
            t11, t22, t12 = a * s11, a * s22, a * s12
            f1x, f1y, f2x, f2y = g1x * t11 + g1y * t12, g1y * t22 + g1x * t12, g2x * t11 + g2y * t12, g2y * t22 + g2x * t12
            f[i1] += f1x
            f[i1 + 1] += f1y
            f[i2] += f2x
            f[i2 + 1] += f2y
            f[i0] -= f1x + f2x
            f[i0 + 1] -= f1y + f2y
            p11 += t11
            p22 += t22
            p12 += t12
        return Ed[0] * p11 + Ed[1] * p22 + Ed[2] * p12
    return core


def c_vs_numba(model, fs) -> dict:
    """ms per call of the same elastic core loop compiled by numba and by the system C compiler
    through cffi (-O3, and -O3 -march=native), on the model's compiled-step arrays (the choice
    of the compiler)."""
    c = fs.cells
    u, f, flags = model.u_r.copy(), np.zeros_like(model.u_r), c.flags.copy()
    E, Ed, ptab = model.Edot * 1e-6, model.Edot, np.ascontiguousarray(c.ptab[0])
    thr = np.ascontiguousarray(fs.st[fused_index("thr")])
    nb = _numba_core()
    res = {"numba": _tm(lambda: nb(c.n, E, Ed, u, f, c.nodes, c.grad, c.area, ptab, thr, flags))}
    try:
        import cffi
    except ImportError:
        return res
    for name, flags_c in (("c_O3", ["-O3"]), ("c_O3_native", ["-O3", "-march=native"])):
        with tempfile.TemporaryDirectory() as d:
            ffi = cffi.FFI()
            ffi.cdef("double core(int64_t, const double *, const double *, const double *, double *, const uint32_t *,"
                     " const double *, const double *, const double *, const double *, uint8_t *);")
            mod = f"_rvehom_core_{name}"
            ffi.set_source(mod, C_CORE, extra_compile_args=flags_c)
            try:
                lib_path = ffi.compile(tmpdir=d, verbose=False)
            except Exception as e:  # noqa: BLE001 - no compiler: report it
                res[name] = f"compile failed: {type(e).__name__}"
                continue
            import importlib.util
            spec = importlib.util.spec_from_file_location(mod, lib_path)
            lib = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(lib)
            ptr = lambda a, t: lib.ffi.cast(t, a.ctypes.data)  # noqa: E731
            args = (c.n, ptr(E, "double *"), ptr(Ed, "double *"), ptr(u, "double *"), ptr(f, "double *"),
                    ptr(c.nodes, "uint32_t *"), ptr(c.grad, "double *"), ptr(c.area, "double *"),
                    ptr(ptab, "double *"), ptr(thr, "double *"), ptr(flags, "uint8_t *"))
            res[name] = _tm(lambda: lib.lib.core(*args))
    return res


def ab_worker(ncells: int, steps: int, out: str) -> None:
    """One process, one rank: the numpy path and both compiled assemblies on the same box, stepped
    in turns (chunks of `steps`/10), each timed as its fastest chunk in CPU time of this thread:
    an A/B comparison that other jobs on the machine disturb the least."""
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from rvehom.explicit import ExplicitOptions, ExplicitRVE
    from rvehom.loading import StrainPath
    from rvehom.materials import ceramic
    from rvehom.periodic import box_rve
    n = int(round(math.sqrt(ncells / 2)))
    rve = box_rve((n, n), lengths=(L, L), comm=MPI.COMM_SELF)
    mat = ceramic(G_f_given=4000.0)
    models = {"numpy": ExplicitOptions(kernel="numpy"), "scatter": ExplicitOptions(kernel="compiled", assembly="scatter"),
              "deterministic": ExplicitOptions(kernel="compiled", assembly="deterministic")}
    models = {k: ExplicitRVE(rve, {1: mat, 2: mat}, StrainPath(30, 1.0), o) for k, o in models.items()}
    k = max(1, steps // 10)
    best = {name: math.inf for name in models}
    for m in models.values():
        m.step(5)
    for _ in range(10):
        for name, m in models.items():
            t = time.thread_time()
            m.step(k)
            best[name] = min(best[name], (time.thread_time() - t) / k)
    res = {"cells": 2 * n * n, "steps_per_chunk": k, "cpu_per_step_s": best,
           "fused_bytes_per_cell": {a: sum(models[a]._fused.cells.nbytes_per_cell().values()) + 104 *
                                    models[a]._fused.cells.n_own_nodes / models[a].nc for a in ("scatter", "deterministic")},
           "fused_bytes_per_step": {a: fused_bytes_per_step(models[a]._fused) for a in ("scatter", "deterministic")},
           "copy_bandwidth_GBs": copy_bandwidth() / 1e9}
    Path(out).write_text(json.dumps(res, indent=1))


def compile_worker(out: str) -> None:
    """kernel_report() of this process (run twice on an empty NUMBA_CACHE_DIR: compile, then cache)."""
    t0 = time.perf_counter()
    from rvehom import fused
    rep = fused.kernel_report()
    rep["import_and_first_call_s"] = time.perf_counter() - t0
    Path(out).write_text(json.dumps(rep))


def layouts(model) -> dict:
    """The storage layouts measured before choosing (ms per strain + force pair)."""
    u, e, s, f = model.u_r, model.eps, model.sig, model.ops.vec.f
    res = {"scipy_csr_component_major": _tm(lambda: (_inplace(model.ops.Se, u, e.reshape(-1)),
                                                     _inplace(model.ops.ST, s.reshape(-1), f)))}
    # the same CSR pair with the assembled element blocks' exact zeros kept (the layout before)
    import scipy.sparse as sp
    Br = model.ops.B.matMult(model.ops.P)
    ip, ix, dat = Br.getValuesCSR()
    if model.comm.size == 1:
        Z = sp.csr_matrix((np.asarray(dat), np.asarray(ix), np.asarray(ip)), shape=(3 * model.nc, u.size))
        ZT = Z.T.tocsr()
        res["scipy_csr_with_stored_zeros"] = _tm(lambda: (_inplace(Z, u, e.reshape(-1)),
                                                          _inplace(ZT, s.reshape(-1), f)))
        # node-paired layout: one (cells x nodes) operator per gradient component, two vectors
        # per call (scipy csr_matvecs), half the index bytes; needs x/y of a node adjacent
        pair = _paired_ops(model)
        if pair is not None:
            res["scipy_csr_paired_nodes_matvecs"] = _tm(pair)
    x, y = Br.createVecRight(), Br.createVecLeft()
    x.set(1e-6)
    z = Br.createVecRight()
    res["petsc_aij_mult_multTranspose"] = _tm(lambda: (Br.mult(x, y), Br.multTranspose(y, z)))
    BrT = Br.transpose()
    res["petsc_aij_explicit_transpose"] = _tm(lambda: (BrT.multTranspose(x, y), BrT.mult(y, z)))
    # dense per-cell gather -> 3x6 einsum -> scatter-add (bincount), on the 6-entry element rows
    nc = model.nc
    if model.comm.size > 1:
        return res
    S = Z[(np.arange(nc)[None, :] * 3 + np.arange(3)[:, None]).ravel()].tocsr()
    if np.all(np.diff(S.indptr) == 6):
        cols = S.indices.reshape(3, nc, 6)
        if np.all(cols[0] == cols[1]) and np.all(cols[0] == cols[2]):
            cd = cols[0].copy()
            Bc = np.ascontiguousarray(S.data.reshape(3, nc, 6))
            uu = model.u_r
            sg = model.sig
            flat = cd.ravel()

            def gather_scatter():
                e = np.einsum("icj,cj->ic", Bc, uu[cd])
                w = np.einsum("icj,ic->cj", Bc, sg)
                return e, np.bincount(flat, weights=w.ravel(), minlength=uu.size)
            res["dense_gather_einsum_bincount"] = _tm(gather_scatter)
    return res


def _paired_ops(model):
    """Strain + force with node-paired operators (csr_matvecs, 2 vectors), or None if the
    reduced dofs are not (x, y) pairs; ms per pair measured by the caller."""
    import scipy.sparse as sp
    from scipy.sparse._sparsetools import csr_matvecs
    nc, Se = model.nc, model.ops.Se
    if Se.shape[1] % 2:
        return None

    def part(rows, parity):
        B = Se[rows].tocoo()
        keep = (B.col % 2 == parity) & (B.data != 0)
        return sp.csr_matrix((B.data[keep], (B.row[keep], B.col[keep] // 2)), shape=(len(rows), Se.shape[1] // 2))
    G, H = part(np.arange(nc), 0), part(np.arange(nc, 2 * nc), 1)
    A = sp.vstack([G, H]).tocsr()
    AT = sp.hstack([(sp.diags(model.cell_area) @ G).T, (sp.diags(model.cell_area) @ H).T]).tocsr()
    U, Y, X = model.u_r.reshape(-1, 2), np.zeros((2 * nc, 2)), np.zeros((2 * nc, 2))
    e, s, f = model.eps, model.sig, model.ops.vec.f

    def run():
        Y.fill(0.0)
        csr_matvecs(A.shape[0], A.shape[1], 2, A.indptr, A.indices, A.data, U, Y.ravel())
        np.copyto(e[0], Y[:nc, 0])
        np.copyto(e[1], Y[nc:, 1])
        np.add(Y[:nc, 1], Y[nc:, 0], out=e[2])
        X[:nc, 0], X[:nc, 1], X[nc:, 0], X[nc:, 1] = s[0], s[2], s[2], s[1]
        f.fill(0.0)
        csr_matvecs(AT.shape[0], AT.shape[1], 2, AT.indptr, AT.indices, AT.data, X.ravel(), f)
    return run


def akantu_worker(ncells: int, steps: int, out: str) -> None:
    """Akantu SolidMechanicsModel, explicit lumped mass, same box mesh and ceramic, elastic."""
    import akantu as aka
    import meshio
    n = int(round(math.sqrt(ncells / 2)))
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI
    from rvehom.periodic import box_rve
    rve = box_rve((n, n), lengths=(L, L), comm=MPI.COMM_SELF)
    x = rve.mesh.geometry.x[:, :2]
    cells = np.array(rve.mesh.geometry.dofmap, dtype=np.int64)
    p0, p1, p2 = x[cells[:, 0]], x[cells[:, 1]], x[cells[:, 2]]
    cw = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]) < 0
    cells[cw] = cells[cw][:, [0, 2, 1]]                        # Akantu wants counter-clockwise
    from rvehom.materials import ceramic
    mat = ceramic()
    with tempfile.TemporaryDirectory() as d:
        mp = Path(d) / "box.msh"
        meshio.write(str(mp), meshio.Mesh(np.column_stack([x, np.zeros(len(x))]), [("triangle", cells)]),
                     file_format="gmsh22", binary=False)
        mf = Path(d) / "material.dat"
        mf.write_text(f"material elastic [\n  name = ceramic\n  rho = {mat.rho}\n  E = {mat.E}\n"
                      f"  nu = {mat.nu}\n  Plane_Stress = false\n]\n")
        t0 = time.perf_counter()
        aka.parseInput(str(mf))
        mesh = aka.Mesh(2)
        mesh.read(str(mp))
        model = aka.SolidMechanicsModel(mesh)
        model.initFull(_analysis_method=aka._explicit_lumped_mass)
        dt = 0.9 * model.getStableTimeStep()
        model.setTimeStep(dt)
        disp = model.getDisplacement()
        disp[:, 0] = 1e-4 * mesh.getNodes()[:, 0]            # a strained start
        setup = time.perf_counter() - t0
        for _ in range(3):
            model.solveStep()
        t, c = time.perf_counter(), time.thread_time()
        for _ in range(steps):
            model.solveStep()
        per, cpu = (time.perf_counter() - t) / steps, (time.thread_time() - c) / steps
        res = {"cells": int(mesh.getNbElement(type=aka._triangle_3)), "per_step_s": per, "setup_s": setup,
               "dt": dt, "version": getattr(aka, "__version__", "?"), "cpu_per_step_s": cpu}
    res["cell_updates_per_s"] = res["cells"] / per
    Path(out).write_text(json.dumps(res, indent=1))


def spawn(args, ranks, timeout=900):
    """Run a worker under mpirun -n ranks; its JSON result or an error dict."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        mpirun = Path(sys.executable).parent / "mpirun"
        cmd = [str(mpirun), "-n", str(ranks), sys.executable, __file__, *args, "--out", str(out)]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout)
        if r.returncode != 0 or not out.exists():
            return {"error": (r.stderr or r.stdout)[-800:]}
        return json.loads(out.read_text())


def steps_for(ncells: int) -> int:
    """Enough steps for a stable timing, few enough to stay short."""
    return int(max(40, min(400, 8e6 / ncells)))


# Measured before/after notes kept in the section (earlier runs of this script and A/B runs).
HISTORY = [
    "**This run (issue 12, branch kernel4 at its dofs commit; load average 7.1 before, 3.0 after, indicative; Akantu "
    "5.0.7 installed again)**. Changes: (1) an elastic fast path in the compiled cell loop (an undamaged, uncrushed "
    "cell below both of the law's bounds keeps its elastic stress without entering the law; the law of any other "
    "cell in a called, not inlined `fused._slow_cell`; same bits, test `test_fused_step_fast_path_equals_numpy_law`); "
    "(2) the kernel reads pre-doubled x-dof indices (`FusedCells.dofs`; same bits). Before/after in one process "
    "(main a09f9da vs this branch, 80k cells, 1 rank, CPU thread time, fastest of 12 interleaved chunks of 20 "
    "steps, u bit-identical): after (1), load ~6: whole step 1.039 -> 0.943 ms, compressive law 1.392 -> 1.217 "
    "ms, cell pass alone 0.895 -> 0.770 ms; after (1) + (2), load 2.3: 1.024 -> 0.898 ms (1.14x), compressive "
    "1.177 -> 1.062 (1.11x), 320k 4.060 -> 3.564 (1.14x); at load 7-8: 1.778 -> 1.395 ms, compressive "
    "1.618 -> 1.420 (1.14x), two-phase 1.071 -> 0.942 (1.14x), deterministic assembly 2.883 -> 2.389 (1.21x). "
    "In the table: 0.861 ms CPU (0.883 ms wall) per step at 80k, 1 rank: 9.1e7 cell-updates/s per core (0.971 "
    "ms, 8.2e7, in the A/B); goal 1.5e8 (0.53 ms) **not met**. Akantu, same mesh, same run: 40.38 ms wall, "
    "15.56 ms CPU per step at 80k: 45.7x in wall time (goal 20x: met), 18.1x in CPU time (16.0x in the A/B): "
    "**not met** in CPU time (320k: 23x wall, 19.3x CPU in the A/B). The first run of this branch (fast path "
    "only, load 4.2-8.2): 0.972 ms CPU, 2.18 ms wall; Akantu 44.33 ms wall, 14.48 ms CPU: 20.4x wall, 14.9x CPU. "
    "Bound: the fused layout's 113 B/cell (9.04 MB per step) over the 64 MiB copy bandwidth (DRAM, 8.7 GB/s in "
    "the A/B process) is 1.04 ms: step / bound 0.94 (within 1.5x, met against that bound); the same 9.04 MB "
    "copied while cache-resident (the real bound of an L3-resident step: 0.171 ms, 52.9 GB/s, DRAM copy 9.8 "
    "GB/s in the same process, load 5.9) is 5x faster than the step: against the cache-resident bound the 1.5x "
    "goal is **not met**. Profile of the 80k step (1 rank, load 5.3, after (1)): step(100) 0.913 ms = cell pass "
    "0.811 + nodal pass 0.072 + ~0.03 (step loop, W_int, the last step's eps/sig store, sync 0.08 ms per call); "
    "one call of step(1) costs 0.34 ms more than a step (Python integrator, sync, store), 7 us per step at 50 steps per call. Measured and not kept (80k, 1 rank, one "
    "process): LLVM's SLP vectoriser on the kernel (numba `config.SLP_VECTORIZE`): 0.979 vs 0.962 ms, no gain; "
    "the store/move branches removed: 0.949 vs 0.934 ms, none; cell orders (interleaved 2/4/8 streams, shuffled "
    "in blocks of 16/64): 9.06-9.82 vs 9.14 ns per cell, none (random order 17.5): the force scatter is not "
    "latency-bound; nodes as complex128 pairs (one 16-byte value per node, same bits): 8.71 vs 9.06 ns per cell "
    "(4 %, noise level); an AVX2 C core through cffi (4 cells per iteration, 6 gathers, the force scatter from a "
    "4-cell buffer, same force bits): 9.19 vs 9.00 ns per cell for numba: no gain; without its force scatter "
    "4.45, without its u gathers 4.57, without both 2.01 ns per cell: the indirect accesses (6 loads, 6 "
    "read-modify-writes per cell), not the arithmetic, set the time. A pull assembly (per-cell copies of u and "
    "per-cell forces, each node summing its cells' forces in cell order with its central difference in the "
    "same loop; bit-identical u, v, f): cell pass 7.9 ns per cell (numba did not vectorise it), node pass 11.1: "
    "1.55 vs 0.88 ms, not kept. Struct-of-arrays in blocks (per block of 128-2048 cells: a gather pass of the u "
    "differences into small buffers, an arithmetic pass over contiguous per-cell gradients that LLVM vectorises "
    "(AVX2 vmulpd), a scatter pass): 0.77-0.88 vs 0.72 ms for the elastic core, not kept. Cell pass, 80k, load 7, "
    "same bits: pre-doubled node indices (change (2)) 0.787 vs 0.807 ms (2.5 %), with the compressive law 0.920 vs "
    "0.965 ms; the Mohr-Coulomb parameters nu_p, k_mc in a compact "
"(2 n) array instead of the 136-byte lawp row: 0.882 ms (another 4 %; not yet taken). Cells in edge-sharing pairs (greedy matching, 79998 of 80000 cells paired; a pair "
    "loads 4 nodes' u and updates 4 nodes' f instead of 6 + 6): 9.08 vs 9.16 ns per cell for the elastic core, no "
    "gain either, so the fewer indirect accesses alone do not speed it up. Fractured step (`python "
    "bench/fracture_cost.py --sizes 12 24 48 --repeat 3`, before = main a09f9da, then this branch twice; load "
    "6.9-7.8, so noisy; JSON `bench/fracture_cost_kernel4*.json`): fractured / smeared wall time per step at "
    "288 / 1152 / 4608 cells 1.60 / 1.14 / 1.18 before, 1.63 / 1.27 / 1.13 and 2.26 / 1.14 / 1.37 after (the "
    "contact's pair kernel is unchanged, the cell pass is the same fast-path loop); whole fractured run over "
    "the smeared one (CPU) 3.77 / 1.33 / 1.25 before, 2.84 / 1.44 / 1.22 and 3.37 / 1.40 / 1.33 after. Whole studies (one run each, before = main a09f9da, cache warm): "
    "`mpirun -n 2 rvehom sweep workflows/scenes/dif.toml` 36.0 s before, 30.0 s after with the final kernel "
    "(back to back at load 2.0-2.3); with the fast path only 96.2 s before (load 5.8-7.2), 70.0 s after (load "
    "4.4-5.8); all 12 curves bit-identical each time; `rvehom demo` 28.4 s wall / 12.3 s CPU before, 31.0 s / 13.9 s after "
    "(load 6.2; the demo's explicit part is well under a second).",
    "**80k row re-run (issue 12, branch kernel3; load average 6-7, indicative)**: `python "
    "bench/explicit_speed.py --worker --cells 80000 --steps 400 --kernel scatter --out x.json`, twice each, "
    "alternating the code before (main 517d19b) and after this branch (its step loops only gained the fracture "
    "check of a callback, off without one): 1.09 / 1.91 ms CPU per step before (the second under a load "
    "spike), 1.06 / 1.10 after (7.3e7 cell-updates/s per core): no change; goal (b), 1.5e8 (0.53 ms), **not "
    "met**, not worked on in this branch (the time went to the fractured whole run, goal (a)).",
    "**Run of branch kernel2 (issue 12; load average 4.6-6.4, indicative)**: Akantu is not installed in this "
    "venv any more, so its columns are empty (previous run: 26x in wall time, 17-19x in CPU time at 80k). 80k "
    "cells, 1 rank, compiled scatter: 0.99 ms CPU per step (1.89 ms wall), 1.13 ms in the one-process A/B "
    "(7.1e7 cell-updates/s): the 1.5e8 goal (0.53 ms) is **not met**; step / fused bound 0.82 in the A/B (113 "
    "B/cell over 6.6 GB/s: within 1.5x, met). Profile of the 80k step (1 rank, CPU thread time, fastest of 8 "
    "interleaved chunks): the fused nodal update (each node moved after its last cell) 1.04-1.09 ms vs a "
    "separate nodal pass 0.95-0.98 ms (same bits): the separate pass is kept (`fused.FUSE_MOVE = False`). Cell "
    "and node order: the model's (DOLFINx) order, first-touch node renumbering, Morton or row-major cell order, "
    "cells interleaved from 2/4/8 streams: 0.96-1.03 ms, no gain (consecutive cells already share nodes: "
    "median node-index jump 1). The elastic core alone (strain, C eps, bound, force, power) on the kernel's "
    "arrays: 9.7-9.9 ns per cell; without the u gathers 9.2, without the f scatters 8.0; streaming the per-cell "
    "arrays alone (44 B/cell) 2.7 ns: the loop is ~100 scalar x86 instructions per cell at ~3.5-4 per cycle "
    "(instruction-bound, not memory-bound: 9 MB per step fits the L3, so the step beats the DRAM copy "
    "bandwidth's bound). FMA contraction (numba fastmath 'contract'): core 8.3 vs 9.7 ns, whole step 3-4 % "
    "(noise level), and the law would no longer be bit-identical to the numpy law: not kept; the law as a "
    "separate (not numba-inlined) function: 3.7x slower; unsigned indices: no change.",
    "**Compiled fused kernel** (rvehom/fused.py; this run at load average 8, indicative). Goals at 80k cells, "
    "1 rank: >= 1.5e8 cell-updates/s per core (0.53 ms): **not met** (0.97 ms CPU, 1.12 ms in the A/B: 7-9e7); "
    ">= 20x Akantu's step in the same run: met in wall time (26x), narrowly not in CPU time (17-19x); within "
    "1.5x of the fused layout's bound (113 B/cell over the measured copy bandwidth): met (0.55). The deterministic "
    "force assembly costs more than 10 % of the step on one rank (+25 to +138 %), so scatter is the default. "
    "Measured and not kept: the per-cell law called with numba's reference counting on (~6x slower pass), 6 "
    "stored gradient coefficients + 6 dof indices per cell (80 B: 0.98 vs 0.71 ms for the core pass at 80k), "
    "gradients recomputed from node coordinates (13 B per cell, but slower than the 4 stored coefficients and "
    "off by 2e-14), interleaved u/f per node, a blocked vectorised strain/law pass (no gain).",
    "**Before / after the law fast path and operator clean-up** (commits 88e372f, e05e5fd; before = 1c02949). "
    "Previous `--write-results` run (load 2.6): 5k 0.189, 20k 0.625, 80k 2.689, 320k 20.995 ms/step on 1 rank "
    "(2.97e7 cell-updates/s at 80k); Akantu was then 2.5-8.5x slower. A/B of both versions back to back (80k, "
    "1 rank, OMP_NUM_THREADS=1, load 0.5-0.8, best of 5 x 200 steps): 2.59-2.69 ms before, 1.77-1.81 ms after. "
    "What changed: (1) law: s = C eps in place into preallocated buffers (scalar moduli when the rank's cells "
    "are one phase), the exact major principal stress only on the cells whose bound max(s11, s22) + |s12| "
    "reaches (1 - 1e-8) x their threshold (bit-identical to evaluating it everywhere; test "
    "`test_fast_path_equals_full_law`): 0.80-1.2 -> 0.41-0.46 ms at 80k (two-phase, per-cell moduli: 0.60); "
    "(2) the force operator kept the assembled element blocks' exact zeros (18 stored entries per cell, "
    "10 of them zero on the box mesh): dropped, 1.24 -> 0.43-0.49 ms; (3) no BLAS call in the step loop "
    "(np.vdot / np.dot woke OpenBLAS's threads: in a plain `python` process on the loaded machine, load 4.4, "
    "a step of the old code took 24.8 ms, 4.7 ms with OPENBLAS_NUM_THREADS=1; the bench workers set "
    "OMP_NUM_THREADS=1, so its rows never showed it; new code in the same plain setting at load 3.2: 1.97 ms). "
    "Tried and not kept: node-paired operators with scipy csr_matvecs (2 vectors per index, half the index "
    "bytes: slower, see the table), CSC kernels on the transpose (force 0.51 vs 0.43 ms, strain 0.49 vs "
    "0.47 ms), a cached dt/m for the nodal update (no measurable gain). "
    "(4) the compressive (Mohr-Coulomb) check, when that law is on, evaluates its exact measure only on "
    "cells whose bound k max(b, s33) - min(l, s33) reaches the threshold (commit 92b0971; A/B at 80k, "
    "1 rank: 3.55 -> 2.38 ms/step with f_c = 2.5 GPa). "
    "Goal of 5e7 cell-updates/s per core at 80k: **not met** (4.4-4.5e7 one phase, 4.0-4.1e7 two-phase); the two "
    "CSR mat-vecs (~1 ms) and the 11 law passes (~0.4 ms) are at numpy/scipy's per-pass memory speed; "
    "step / bound is within 3x (goal met).",
]


def _tag(r) -> str:
    """Row label suffix: two-phase / compressive law."""
    return " two-phase" if r.get("two_phase") else " compressive law" if r.get("compressive") else ""


def _kernel_rows(results, akantu, bounds) -> list:
    """Main table rows: one per (cells, ranks, kernel)."""
    lines = []
    for r in results:
        if "error" in r:
            lines.append(f"| {r.get('req_cells')} | {r.get('ranks')} | {r.get('kernel', 'numpy')} | error: "
                         f"{r['error'][-60:]!r} | | | | | | | |")
            continue
        tp, k = _tag(r), r.get("kernel", "numpy")
        b = bounds.get((r["cells"], tp, k))
        ak = akantu.get(r["cells"]) if r["ranks"] == 1 and not tp else None
        ok = ak and "per_step_s" in ak
        cpu = r.get("cpu_per_step_s")
        lines.append(f"| {r['cells']}{tp} | {r['ranks']} | {k} | {r['per_step_s'] * 1e3:.3f} | "
                     f"{'' if cpu is None else f'{cpu * 1e3:.3f}'} | "
                     f"{r['cell_updates_per_s']:.3g} | {r['cell_updates_per_s_per_core']:.3g} | "
                     f"{'' if b is None else f'{b * 1e3:.3f}'} | {'' if b is None else f'{r['per_step_s'] / b:.2f}'} | "
                     f"{f'{ak['per_step_s'] * 1e3:.2f}' if ok else ''} | "
                     f"{f'{ak['per_step_s'] / r['per_step_s']:.1f}x' if ok else ''} |")
    return lines


def _comparison_rows(results) -> list:
    """numpy vs compiled per (cells, ranks): speed-up and the deterministic assembly's cost."""
    by = {}
    for r in results:
        if "per_step_s" in r:
            by.setdefault((r["cells"], _tag(r), r["ranks"]), {})[r.get("kernel", "numpy")] = r["per_step_s"]
    lines = []
    for (cells, tp, ranks), d in by.items():
        npy, sc, de = d.get("numpy"), d.get("scatter"), d.get("deterministic")
        f = lambda x: "" if x is None else f"{x * 1e3:.3f}"  # noqa: E731
        lines.append(f"| {cells}{tp} | {ranks} | {f(npy)} | {f(sc)} | {f(de)} | "
                     f"{f'{npy / sc:.2f}x' if npy and sc else ''} | {f'{100 * (de / sc - 1):+.1f} %' if sc and de else ''} |")
    return lines


def _ab_rows(ab, akantu) -> list:
    """A/B table rows: CPU ms/step of the kernels in one process, Akantu's CPU time, the fused bound."""
    lines = []
    for r in ab:
        if "error" in r:
            lines.append(f"| error: {r['error'][-60:]!r} | | | | | | | | |")
            continue
        c = r["cpu_per_step_s"]
        ak = akantu.get(r["cells"], {})
        akc = ak.get("cpu_per_step_s")
        bound = r["fused_bytes_per_step"]["scatter"] / (r["copy_bandwidth_GBs"] * 1e9)
        lines.append(f"| {r['cells']} | {c['numpy'] * 1e3:.3f} | {c['scatter'] * 1e3:.3f} | {c['deterministic'] * 1e3:.3f} | "
                     f"{c['numpy'] / c['scatter']:.2f}x | {100 * (c['deterministic'] / c['scatter'] - 1):+.1f} % | "
                     f"{r['cells'] / c['scatter']:.3g} | {'' if akc is None else f'{akc / c['scatter']:.1f}x'} | "
                     f"{bound * 1e3:.3f} ({r['fused_bytes_per_cell']['scatter']:.0f} B/cell, {r['copy_bandwidth_GBs']:.1f} GB/s), "
                     f"{c['scatter'] / bound:.2f} |")
    return lines


def markdown(results, akantu, machine, compile_info=None, ab=None) -> str:
    """The '## Explicit' section of bench/RESULTS.md."""
    lines = ["## Explicit", "",
             "`python bench/explicit_speed.py --write-results` (structured box RVE, ceramic, rotating-crack "
             "law active below f_t; each row the fastest of 2 fresh `mpirun -n R` processes, each timed as "
             "the fastest of 10 chunks of steps (`per_step_mean_s` in the JSON: the mean); CPU ms/step is the "
             "fastest chunk in CPU time of the process (the slowest rank), which leaves out the time spent "
             "waiting for a core when other jobs load the machine; the machine is shared with other jobs, so "
             "the numbers are indicative). Kernels: `numpy` = ExplicitRVE.step "
             "(two scipy CSR mat-vecs + the vectorised law); `scatter` / `deterministic` = the compiled fused "
             "kernel rvehom.fused (numba) with the rank-local scatter-add or the rank-count independent force "
             "assembly.", "",
             f"Machine: {machine.get('cpu', '?')}, {machine.get('cpus')} cores, Python {machine.get('python')}, "
             f"numpy {machine.get('numpy')}, scipy {machine.get('scipy')}, numba {machine.get('numba', '?')}, "
             f"dolfinx {machine.get('dolfinx')}; load average before/after the run {machine.get('loadavg_before', '?')} / "
             f"{machine.get('loadavg_after', '?')} (other jobs on the 2 cores slow the 2-rank rows "
             "most: the second rank then shares a core).", "",
             "| cells | ranks | kernel | ms/step | CPU ms/step | cell-updates/s | per core | bandwidth bound ms | step / bound | akantu ms/step | speed-up vs akantu |",
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    bounds = {}
    for r in results:
        if r.get("ranks") == 1 and "bandwidth_bound_s" in r:
            k = r.get("kernel", "numpy")
            bounds[(r["cells"], _tag(r), k)] = r["fused_bound_s"] if k != "numpy" else r["bandwidth_bound_s"]
    lines += _kernel_rows(results, akantu, bounds)
    if ab:
        lines += ["", "A/B in one process on 1 rank (the numpy path and both compiled assemblies on the same box, "
                  "stepped in turns, CPU time of the thread, fastest of 10 chunks; Akantu: its worker's CPU time per "
                  "step): the comparison other jobs on the machine disturb the least.", "",
                  "| cells | numpy CPU ms/step | compiled scatter | compiled deterministic | compiled vs numpy | "
                  "deterministic cost | cell-updates/s (scatter) | scatter vs Akantu (CPU) | fused bound ms, step / bound (scatter) |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *_ab_rows(ab, akantu)]
    cmp_rows = _comparison_rows(results)
    if any(r.get("kernel", "numpy") != "numpy" for r in results):
        lines += ["", "numpy path vs compiled kernel (ms/step) and the cost of the deterministic force assembly "
                  "(deterministic / scatter - 1):", "",
                  "| cells | ranks | numpy | compiled scatter | compiled deterministic | compiled vs numpy | deterministic cost |",
                  "|---:|---:|---:|---:|---:|---:|---:|", *cmp_rows]
        fb = [r for r in results if "fused_breakdown_ms" in r]
        if fb:
            lines += ["", "Fused kernel on 1 rank (ms): the cell pass alone (strain, law, force scatter, power), "
                      "the separate nodal pass, the cell pass with the nodal update fused in; bytes per cell of "
                      "the fused layout's bound and the measured copy bandwidth:", "",
                      "| cells | kernel | cell pass | nodal pass | cell pass + nodal | fused bytes/cell | copy GB/s |",
                      "|---:|---|---:|---:|---:|---:|---:|"]
            for r in fb:
                b = r["fused_breakdown_ms"]
                lines.append(f"| {r['cells']}{_tag(r)} | {r['kernel']} | {b['cell_pass']:.3f} | {b['nodal_pass']:.3f} | "
                             f"{b['cell_pass_with_nodal']:.3f} | {r['fused_bytes_per_cell']:.0f} | "
                             f"{r['copy_bandwidth_GBs']:.1f} |")
    if compile_info:
        c0, c1 = compile_info.get("first", {}), compile_info.get("second", {})
        lines += ["", f"Compile cost (fresh processes, empty numba cache): first call "
                  f"{c0.get('first_call_s', float('nan')):.2f} s (compile; import + first call "
                  f"{c0.get('import_and_first_call_s', float('nan')):.2f} s, {c0.get('cache_misses')} kernels "
                  f"compiled); second process {c1.get('first_call_s', float('nan')):.2f} s (import + first call "
                  f"{c1.get('import_and_first_call_s', float('nan')):.2f} s, {c1.get('cache_hits')} loaded from "
                  f"the cache, {c1.get('cache_misses')} compiled)."]
    one = [r for r in results if r.get("ranks") == 1 and "breakdown_ms" in r]
    if one:
        lines += ["", "numpy path: step breakdown on 1 rank (ms) and the storage layouts measured for the two mat-vecs "
                  "(strain B_r u and force B_r^T sigma, ms per pair):", "",
                  "| cells | strain mat-vec | law | force mat-vec | power | nodal update | scipy CSR (chosen) | CSR with stored zeros (before) | node-paired csr_matvecs | PETSc AIJ mult+multT | PETSc explicit transpose | dense gather/einsum/bincount | copy GB/s |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        nan = float("nan")
        for r in one:
            b, lay = r["breakdown_ms"], r["layouts_ms"]
            lines.append(f"| {r['cells']}{_tag(r)} | {b['strain_matvec']:.3f} | "
                         f"{b['law']:.3f} | {b['force_matvec']:.3f} | {b.get('power', nan):.3f} | "
                         f"{b['nodal_update']:.3f} | {lay.get('scipy_csr_component_major', nan):.3f} | "
                         f"{lay.get('scipy_csr_with_stored_zeros', nan):.3f} | "
                         f"{lay.get('scipy_csr_paired_nodes_matvecs', nan):.3f} | "
                         f"{lay.get('petsc_aij_mult_multTranspose', nan):.3f} | "
                         f"{lay.get('petsc_aij_explicit_transpose', nan):.3f} | "
                         f"{lay.get('dense_gather_einsum_bincount', nan):.3f} | {r['copy_bandwidth_GBs']:.1f} |")
    if not akantu:
        lines += ["", "Akantu: not measured (not importable or --no-akantu)."]
    elif any("error" in a for a in akantu.values()):
        lines += ["", "Akantu errors: " + "; ".join(f"{k}: {v['error'][:120]!r}" for k, v in akantu.items() if "error" in v)]
    else:
        v = next(iter(akantu.values())).get("version", "?")
        lines += ["", f"Akantu {v} (PyPI wheel), `SolidMechanicsModel` with `_explicit_lumped_mass`, linear elastic "
                  "plane strain on the same mesh, serial, `solveStep()` from Python; its step computes "
                  "quadrature-point strains/stresses and assembles the residual in C++."]
    lines += ["", "Bandwidth bounds: (bytes a step must move with that kernel's layout) / (measured numpy copy "
              "bandwidth, read+write). numpy path: both CSR operators, cell strain and stress written and read, "
              "the law's per-cell parameters, the nodal vectors. Fused kernel: per cell the 3 node indices "
              "(uint32), the 4 strain coefficients and the area (float64), the tensile threshold, a flags byte "
              "(+ a phase byte with two phases, + the compressive threshold with the compressive law), and per "
              "owned node u read and written, both half-step velocities, the force accumulated and read back "
              "and the inverse mass (104 B). The numpy law is 11 numpy passes over the cells "
              "(7 for s = C eps, 4 for the bound max(s11, s22) + |s12| >= threshold; the exact principal "
              "stress and the damage update only on the candidate and damaged cells), each a separate "
              "memory sweep; the fused kernel does all of it per cell in one pass. The box mesh's right-angled "
              "cells have zero gradient entries, so its CSR operators hold 8 non-zeros per cell (an unstructured "
              "mesh: 12; the fused layout is the same for both). Workers run with OMP_NUM_THREADS=1.", "",
              *HISTORY, ""]
    return "\n".join(lines)


def write_section(text: str, path=ROOT / "bench" / "RESULTS.md") -> None:
    """Replace (or append) the '## Explicit' section of RESULTS.md, leaving the others alone."""
    path = Path(path)
    old = path.read_text() if path.exists() else "# Benchmark results\n"
    start = old.find("## Explicit")
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text
    else:
        nxt = old.find("\n## ", start + 5)
        new = old[:start] + text + ("" if nxt < 0 else old[nxt:])
    path.write_text(new if new.endswith("\n") else new + "\n")


def _best(args, ranks, repeat) -> dict:
    """Fastest of `repeat` fresh worker processes (the machine is shared: the least disturbed)."""
    tries = [spawn(args, ranks) for _ in range(repeat)]
    ok = [t for t in tries if "per_step_s" in t]
    return min(ok, key=lambda t: t["per_step_s"]) if ok else tries[0]


def measure_compile() -> dict:
    """First-call time of the kernels in two fresh processes sharing an empty numba cache."""
    with tempfile.TemporaryDirectory() as d:
        out, env = Path(d) / "c.json", dict(os.environ, NUMBA_CACHE_DIR=str(Path(d) / "cache"))
        res = {}
        for key in ("first", "second"):
            r = subprocess.run([sys.executable, __file__, "--compile-worker", "--out", str(out)], capture_output=True,
                               text=True, cwd=ROOT, env=env, timeout=900)
            res[key] = json.loads(out.read_text()) if r.returncode == 0 else {"error": r.stderr[-400:]}
        return res


def main(argv=None) -> int:
    """Driver: spawn the workers, print the table, optionally write RESULTS.md."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="5000,20000,80000,320000")
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--kernels", default="numpy,scatter,deterministic",
                   help="numpy (ExplicitRVE.step) and/or the compiled kernel's force assemblies")
    p.add_argument("--no-akantu", action="store_true")
    p.add_argument("--akantu-max", type=int, default=320000, help="largest mesh given to Akantu")
    p.add_argument("--write-results", action="store_true")
    p.add_argument("--repeat", type=int, default=2, help="fresh runs per row, the fastest is kept")
    p.add_argument("--from-json", default=None, help="only re-render the section from a saved JSON")
    p.add_argument("--json", default=str(ROOT / "bench" / "explicit_speed.json"))
    p.add_argument("--two-phase-sizes", default="80000",
                   help="sizes also run on 1 rank with a ceramic tile in a polymer frame (per-cell moduli) and "
                        "with the compressive law on; '' = none")
    p.add_argument("--two-phase", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--compressive", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--kernel", default="numpy", help=argparse.SUPPRESS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--akantu-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--compile-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--ab-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--ab-sizes", default="5000,20000,80000,320000",
                   help="sizes of the one-process A/B rows (numpy vs compiled in turns, CPU time); '' = none")
    p.add_argument("--cells", type=int, help=argparse.SUPPRESS)
    p.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        worker(a.cells, a.steps, a.out, two_phase=a.two_phase, compressive=a.compressive, kernel=a.kernel)
        return 0
    if a.akantu_worker:
        akantu_worker(a.cells, a.steps, a.out)
        return 0
    if a.compile_worker:
        compile_worker(a.out)
        return 0
    if a.ab_worker:
        ab_worker(a.cells, a.steps, a.out)
        return 0
    sys.path.insert(0, str(ROOT))
    from rvehom.provenance import machine_info, write_json
    if a.from_json:
        d = json.loads(Path(a.from_json).read_text())
        text = markdown(d["results"], {int(k): v for k, v in d["akantu"].items()}, d["machine"], d.get("compile"),
                        d.get("ab"))
        print(text)
        if a.write_results:
            write_section(text)
        return 0
    load0 = os.getloadavg()[0]
    sizes = [int(s) for s in a.sizes.split(",")]
    ranks = [int(r) for r in a.ranks.split(",")]
    kernels = [k for k in a.kernels.split(",") if k]
    results, akantu = [], {}
    compile_info = measure_compile() if set(kernels) - {"numpy"} else None
    if compile_info:
        print("compile", json.dumps(compile_info), flush=True)
    try:
        import akantu as _aka  # noqa: F401
        have_akantu = not a.no_akantu
    except Exception:  # noqa: BLE001 - optional peer
        have_akantu = False
    for nc in sizes:
        for r in ranks:
            for k in kernels:
                res = _best(["--worker", "--kernel", k, "--cells", str(nc), "--steps", str(steps_for(nc))], r, a.repeat)
                res.update(repeats=a.repeat, req_cells=nc)
                res.setdefault("ranks", r)
                res.setdefault("kernel", k)
                results.append(res)
                print(json.dumps({x: v for x, v in res.items() if not isinstance(v, dict)}), flush=True)
        if have_akantu and nc <= a.akantu_max:
            ak = _best(["--akantu-worker", "--cells", str(nc), "--steps", str(max(10, steps_for(nc) // 4))], 1, a.repeat)
            akantu[results[-1].get("cells", nc)] = ak
            print("akantu", json.dumps(ak)[:300], flush=True)
    ab = [spawn(["--ab-worker", "--cells", str(int(x)), "--steps", str(steps_for(int(x)))], 1)
          for x in a.ab_sizes.split(",") if x.strip()] if "numpy" in kernels and len(kernels) > 1 else []
    for r in ab:
        print("ab", json.dumps(r)[:300], flush=True)
    for nc, flag, k in [(int(x), f, k) for x in a.two_phase_sizes.split(",") if x.strip()
                        for f in ("--two-phase", "--compressive") for k in kernels]:
        res = _best(["--worker", flag, "--kernel", k, "--cells", str(nc), "--steps", str(steps_for(nc))], 1, a.repeat)
        res.update(repeats=a.repeat, req_cells=nc)
        res.setdefault("ranks", 1)
        res.setdefault("kernel", k)
        res.setdefault(flag.strip("-").replace("-", "_"), True)
        results.append(res)
        print(json.dumps({x: v for x, v in res.items() if not isinstance(v, dict)}), flush=True)
    machine = machine_info()
    import dolfinx_solver  # noqa: F401
    import dolfinx
    machine["dolfinx"] = dolfinx.__version__
    try:
        import numba
        machine["numba"] = numba.__version__
    except ImportError:
        machine["numba"] = None
    machine["loadavg_before"], machine["loadavg_after"] = round(load0, 2), round(os.getloadavg()[0], 2)
    write_json(a.json, {"results": results, "akantu": {str(k): v for k, v in akantu.items()}, "machine": machine,
                        "compile": compile_info, "ab": ab})
    text = markdown(results, akantu, machine, compile_info, ab)
    print(text)
    if a.write_results:
        write_section(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
