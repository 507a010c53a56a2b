"""MPI check script of the layer driver: a small tension strip (2 x 1 laminate cells), both
models (resolved tiled mesh; homogenised quadrilaterals), run through the peak and the
softening on all ranks of COMM_WORLD; rank 0 writes the curves and the first-damage /
first-failure events so that a 1-rank and a 2-rank run can be compared.

Usage: mpirun -n N python tests/mpi_layer.py out.json [fracture]
(fracture: the resolved strip only, with discrete fracture: facets, contact and curves per rank count)
"""

import json
import sys

import numpy as np
from mpi4py import MPI

from rvehom import mesh as meshmod
from rvehom.layer import LoadSpec, homogenised_model, params_from_card, run_layer, run_model
from rvehom.materials import MaterialSet


def main_fracture(out):
    """The resolved 2 x 1 strip with discrete fracture through the peak and the softening."""
    from rvehom.crack.hook import FractureParams
    from rvehom.layer import resolved_model, rve_arrays
    comm = MPI.COMM_WORLD
    rve = meshmod.load("meshes/laminate_90.msh", comm=MPI.COMM_SELF)
    m, law, rho = resolved_model(rve_arrays(rve), MaterialSet(), 2, 1)
    load = LoadSpec("tension", rate=1.0, t_end=3e-5, ramp=1e-5, n_out=150)
    run = run_model(m, law, rho, load, comm=comm, fracture=FractureParams())
    f = run.fracture
    res = {"ranks": comm.size, "curves": {k: np.asarray(v).tolist() for k, v in run.curves.items()},
           "steps": run.steps, "events": [(e["step"], e["new_facets"], e["new_nodes"]) for e in f["event_log"]],
           "opened": f["opened_facets"], "crack_length": f["crack_length_m"], "pairs": f["contact_pairs"],
           "coords": np.asarray(f["final"]["coords"]).tolist(), "u": np.asarray(f["final"]["u"]).tolist(),
           "omega_sum": float(np.sum(run.omega)), "first_failure": run.first_failure}
    if comm.rank == 0:
        with open(out, "w") as fh:
            json.dump(res, fh)


def main(out):
    comm = MPI.COMM_WORLD
    rve = meshmod.load("meshes/laminate_90.msh", comm=MPI.COMM_SELF)
    mats = MaterialSet()
    load = LoadSpec("tension", rate=1.0, t_end=6e-5, ramp=1e-5, n_out=200)
    card = {"parameters": {"sigma_t": 1.2e8, "G_f": 40.0}}
    r = run_layer(rve, mats, lambda: params_from_card(card, np.diag([3e11, 1.6e11, 6e10]), 3000.0), 2, 1, load,
                  model="both", per_cell=2, element="quad", comm=comm)
    res = {"ranks": comm.size, "models": {}}
    for name, run in r["runs"].items():
        res["models"][name] = {"curves": {k: np.asarray(v).tolist() for k, v in run.curves.items()},
                               "first_damage": run.first_damage, "first_failure": run.first_failure,
                               "omega_sum": float(np.sum(run.omega)), "failed": int(np.count_nonzero(run.failed)),
                               "steps": run.steps, "dt": run.dt, "ranks": run.info["ranks"],
                               "summary_peak": r["summaries"][name].get("peak_load_N_per_m"),
                               "peak_reached": r["summaries"][name].get("peak_reached")}
    # the other force assembly (each rank its block of force rows, gathered): the same curves
    hm = r["meshes"]["homogenised"]
    p = params_from_card(card, np.diag([3e11, 1.6e11, 6e10]), 3000.0)
    _, hl, hr = homogenised_model(p, hm.cell, 2, 1, 2, element="quad")
    run = run_model(hm, hl, hr, load, comm=comm, split_rows=True)
    res["models"]["homogenised_split_rows"] = {
        "curves": {k: np.asarray(v).tolist() for k, v in run.curves.items()}, "first_damage": run.first_damage,
        "first_failure": run.first_failure, "omega_sum": float(np.sum(run.omega)),
        "failed": int(np.count_nonzero(run.failed)), "steps": run.steps, "dt": run.dt, "ranks": run.info["ranks"],
        "peak_reached": r["summaries"]["homogenised"].get("peak_reached")}
    allres = comm.gather(res, root=0)
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump(allres, f)


if __name__ == "__main__":
    if sys.argv[2:] == ["fracture"]:
        main_fracture(sys.argv[1])
    else:
        main(sys.argv[1])
