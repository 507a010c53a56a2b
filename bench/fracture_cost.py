"""Cost of discrete fracture: one insertion event vs one explicit step, and the slowdown of a
fractured run over a smeared-only run on the same mesh.

    python bench/fracture_cost.py [--sizes 12 24 48] [--json out.json]
    python bench/fracture_cost.py --sizes --contact-table      # pure contact: energy vs penalty, damping

Scene: ceramic cell (G_f raised to 500 N/m so coarse cells need no snap-back reduction),
y tension at 5 /s, a 20 % weaker row of squares at mid height (tests/mpi_fracture.py).
Both runs are timed from the model's construction (slowdown_cpu; slowdown_cpu_run without it in
either); each record has both runs by phase (smeared_profile, fractured_profile).
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import dolfinx_solver  # noqa: F401
import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import mpi_fracture as scene  # noqa: E402


def _cpu():
    """CPU time of this process (s), the largest over the ranks at the end of a timed block."""
    return time.process_time()


def _cpu_max(c0):
    """CPU time since c0, the largest over the ranks (collective)."""
    return MPI.COMM_WORLD.allreduce(_cpu() - c0, op=MPI.MAX)


def smeared_run(n, t_end):
    """Same scene, fracture off: (model, history, wall s, CPU s, model setup CPU s); the times
    include the model's setup (the same as the fractured run's), the setup also apart."""
    t0, c0 = time.perf_counter(), _cpu()
    model = scene.weak_row_model(n)[0]
    setup = _cpu_max(c0)
    hist = model.run(t_end, n_output=150)
    return model, hist, time.perf_counter() - t0, _cpu_max(c0), setup


def fractured_run(n, t_end, numpy_contact=False, penalty_factor=2.0):
    """The fractured scene (tests/mpi_fracture.py explicit_run, written out to time the model's
    setup apart): (model, hook, history, wall s, CPU s, model setup CPU s); the times include
    the model's setup, the hook's (mesh gather, topology) and the run. numpy_contact: the
    contact through the numpy contributor path (force_at per step) even on the compiled kernel
    (the code before the compiled pair kernel); penalty_factor: the contact's (ContactParams)."""
    from rvehom.crack import hook as hk
    from rvehom.crack.contact import ContactParams
    from rvehom.explicit import integrator
    real = integrator.ExplicitRVE._pair_run
    real_rebuild = integrator.ExplicitRVE.rebuild
    if numpy_contact:
        integrator.ExplicitRVE._pair_run = lambda self: None

    def rebuild(self, remesh):          # the rebuilds' CPU time too (wall is the model's own timing)
        c = _cpu()
        real_rebuild(self, remesh)
        self._timings["rebuild_cpu_s"] = self._timings.get("rebuild_cpu_s", 0.0) + _cpu() - c
    integrator.ExplicitRVE.rebuild = rebuild
    try:
        t0, c0 = time.perf_counter(), _cpu()
        model, rve, mats = scene.weak_row_model(n)
        setup = _cpu_max(c0)
        hook = hk.make_fracture_hook(hk.FractureParams(every=5, contact=ContactParams(penalty_factor=penalty_factor)), model, rve, mats,
                                     "periodic")
        hist = model.run(t_end, n_output=150)
        return model, hook, hist, time.perf_counter() - t0, _cpu_max(c0), setup
    finally:
        integrator.ExplicitRVE._pair_run = real
        integrator.ExplicitRVE.rebuild = real_rebuild


def _load():
    """1-minute load average of the machine (other jobs share it), or None."""
    try:
        import os
        return os.getloadavg()[0]
    except OSError:
        return None


def profile(model, hook) -> dict:
    """The run by phase (wall s, this rank) and counts: setup, steps, rows, callbacks (the
    fracture check calls that reached the hook; an insertion's topology / mesh / maps are part of
    them), rebuilds (state transfer, operators, contact node access, stable step, power
    iterations), dt and dt_crit at the end."""
    t = model.timings()
    out = {k: t.get(k, 0) for k in ("setup_s", "steps_s", "output_s", "callbacks", "callback_s", "rebuilds",
                                    "rebuild_s", "rebuild_cpu_s", "rebuild_transfer_s", "rebuild_operators_s", "rebuild_access_s",
                                    "rebuild_stable_s", "rebuild_power_iterations", "steps")}
    out.update(dt=model.dt, dt_crit=model.dt_crit)
    if hook is not None:
        ev = hook.events
        out.update(events=len(ev), **{f"event_{k}_s": float(sum(e[f"time_{k}"] for e in ev))
                                      for k in ("topology", "create_mesh", "maps")})
    return out


def balance(model, hook, hist):
    """Energy-balance measures of a fractured run (fractions of the external work)."""
    from rvehom.crack.contact import penalty_energy_gain
    e = model.energy()
    c = hook.contact.energy(model)
    tot = e["kinetic"] + e["elastic"] + e["dissipated"] + e["damping"] + c["contact_stored"] + c["contact_dissipated"]
    return {"energy_error_max": max(r["energy_error"] for r in hist.rows),
            "balance_independent": (tot - e["external"]) / e["external"],
            "penalty_gain": penalty_energy_gain(e["contact"], c) / e["external"],
            "max_penetration_over_h": c["contact_max_penetration"] / (scene.L / 12)}


def dt_sweep(factors, n, t_end, search=False):
    """The integrated fractured run at several dt factors: energy balance per factor."""
    rows = []
    for f in factors:
        t0 = time.perf_counter()
        m, hook, h = scene.explicit_run(n=n, t_end=t_end, dt_factor=f, search=search)
        rec = {"dt_factor": f, "n": n, "search": search, "steps": m.nstep, "dt": m.dt, "opened": hook.n_opened,
               "wall_s": time.perf_counter() - t0, **balance(m, hook, h)}
        rec["max_penetration_over_h"] = hook.contact.energy(m)["contact_max_penetration"] / (scene.L / n)
        rows.append(rec)
        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(rec), flush=True)
    return rows


def contact_table(factors=(0.5, 1.0, 2.0, 4.0), zetas=(0.0, 0.1, 0.3, 0.7)):
    """Pure partner contact (tests/test_contact.py numpy integrator, 8x8 block cracked at y = L/2,
    halves separating at 1 m/s, reversed at step 200, 1600 steps, dt factor 0.9): change of
    kinetic + elastic + contact stored + dissipated from the reversal to the end, and over the
    impact at most, in % of the total; dt / dt0 (contact damping 0.1) per penalty factor."""
    from helpers import cracked_block
    from test_contact import run
    from rvehom.crack.contact import ContactParams
    s = cracked_block()[1]
    rows = []
    for f in factors:
        rec = {"penalty_factor": f}
        for z in zetas:
            tot = run(s, +0.5, 1600, ContactParams(penalty_factor=f, damping=z), reverse_at=200)["hist"][200:, 4]
            rec[f"end_pct_zeta_{z:g}"] = 100 * (tot[-1] - tot[0]) / tot[0]
            rec[f"max_pct_zeta_{z:g}"] = 100 * float(np.abs(tot - tot[0]).max()) / tot[0]
        r = run(s, +0.5, 1, ContactParams(penalty_factor=f, damping=0.1))
        rec["dt_over_dt0_zeta_0.1"] = r["dt"] / r["dt0"]
        rows.append(rec)
        print(json.dumps(rec), flush=True)
    return rows


def akantu_cohesive(n=12, rate=5.0, t_end=1.5e-4, dt_factor=0.9, G_f=500.0):
    """Akantu peer: SolidMechanicsModelCohesive, extrinsic insertion (sigma_c = 0.8 f_t, G_c = G_f),
    same structured plate and ceramic, y tension at `rate` with top/bottom y blocked (Akantu has no
    periodic cell here). Step time before/after the first insertion; energy accounts as reported.
    The external work is our own bookkeeping of the top reaction (NOT validated)."""
    import akantu as aka
    import meshio
    import dolfinx_solver  # noqa
    from mpi4py import MPI
    from rvehom.periodic import box_rve
    from rvehom.materials import ceramic
    L = 0.0204
    rve = box_rve((n, n), lengths=(L, L), comm=MPI.COMM_SELF)
    x = rve.mesh.geometry.x[:, :2].copy()
    cells = np.array(rve.mesh.geometry.dofmaps[0], dtype=np.int64)
    p0, p1, p2 = x[cells[:, 0]], x[cells[:, 1]], x[cells[:, 2]]
    cw = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]) < 0
    cells[cw] = cells[cw][:, [0, 2, 1]]
    mat = ceramic(G_f_given=G_f)
    res = {"n": n, "dt_factor": dt_factor, "version": getattr(aka, "__version__", "?")}
    with tempfile.TemporaryDirectory() as d:
        mp = Path(d) / "plate.msh"
        meshio.write(str(mp), meshio.Mesh(np.column_stack([x, np.zeros(len(x))]), [("triangle", cells)]),
                     file_format="gmsh22", binary=False)
        mf = Path(d) / "material.dat"
        mf.write_text(f"""model solid_mechanics_model_cohesive [
  cohesive_inserter [
    bounding_box = [[{-1e-9},{L + 1e-9}],[{-1e-9},{L + 1e-9}]]
  ]
  material elastic [
    name = ceramic
    rho = {mat.rho}
    E = {mat.E}
    nu = {mat.nu}
    Plane_Stress = false
  ]
  material cohesive_linear [
    name = cohesive
    sigma_c = {0.8 * mat.f_t}
    G_c = {G_f}
    beta = 1.
    penalty = 2.
  ]
]
""")
        aka.parseInput(str(mf))
        mesh = aka.Mesh(2)
        mesh.read(str(mp))
        model = aka.SolidMechanicsModelCohesive(mesh)
        model.initFull(_analysis_method=aka._explicit_lumped_mass, _is_extrinsic=True)
        dt = dt_factor * model.getStableTimeStep()
        model.setTimeStep(dt)
        X = mesh.getNodes()
        top = np.flatnonzero(np.isclose(X[:, 1], L))
        bot = np.flatnonzero(np.isclose(X[:, 1], 0.0))
        blocked = model.getBlockedDOFs()
        blocked[top, 1] = True
        blocked[bot, 1] = True
        vel = model.getVelocity()
        vel[:, 1] = rate * X[:, 1]                 # uniform strain rate start, like ours
        disp = model.getDisplacement()
        steps = int(t_end / dt)
        Wext = 0.0
        t_before, t_after, n_before, n_after = 0.0, 0.0, 0, 0
        rows = []
        f_prev = None
        for k in range(steps):
            disp = model.getDisplacement()        # re-fetched: insertion reallocates the arrays
            disp[top, 1] = rate * L * (k + 1) * dt
            disp[bot, 1] = 0.0
            t0 = time.perf_counter()
            model.checkCohesiveStress()
            model.solveStep()
            el = time.perf_counter() - t0
            nc = model.getMesh().getNbElement(type=aka._cohesive_2d_4)
            if nc == 0:
                t_before += el; n_before += 1
            else:
                t_after += el; n_after += 1
            fint = model.getInternalForce()
            # reaction on the loaded top = -internal force there; work on the top's increment
            f_top = -float(np.sum(fint[top, 1]))
            if f_prev is not None:
                Wext += 0.5 * (f_top + f_prev) * rate * L * dt
            f_prev = f_top
            if k % 20 == 0 or k == steps - 1:
                ek = model.getEnergy("kinetic"); ep = model.getEnergy("potential")
                try:
                    edis = model.getEnergy("dissipated")
                except Exception:
                    edis = float("nan")
                try:
                    erev = model.getEnergy("reversible")
                except Exception:
                    erev = 0.0
                try:
                    econ = model.getEnergy("contact")
                except Exception:
                    econ = 0.0
                rows.append({"step": k, "t": (k + 1) * dt, "kinetic": ek, "potential": ep, "dissipated": edis,
                             "reversible": erev, "contact": econ, "external": Wext, "cohesive": int(nc)})
        ek0 = 0.5 * mat.rho * (rate ** 2) * L ** 3 / 3.0          # initial kinetic energy (v = rate y)
        last = rows[-1]
        tot = last["kinetic"] + last["potential"] + last["dissipated"] + last["reversible"] + last["contact"]
        res.update({"dt": dt, "steps": steps, "ms_step_before": 1e3 * t_before / max(n_before, 1),
                    "ms_step_after": 1e3 * t_after / max(n_after, 1), "steps_before": n_before,
                    "steps_after": n_after, "cohesive_elements": last["cohesive"],
                    "balance_error": (tot - ek0 - last["external"]) / max(last["external"], 1e-300),
                    "rows": rows})
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[12, 24, 48])
    ap.add_argument("--t-end", type=float, default=1.5e-4)
    ap.add_argument("--dt-factors", type=float, nargs="*", default=[])
    ap.add_argument("--sweep-size", type=int, default=12)
    ap.add_argument("--search", action="store_true", help="also time the run with --contact-search")
    ap.add_argument("--akantu", action="store_true", help="Akantu cohesive peer at the --dt-factors")
    ap.add_argument("--repeat", type=int, default=1, help="runs per size; the fastest wall time is kept")
    ap.add_argument("--contact-table", action="store_true", help="pure contact energy vs penalty factor and damping")
    ap.add_argument("--numpy-contact", action="store_true",
                    help="also time the fractured run with the contact on the numpy contributor path")
    ap.add_argument("--penalty-factor", type=float, default=2.0, help="contact penalty factor of the fractured runs")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    from rvehom.provenance import machine_info
    if comm.rank == 0:
        print(json.dumps({"machine": machine_info(), "ranks": comm.size}), flush=True)
    out = []
    table = contact_table() if a.contact_table and comm.rank == 0 else []
    sweep = dt_sweep(a.dt_factors, a.sweep_size, a.t_end) if a.dt_factors else []
    peer = []
    if a.akantu and comm.rank == 0:
        for f in a.dt_factors or [0.9]:
            try:
                r = akantu_cohesive(n=a.sweep_size, t_end=a.t_end, dt_factor=f)
            except Exception as e:          # recorded, not hidden
                r = {"dt_factor": f, "error": repr(e)}
            print(json.dumps({k: v for k, v in r.items() if k != "rows"}), flush=True)
            peer.append(r)
    for n in a.sizes:
        best0 = best1 = best2 = None
        for _ in range(max(1, a.repeat)):        # alternating, fastest of each kept (shared machine)
            r0 = smeared_run(n, a.t_end)
            if best0 is None or r0[3] < best0[3]:
                best0 = r0
            r1 = fractured_run(n, a.t_end, penalty_factor=a.penalty_factor)
            if best1 is None or r1[4] < best1[4]:
                best1 = r1
            if a.numpy_contact:
                r2 = fractured_run(n, a.t_end, numpy_contact=True)
                if best2 is None or r2[4] < best2[4]:
                    best2 = r2
        m0, h0, w0, c0, s0 = best0
        m1, hook, h1, w1, c1, s1 = best1
        ev = hook.events
        tim = m1.timings()
        rec = {"n": n, "cells": 2 * n * n, "ranks": comm.size, "repeat": a.repeat, "kernel": m1.kernel,
               "penalty_factor": a.penalty_factor,
               "smeared_wall_s": w0, "smeared_step_ms": 1e3 * m0.timings()["per_step_s"], "smeared_steps": m0.nstep,
               "fractured_wall_s": w1, "fractured_step_ms": 1e3 * tim["per_step_s"], "fractured_steps": m1.nstep,
               "slowdown": w1 / w0, "smeared_cpu_s": c0, "fractured_cpu_s": c1, "slowdown_cpu": c1 / c0,
               "smeared_setup_cpu_s": s0, "fractured_setup_cpu_s": s1,
               # without the model's setup in either (the hook's setup stays in the fractured run)
               "slowdown_cpu_run": (c1 - s1) / max(c0 - s0, 1e-300),
               "step_ratio": tim["per_step_s"] / m0.timings()["per_step_s"], "steps_ratio": m1.nstep / m0.nstep,
               "events": len(ev), "opened": hook.n_opened,
               "event_topology_ms": 1e3 * float(np.mean([e["time_topology"] for e in ev])) if ev else None,
               "event_create_mesh_ms": 1e3 * float(np.mean([e["time_create_mesh"] for e in ev])) if ev else None,
               "event_maps_ms": 1e3 * float(np.mean([e["time_maps"] for e in ev])) if ev else None,
               "model_rebuild_ms": 1e3 * tim.get("rebuild_s", 0.0) / max(1, tim.get("rebuilds", 1)),
               "energy_error_max": max(r["energy_error"] for r in h1.rows)}
        ins = sum(rec[k] or 0 for k in ("event_topology_ms", "event_create_mesh_ms", "event_maps_ms")) + rec["model_rebuild_ms"]
        rec["insertion_over_step"] = ins / rec["smeared_step_ms"]
        rec["insertion_total_s"] = 1e-3 * ins * len(ev)
        if best2 is not None:
            m2, _, _, w2, c2, _ = best2
            rec.update({"numpy_contact_wall_s": w2, "numpy_contact_cpu_s": c2, "slowdown_cpu_numpy_contact": c2 / c0,
                        "numpy_contact_step_ms": 1e3 * m2.timings()["per_step_s"]})
        rec.update({k: v for k, v in balance(m1, hook, h1).items() if k != "energy_error_max"})
        rec["smeared_profile"] = profile(m0, None)
        rec["fractured_profile"] = profile(m1, hook)
        rec["load_avg"] = _load()
        if a.search:
            t0 = time.perf_counter()
            m2, hook2, h2 = scene.explicit_run(n=n, t_end=a.t_end, search=True)
            rec["search_wall_s"] = time.perf_counter() - t0
            rec["search_slowdown"] = rec["search_wall_s"] / w0
            rec["search_step_ms"] = 1e3 * m2.timings()["per_step_s"]
            rec["search_opened"] = hook2.n_opened
            rec["search_energy_error_max"] = max(r["energy_error"] for r in h2.rows)
        out.append(rec)
        if comm.rank == 0:
            print(json.dumps(rec))
    if a.json and comm.rank == 0:
        from rvehom.provenance import machine_info, write_json
        write_json(a.json, {"sizes": out, "dt_sweep": sweep, "akantu": peer, "contact_table": table,
                            "ranks": comm.size, "machine": machine_info(),
                            "inputs": {"t_end": a.t_end, "scene": "tests/mpi_fracture.py explicit_run"}})


if __name__ == "__main__":
    main()
