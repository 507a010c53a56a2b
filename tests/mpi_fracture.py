"""MPI driver for the fracture tests: `mpirun -n N python tests/mpi_fracture.py MODE OUT.json`.

synthetic: a FractureHook on a structured cell with a prescribed failed band (no dynamics):
  checks gather -> facet choice -> split -> create_mesh -> Remesh maps on N ranks.
explicit: a short fractured explicit run (rvehom.explicit) on a coarse mesh.
Writes the opened facets (as rounded coordinates, rank independent) and counts to JSON.
"""

import json
import sys

import dolfinx_solver  # noqa: F401
import dolfinx
import numpy as np
from mpi4py import MPI

from rvehom.crack import hook as hk
from rvehom.crack.contact import ContactParams
from rvehom.laws import from_materials
from rvehom.materials import MaterialSet
from rvehom.periodic import box_rve

L = 0.0204


class FakeModel:
    """What FractureHook reads of the explicit model (hook.CrackModel), without dynamics."""

    def __init__(self, rve, mats):
        self.mesh = rve.mesh
        self.V = dolfinx.fem.functionspace(rve.mesh, ("Lagrange", 1, (2,)))
        tdim = 2
        n = rve.mesh.topology.index_map(tdim).size_local
        self.cells = np.arange(n, dtype=np.int32)
        mid = dolfinx.mesh.compute_midpoints(rve.mesh, tdim, self.cells)
        self.mid = mid[:, :2]
        tag = np.zeros(n, np.int32)
        ct = rve.cell_tags
        keep = ct.indices < n
        tag[ct.indices[keep]] = ct.values[keep]
        area = np.full(n, (L / 8) ** 2 / 2)
        self.law = from_materials(mats.by_tag(), tag, area, warn=False)
        self.state = self.law.initial_state()
        self.t, self.nstep, self.dt = 0.0, 0, 1e-8
        # a horizontal band fails: strain along y with a tilt so directions are not trivial
        self.eps = np.zeros((3, n))
        self.eps[1] = 1.0
        self.eps[2] = 0.2
        band = np.abs(self.mid[:, 1] - 0.52 * L) < L / 16
        st = self.state
        st.kappa[band] = 1.0
        st.omega[band] = 1.0
        st.damaged = np.flatnonzero(st.omega > 0)

    def full_displacement(self):
        imap = self.V.dofmap.index_map
        return np.zeros((imap.size_local + imap.num_ghosts, 2))

    def failed_cells(self, residual):
        return self.law.failed(self.state, residual)

    def crack_angles(self):
        return self.law.crack_angles(self.eps.T, self.state)

    def damage_field(self):
        return np.array(self.state.omega)


def synthetic(out):
    comm = MPI.COMM_WORLD
    mats = MaterialSet()
    rve = box_rve((8, 8), (L, L), ceramic=lambda x: x[0] < 0.7 * L, comm=comm)
    model = FakeModel(rve, mats)
    hook = hk.FractureHook(rve, mats, "periodic")
    r = hook(model)
    seg = np.round(hook.crack_segments() / L * 1e6).astype(int)
    seg = sorted(tuple(sorted(map(tuple, s))) for s in seg.tolist())
    V1 = dolfinx.fem.functionspace(r.rve.mesh, ("Lagrange", 1, (2,)))
    # node_parent: the new node sits where its old parent sat
    Xold = model.V.tabulate_dof_coordinates()[:, :2]
    imap = model.V.dofmap.index_map
    n_loc = imap.size_local + imap.num_ghosts
    gl = imap.local_to_global(np.arange(n_loc, dtype=np.int32))
    Xg = np.zeros((imap.size_global, 2))
    Xg[gl[: imap.size_local]] = Xold[: imap.size_local]
    Xg = comm.allreduce(Xg)
    Xnew = V1.tabulate_dof_coordinates()[:, :2]
    err_nodes = comm.allreduce(float(np.abs(Xg[r.node_parent] - Xnew).max()), op=MPI.MAX)
    pm = r.periodic_factory(V1, r.rve)
    area = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(
        dolfinx.fem.Constant(r.rve.mesh, 1.0) * __import__("ufl").dx(domain=r.rve.mesh))))
    res = {"ranks": comm.size, "opened": hook.n_opened, "segments": seg,
           "new_nodes": hook.events[0]["new_nodes"], "node_parent_max_dist": err_nodes,
           "n_reduced": pm.n_reduced_global, "area": area,
           "cells": comm.allreduce(r.rve.mesh.topology.index_map(2).size_local),
           "cell_parent_ok": bool(comm.allreduce(int(len(np.unique(r.cell_parent)) == len(r.cell_parent)), op=MPI.MIN))}
    if comm.rank == 0:
        json.dump(res, open(out, "w"))


def weak_row_model(n=12, rate=5.0, G_f=500.0, comm=None, dt_factor=None):
    """The test scene without fracture: ceramic cell in y tension with a 20 % weaker row of squares.

    G_f is raised (500 N/m) so that the coarse cells need no snap-back strength reduction
    and the weak row is really weaker. Returns (model, rve, materials).
    """
    from rvehom.explicit import ExplicitOptions, ExplicitRVE
    from rvehom.loading import StrainPath
    from rvehom.materials import ceramic
    comm = comm or MPI.COMM_WORLD
    mats = MaterialSet(ceramic=ceramic(G_f_given=G_f))
    rve = box_rve((n, n), (L, L), comm=comm)
    opt = ExplicitOptions(bc="periodic") if dt_factor is None else \
        ExplicitOptions(bc="periodic", dt_factor=dt_factor, dt_factor_damaged=None)   # one factor throughout
    model = ExplicitRVE(rve, mats, StrainPath(theta_deg=90, rate=rate), opt)
    mid = dolfinx.mesh.compute_midpoints(model.mesh, 2, model.cells)
    band = np.abs(mid[:, 1] - (L / 2 + 0.25 * L / n)) < 0.5 * L / n
    model.set_cell_strength(np.where(band, 0.8, 1.0) * mats.ceramic.f_t, warn=False)
    return model, rve, mats


def explicit_run(n=12, rate=5.0, t_end=1.5e-4, every=5, picture=None, G_f=500.0, comm=None,
                 dt_factor=None, search=False, setup=None):
    """A fractured explicit run of the weak-row scene (weak_row_model).

    setup(model, hook), if given, is called before the run (e.g. to add row fields).
    Returns (model, hook, history).
    """
    model, rve, mats = weak_row_model(n, rate, G_f, comm, dt_factor)
    params = hk.FractureParams(every=every, contact=ContactParams(search=search))
    hook = hk.make_fracture_hook(params, model, rve, mats, "periodic")
    if setup is not None:
        setup(model, hook)
    hist = model.run(t_end, n_output=150)
    if picture:
        hook.picture(model, picture)
    return model, hook, hist


def explicit(out):
    comm = MPI.COMM_WORLD
    model, hook, hist = explicit_run()
    seg = np.round(hook.crack_segments() / L * 1e6).astype(int)
    seg = sorted(tuple(sorted(map(tuple, s))) for s in seg.tolist())
    rows = hist.rows
    res = {"ranks": comm.size, "opened": hook.n_opened, "segments": seg,
           "events": [(e["step"], e["new_facets"], e["new_nodes"]) for e in hook.events],
           "sig22": [r["sig22"] for r in rows], "peak": hist.peak,
           "energy_error": max(r["energy_error"] for r in rows),
           "external": model.energy()["external"],
           "contact": hk.finish_fracture(hook, model, None)["contact"]}
    if comm.rank == 0:
        json.dump(res, open(out, "w"), default=float)


def pair_kernel_runs(n=12, comm=None, assembly="scatter"):
    """The fractured scene twice on the compiled cell kernel (force assembly `assembly`): the
    contact by the numpy contributor path (force_at) and by the compiled pair kernel
    (rvehom.fused.pair_forces). Returns {name: (model, hook, history)}."""
    from rvehom.explicit import integrator
    real = integrator.ExplicitRVE._pair_run
    out = {}
    try:
        for name in ("numpy", "compiled"):
            integrator.ExplicitRVE._pair_run = real if name == "compiled" else (lambda self: None)
            out[name] = explicit_run(n=n, comm=comm,
                                     setup=lambda m, h: setattr(m.options, "assembly", assembly))
            out[name][0].used_pair_kernel = out[name][0]._pair_run() is not None
    finally:
        integrator.ExplicitRVE._pair_run = real
    return out


def pair_differences(runs) -> dict:
    """Largest relative differences between the two runs of pair_kernel_runs (collective)."""
    (ma, ha, ra), (mb, hb, rb) = runs["numpy"], runs["compiled"]
    assert ma.kernel == mb.kernel == "compiled" and ma._fused.assembly == mb._fused.assembly == ma.options.assembly
    ea, eb = ma.energy(), mb.energy()
    ca, cb = ha.contact.energy(ma), hb.contact.energy(mb)
    rel = lambda x, y: abs(x - y) / max(abs(x), 1e-300)  # noqa: E731
    ua, ub = ma.u_r[: ma.n_own], mb.u_r[: mb.n_own]
    du = ma.comm.allreduce(float(np.max(np.abs(ua - ub), initial=0.0)), op=MPI.MAX)
    umax = ma.comm.allreduce(float(np.max(np.abs(ua), initial=0.0)), op=MPI.MAX)
    s0, s1 = np.array([r["sig22"] for r in ra.rows]), np.array([r["sig22"] for r in rb.rows])
    return {"opened": [ha.n_opened, hb.n_opened], "closed": [ca["contact_closed_pairs"], cb["contact_closed_pairs"]],
            "steps": [ma.nstep, mb.nstep], "u": du / umax, "sig22": float(np.max(np.abs(s0 - s1)) / np.max(np.abs(s0))),
            "contact_work": rel(ea["contact"], eb["contact"]), "kinetic": rel(ea["kinetic"], eb["kinetic"]),
            "contact_stored": rel(ca["contact_stored"], cb["contact_stored"]),
            "contact_dissipated": rel(ca["contact_dissipated"], cb["contact_dissipated"]),
            "max_penetration": rel(ca["contact_max_penetration"], cb["contact_max_penetration"]),
            "pair_path": [not ma.used_pair_kernel, mb.used_pair_kernel]}


def pairs(out):
    res = pair_differences(pair_kernel_runs())
    if MPI.COMM_WORLD.rank == 0:
        json.dump(res, open(out, "w"), default=float)


if __name__ == "__main__":
    mode, out = sys.argv[1], sys.argv[2]
    {"synthetic": synthetic, "explicit": explicit, "pairs": pairs}[mode](out)
