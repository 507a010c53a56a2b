"""Where the time of a 3D periodic C* goes, and CG + GAMG variants A/B on one assembled system.

    mpirun -n 2 python bench/elastic3d_solver.py MESH.msh [--variants base,rtol6,...] [--ref-rtol 1e-12]
                                                 [--repeats 1] [--json out.json]
    python bench/elastic3d_solver.py --render A.json [B.json ...]      (markdown tables)

Stages timed like rvehom.elastic._run_periodic (the same internal objects): cell (spaces, forms,
material fields), K assembly, periodic map, P^T K P, near-null space, the six right-hand sides,
then per variant: solver set-up, each CG solve (iterations), the C* evaluation. Each variant is a
set of PETSc options under the prefix `rvehom_per_` plus an rtol; its C* is compared with a
tight reference solve (--ref-rtol, the base GAMG setting): the algebraic error of C*,
max |C - C_ref| / max |C_ref|. Variants alternate over --repeats rounds, so that they see the same
machine load (recorded before and after each).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: name -> (rtol, PETSc options under rvehom_per_[, energy tolerance: CG stopped on the energy
#: error and C* from the energy form, rvehom.reduced])
VARIANTS = {
    "energy5": (1e-4, {}, 1e-5),
    "energy6": (1e-4, {}, 1e-6),
    "energy7": (1e-4, {}, 1e-7),
    "energy8": (1e-4, {}, 1e-8),
    "energy4": (1e-4, {}, 1e-4),
    "e6_thr01": (1e-4, {"pc_gamg_threshold": 0.01}, 1e-6),
    "e6_thr005": (1e-4, {"pc_gamg_threshold": 0.005}, 1e-6),
    "e6_aggr0": (1e-4, {"pc_gamg_aggressive_coarsening": 0}, 1e-6),
    "e6_aggr2": (1e-4, {"pc_gamg_aggressive_coarsening": 2}, 1e-6),
    "e6_eig5": (1e-4, {"mg_levels_esteig_ksp_max_it": 5}, 1e-6),
    "e6_cheb1": (1e-4, {"mg_levels_ksp_max_it": 1}, 1e-6),
    "e6_cheb3": (1e-4, {"mg_levels_ksp_max_it": 3}, 1e-6),
    "e6_sor": (1e-4, {"mg_levels_pc_type": "sor"}, 1e-6),
    "e6_smooth1": (1e-4, {"pc_gamg_agg_nsmooths": 1}, 1e-6),
    "e6_lim": (1e-4, {"pc_gamg_coarse_eq_limit": 2000}, 1e-6),
    "base": (1e-8, {}),
    "rtol7": (1e-7, {}),
    "rtol6": (1e-6, {}),
    "rtol5": (1e-5, {}),
    "rtol4": (1e-4, {}),
    "rtol3": (1e-3, {}),
    "smooth1": (1e-8, {"pc_gamg_agg_nsmooths": 1}),
    "smooth1_rtol6": (1e-6, {"pc_gamg_agg_nsmooths": 1}),
    "thr01_rtol6": (1e-6, {"pc_gamg_threshold": 0.01}),
    "thr05_rtol6": (1e-6, {"pc_gamg_threshold": 0.05}),
    "aggr0_rtol6": (1e-6, {"pc_gamg_aggressive_coarsening": 0}),
    "aggr2_rtol6": (1e-6, {"pc_gamg_aggressive_coarsening": 2}),
    "sor_rtol6": (1e-6, {"mg_levels_pc_type": "sor"}),
    "cheb3_rtol6": (1e-6, {"mg_levels_ksp_max_it": 3}),
    "jacobi_rtol6": (1e-6, {"mg_levels_ksp_type": "richardson", "mg_levels_pc_type": "jacobi",
                            "mg_levels_ksp_max_it": 2}),
    "thr02_rtol6": (1e-6, {"pc_gamg_threshold": 0.02}),
    "thr01_s1_rtol6": (1e-6, {"pc_gamg_threshold": 0.01, "pc_gamg_agg_nsmooths": 1}),
    "thr01_rtol5": (1e-5, {"pc_gamg_threshold": 0.01}),
    "thr01_rtol4": (1e-4, {"pc_gamg_threshold": 0.01}),
    "smooth1_rtol5": (1e-5, {"pc_gamg_agg_nsmooths": 1}),
    "cheb1_rtol6": (1e-6, {"mg_levels_ksp_max_it": 1}),
    "bjacobi_icc_rtol6": (1e-6, {"pc_type": "bjacobi", "sub_pc_type": "icc"}),
}


def load_avg() -> str:
    """The 1/5/15-minute load averages."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def render(paths: list[str]) -> str:
    """Markdown: the stage profile and the variant table of each JSON written by --json."""
    lines = []
    for path in paths:
        d = json.loads(Path(path).read_text())
        info, ref, m = d["info"], d["reference"], d["machine"]
        st = info["stages"]
        lines += [f"`{d['command']}` ({info['ndofs']} P{info['degree']} dofs, {info['ndofs_solved']} solved, "
                  f"{info['ranks']} ranks, {m.get('cpu', '?')}, {m.get('cpus')} cores, peak memory of this script "
                  f"{'not recorded' if 'rss_bytes' not in info else '%.2f GB' % (info['rss_bytes'] / 1e9)}; "
                  f"load at the start {info['load']}):", "",
                  "| stage | s |", "|---|---|"]
        lines += [f"| {k[:-2].replace('_', ' ')} | {v:.2f} |" for k, v in st.items() if k.endswith("_s") and not isinstance(v, dict)]
        for v in st.values():
            if isinstance(v, dict):
                lines += [f"| - {kk[:-2].replace('_', ' ')} | {vv:.2f} |" for kk, vv in v.items()]
        lines += [f"| reference solve (rtol {ref['rtol']:g}): set-up | {ref['setup_s']:.2f} |",
                  f"| reference: six solves ({ref['iterations'][0]}-{ref['iterations'][-1]} its) | {sum(ref['solve_s']):.2f} |",
                  f"| C* from the forms (six cases; one DG0 vector assembly per case) | {ref['C_forms_s']:.2f} |"]
        if "C_dot_s" in ref:
            lines.append(f"| C* from dot products u_j . K a_k / V (check: {ref['forms_vs_dot']:.1e} from the forms) | "
                         f"{ref['C_dot_s']:.2f} |")
        if "C_energy_s" in ref:
            lines.append(f"| C* from the energy form a(u_i, u_j) / V (check: {ref['forms_vs_energy']:.1e} from the "
                         f"forms) | {ref['C_energy_s']:.2f} |")
        lines += ["", "| variant | CG stop | PETSc options (rvehom_per_) | set-up s | six solves s | iterations | "
                  "algebraic error of C* | (stress-average C*) | load before |", "|---|---|---|---|---|---|---|---|---|"]
        for r in d["rows"]:
            opts = " ".join(f"-{k} {v}" for k, v in r["options"].items()) or "(rvehom 3D GAMG)"
            stop = f"energy {r['energy_tol']:g}" if r.get("energy_tol") else f"rtol {r['rtol']:g}"
            if "error" in r:
                lines.append(f"| {r['variant']} | {stop} | {opts} | failed: {r['error'][:90]} | | | | | |")
                continue
            its = r["iterations"]
            lines.append(f"| {r['variant']} | {stop} | {opts} | {r['setup_s']:.2f} | {sum(r['solve_s']):.2f} | "
                         f"{min(its)}-{max(its)} | {r['error_C']:.1e} | "
                         f"{r.get('error_C_stress', r['error_C']):.1e} | {r['load_before']} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Profile the stages, then A/B the variants."""
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--render":
        print(render(sys.argv[2:]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh")
    p.add_argument("--variants", default="base,rtol6")
    p.add_argument("--ref-rtol", type=float, default=1e-12)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--degree", type=int, default=1)
    p.add_argument("--json", default=None)
    p.add_argument("--old-stages", action="store_true",
                   help="also time the previous assembly (PETSc K, then K.ptap(P)) for comparison")
    a = p.parse_args(argv)

    import numpy as np

    import dolfinx_solver  # noqa: F401
    import dolfinx.fem.petsc
    from mpi4py import MPI
    from petsc4py import PETSc

    from rvehom import elastic as el
    from rvehom import mesh as rmesh
    from rvehom.materials import MaterialSet
    from rvehom.periodic import PeriodicMap, box_rve
    from rvehom.errors import SimulationError
    from rvehom.reduced import ReducedSystem

    comm = MPI.COMM_WORLD
    el.homogenise(box_rve((2, 2, 2), (0.01,) * 3), degree=a.degree, solver="iterative", rtol=1e-6)  # JIT warm-up
    T = {}

    def tick(name, t0):
        T[name] = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        return time.perf_counter()

    t = time.perf_counter()
    rve = rmesh.load(a.mesh)
    t = tick("mesh_load_s", t)
    cell = el._Cell(rve, MaterialSet(), a.degree)
    t = tick("cell_s", t)
    pm = PeriodicMap(cell.V, cell.rve, tol=cell.tol)
    t = tick("periodic_map_s", t)
    if a.old_stages:
        K = dolfinx.fem.petsc.assemble_matrix(cell.a)
        K.assemble()
        t = tick("old_K_assembly_s", t)
        A_old = K.ptap(pm.P)
        t = tick("old_ptap_s", t)
        A_old.destroy()
        K.destroy()
    rs = ReducedSystem(cell.a, pm, keep_block=el.BLOCK_PRODUCTS)
    A = rs.A
    t = tick("reduced_assembly_s", t)
    T["reduced_assembly_detail_s"] = {k: comm.allreduce(v, op=MPI.MAX) for k, v in rs.times.items()}
    T["A_block_size"] = A.getBlockSize()
    g = el._find_node(cell, cell.x0)
    own = np.flatnonzero(cell.start + np.arange(cell.n_owned) == g)
    r = comm.allreduce(int(pm.reduced_of[own[0]]) if len(own) else -1, op=MPI.MAX)
    lo, hi = pm.reduced_range
    pin = 3 * r + np.arange(3) if lo <= r < hi else np.zeros(0, int)
    near = pm.rigid_modes()
    t = tick("near_null_s", t)
    strains = el.unit_tensors(3, 0.5)
    u_aff = [cell.affine(E) for E in strains]
    rhs = [rs.rhs(E)[0] for E in strains]
    G = rs.voigt_energy(strains)
    t = tick("rhs_s", t)
    ndofs = cell.ndofs
    info = {"mesh": a.mesh, "ndofs": ndofs, "ndofs_solved": 3 * pm.n_reduced_global, "ranks": comm.size,
            "degree": a.degree, "stages": dict(T), "load": load_avg()}
    if comm.rank == 0:
        print(json.dumps(info), flush=True)

    def c_forms(ws):
        """C* by the forms (rvehom's stress averages) and by the energy form a(u_i, u_j) / V."""
        t0 = time.perf_counter()
        Cf = np.zeros((6, 6))
        for j, w in enumerate(ws):
            pm.expand(w, cell.u)
            cell.u.x.array[:] += u_aff[j].x.array
            Cf[:, j] = cell.averages()[0]
        tf = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        t0 = time.perf_counter()
        Ce = el.energy_C(A, ws, rhs, G) / cell.volume
        te = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        return Cf, tf, Ce, te

    def run(name, rtol, opts, energy_tol=None):
        o = PETSc.Options()
        for k, v in opts.items():
            o[f"rvehom_per_{k}"] = v
        before = load_avg()
        t0 = time.perf_counter()
        S = el._Solver(A, pin, "iterative", near, rtol, "rvehom_per_", el.GAMG_SMOOTHS_3D, amat=rs.B)
        S.setup()
        t_setup = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        ws, ts, res = [], [], []
        for j, b in enumerate(rhs):
            t1 = time.perf_counter()
            w, rr = S.solve(b, None) if energy_tol is None else S.solve_energy(b, energy_tol, G[j, j])
            ts.append(comm.allreduce(time.perf_counter() - t1, op=MPI.MAX))
            ws.append(w)
            res.append(rr)
        Cf, tf, Ce, te = c_forms(ws)
        its = list(S.its)
        S.destroy()
        for k in opts:
            o.delValue(f"rvehom_per_{k}")
        return {"variant": name, "rtol": rtol, "energy_tol": energy_tol, "options": opts, "setup_s": t_setup,
                "solve_s": ts, "iterations": its, "residuals": res, "energy_estimates": S.energy_estimates,
                "C": (Cf if energy_tol is None else Ce).tolist(), "C_stress": Cf.tolist(), "C_energy": Ce.tolist(),
                "C_forms_s": tf, "C_energy_s": te, "load_before": before, "load_after": load_avg()}

    ref = run("reference", a.ref_rtol, {})
    Cref = np.array(ref["C"])
    ref["forms_vs_energy"] = float(np.abs(np.array(ref["C_energy"]) - Cref).max() / np.abs(Cref).max())
    if comm.rank == 0:
        print(json.dumps({k: ref[k] for k in ("setup_s", "solve_s", "iterations", "C_forms_s", "C_energy_s",
                                             "forms_vs_energy", "load_before")}), flush=True)
    rows = []
    names = [v for v in a.variants.split(",") if v]
    for _ in range(a.repeats):
        for name in names:
            rtol, opts, *etol = VARIANTS[name]
            try:
                r = run(name, rtol, opts, *etol)
            except SimulationError as e:       # a variant that fails is a result too
                for k in opts:
                    PETSc.Options().delValue(f"rvehom_per_{k}")
                rows.append({"variant": name, "rtol": rtol, "options": opts, "error": str(e)})
                if comm.rank == 0:
                    print(f"{name:20s} failed: {e}", flush=True)
                continue
            err = {k: float(np.abs(np.array(r[k]) - Cref).max() / np.abs(Cref).max()) for k in ("C", "C_stress", "C_energy")}
            r["error_C"], r["error_C_stress"], r["error_C_energy"] = err["C"], err["C_stress"], err["C_energy"]
            r["total_solve_s"] = r["setup_s"] + sum(r["solve_s"])
            rows.append(r)
            if comm.rank == 0:
                print(f"{name:20s} rtol {rtol:.0e} set-up {r['setup_s']:6.2f} s, solves {sum(r['solve_s']):7.2f} s "
                      f"({r['solve_s'][0]:.2f} s/case), its {r['iterations']}, error C* {r['error_C']:.1e} "
                      f"(stress avg {r['error_C_stress']:.1e}, energy {r['error_C_energy']:.1e}), "
                      f"res {max(r['residuals']):.1e}, "
                      f"load {r['load_before']}", flush=True)
    import resource
    info["rss_bytes"] = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0)
    if a.json and comm.rank == 0:
        from rvehom.provenance import machine_info, write_json
        write_json(a.json, {"info": info, "reference": ref, "rows": rows, "machine": machine_info(),
                            "command": " ".join(["mpirun -n %d python" % comm.size] + sys.argv)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
